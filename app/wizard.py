"""The calibration wizard: choose the rig file -> capture still frames of the rig from both cameras and fit ->
results (per camera RMS, LOO mean/SD/max, worst points, camera centres and their distance, residuals) ->
accept and save, or go back. The fit runs on a worker thread; core refuses poor results with guidance."""

from __future__ import annotations

import html
import time
from dataclasses import replace

from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import (QFileDialog, QHBoxLayout, QLabel, QLineEdit, QPushButton, QVBoxLayout, QWizard,
                               QWizardPage)

from app.frame_view import FrameView
from app.workers import JobThread, calibrate_with_progress
from app.result_view import LEVEL_COLOURS
from core.geometry.calibration_io import calibration_verdict
from core.errors import AnkleCamError
from core.geometry.rig import PAPER_RIG_PATH, load_rig

FRAMES_TO_AVERAGE = 4


def camera_check_text(slot: int, worker, info) -> str:
    """One camera's live check: format, measured rate, lost frames, jitter, clock, whether its own frames are
    recorded, and what it would not lock."""
    if info is None:
        return f"camera {slot}: not delivering yet"
    if info.simulated:
        return f"camera {slot}: simulated ({info.width}x{info.height}, {worker.fps:.1f} fps)"
    source = worker.source
    lost = getattr(source, "lost_frames", 0)
    jitter = getattr(source, "jitter_ms", float("nan"))
    parts = [f"{info.width}x{info.height} {info.fourcc}", f"{worker.fps:.1f} fps measured (asked 30)",
             f"{lost} frames lost", f"jitter {jitter:.1f} ms" if jitter == jitter else "jitter not yet measured",
             "timed by the driver" if info.clock == "driver" else "timed by the computer's clock",
             "records its own JPEG frames" if info.compressed else "re-encodes its frames"]
    warn = [n for n in info.notes if "locked" in n or "asked for" in n]
    bad = lost > 0 or (worker.fps and abs(worker.fps - 30.0) > 2.0) or warn
    colour = "#e65100" if bad else "#2e7d32"
    return (f"<span style='color:{colour}'><b>camera {slot}</b>: " + ", ".join(parts) + "</span>"
            + "".join(f"<br>&nbsp;&nbsp;{html.escape(n)}" for n in warn))


class RigPage(QWizardPage):
    def __init__(self, wizard):
        super().__init__()
        self.wiz = wizard
        self.setTitle("1. The cameras and the rig")
        self.setSubTitle("Place the rig where the subject will stand, so that both cameras see both of its faces.")
        self.path = QLineEdit(str(PAPER_RIG_PATH))
        browse = QPushButton("Browse...")
        browse.clicked.connect(self._browse)
        self.info = QLabel()
        self.info.setWordWrap(True)
        row = QHBoxLayout()
        row.addWidget(self.path, 1)
        row.addWidget(browse)
        lay = QVBoxLayout(self)
        lay.addWidget(QLabel("Rig file (calibration_targets/README.md explains the format):"))
        lay.addLayout(row)
        lay.addWidget(self.info)
        self.check = QLabel()
        self.check.setObjectName("cameraCheck")
        self.check.setWordWrap(True)
        self.check.setTextFormat(Qt.RichText)
        lay.addWidget(QLabel("<b>Camera check</b> (what each camera really delivers, live):"))
        lay.addWidget(self.check)
        lay.addStretch(1)
        self.path.textChanged.connect(self._describe)
        self._describe()
        self.check_timer = QTimer(self)
        self.check_timer.timeout.connect(self._show_check)
        self.check_timer.start(500)
        self._show_check()

    def _show_check(self) -> None:
        cameras = self.wiz.cameras
        self.check.setText("<br>".join(camera_check_text(slot, cameras.worker(slot), cameras.camera_info.get(slot))
                                       for slot in range(len(cameras.threads))))

    def _browse(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Rig file", str(Path(self.path.text()).parent), "Rig (*.json)")
        if path:
            self.path.setText(path)

    def _describe(self) -> None:
        try:
            rig = load_rig(self.path.text())
        except AnkleCamError as exc:
            self.info.setText(f"<span style='color:#c62828'>{html.escape(str(exc))}</span>")
            self.wiz.rig = None
        else:
            n = len(rig.corners(inner_only=True)[0])
            self.info.setText(f"{html.escape(rig.name)}<br>{len(rig.boards)} boards, {n} inner corners")
            self.wiz.rig = rig
        self.completeChanged.emit()

    def isComplete(self) -> bool:
        return self.wiz.rig is not None


class CapturePage(QWizardPage):
    def __init__(self, wizard):
        super().__init__()
        self.wiz = wizard
        self.setTitle("2. Capture the rig")
        self.setSubTitle(f"Keep the rig still. {FRAMES_TO_AVERAGE} frames from each camera are averaged, then the "
                         "boards are found, named and fitted.")
        self.views = []
        row = QHBoxLayout()
        for k in range(2):
            view = FrameView(minimum_size=(320, 240), point_diameter_px=5.0, colour="#00c853", filled=True)
            self.views.append(view)
            row.addWidget(view)
        self.capture_button = QPushButton("Capture and fit")
        self.capture_button.clicked.connect(self.capture)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        lay = QVBoxLayout(self)
        lay.addLayout(row, 1)
        lay.addWidget(self.capture_button)
        lay.addWidget(self.status)
        self._frames = [[], []]
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._tick)
        self.timer.start(40)
        self._capturing = False
        self._fitting = False
        self._started = None
        self._stage = ""

    def _tick(self) -> None:
        for k, view in enumerate(self.views):
            newest = self.wiz.cameras.newest[k]
            if newest is not None:
                frame = newest[0]
                view.show_image(frame.image)
                if self._capturing and (not self._frames[k] or self._frames[k][-1][0] != frame.index):
                    self._frames[k].append((frame.index, frame.image))
        if self._capturing and all(len(f) >= FRAMES_TO_AVERAGE for f in self._frames):
            self._capturing = False
            self._fit()
        if self._fitting:  # the stage the fit is at, with the time it has taken so far
            self._stage = self.wiz.jobs.analysis_process.progress_text() or self._stage
            if self._stage:
                self._started = self._started or time.monotonic()
                text = f"{self._stage}... ({time.monotonic() - self._started:.0f} s)"
                if self.status.text() != text:
                    self.status.setText(text)

    def capture(self) -> None:
        self.wiz.result = None
        self.completeChanged.emit()
        self._frames = [[], []]
        self._capturing = True
        self.capture_button.setEnabled(False)
        self.status.setText("capturing...")

    def _fit(self) -> None:
        views = [[img for _, img in frames[:FRAMES_TO_AVERAGE]] for frames in self._frames]
        rig = self.wiz.rig
        self.status.setText("finding the boards and fitting...")
        self._fitting, self._started, self._stage = True, None, ""
        self.job = JobThread(lambda: self.wiz.jobs.analysis_process.call(calibrate_with_progress, views, rig,
                                                                         source="calibration wizard"), "calibration")
        self.job.job.job_finished.connect(self._fitted)
        self.job.job.job_failed.connect(self._failed)
        self.wiz.jobs.start(self.job)

    def _fitted(self, result) -> None:
        self._fitting = False
        self.wiz.result = result
        for view, det in zip(self.views, result.detections):
            view.set_points(det.points_2d)
        found = [f"camera {k}: {len(d.boards_found)} boards" + (f" (missing {', '.join(d.boards_missing)})"
                                                                 if d.boards_missing else "")
                 for k, d in enumerate(result.detections)]
        self.status.setText("; ".join(found) + f". LOO mean {result.loo.mean:.2f} mm. Next shows the details.")
        self.capture_button.setEnabled(True)
        self.completeChanged.emit()

    def _failed(self, message: str) -> None:
        self._fitting = False
        self.status.setText(f"<span style='color:#c62828'><b>Not calibrated.</b> {html.escape(message)}</span>")
        self.capture_button.setEnabled(True)

    def isComplete(self) -> bool:
        return self.wiz.result is not None


class ResultsPage(QWizardPage):
    def __init__(self, wizard):
        super().__init__()
        self.wiz = wizard
        self.setTitle("3. Result")
        self.setSubTitle("Finish saves this calibration and makes it the active one; Back captures again.")
        self.text = QLabel()
        self.text.setWordWrap(True)
        self.plot = pg.PlotWidget(title="reprojection residuals (x200), camera 0 blue, camera 1 red")
        self.plot.invertY(True)
        self.plot.setAspectLocked(True)
        self.plot.setLabel("bottom", "x", units="px")
        self.plot.setLabel("left", "y", units="px")
        lay = QVBoxLayout(self)
        lay.addWidget(self.text)
        lay.addWidget(self.plot, 1)

    def initializePage(self) -> None:
        r = self.wiz.result
        verdict = calibration_verdict(r.calibration)
        colour = LEVEL_COLOURS[verdict.level]
        self.text.setText(f"<b style='color:{colour}'>{verdict.level.capitalize()}</b>: "
                          + html.escape("; ".join(verdict.reasons))
                          + (f".<br>{html.escape(verdict.advice)}" if verdict.advice else "")
                          + "<br>" + "<br>".join(html.escape(line) for line in r.summary_lines()))
        self.plot.clear()
        for fit, det, colour in zip(r.fits, r.detections, ("#1565c0", "#c62828")):
            start = det.points_2d
            end = start + 200.0 * fit.residuals_px
            xy = np.empty((2 * len(start), 2))
            xy[0::2], xy[1::2] = start, end
            self.plot.plot(xy[:, 0], xy[:, 1], pen=pg.mkPen(colour, width=1), connect="pairs")
        # the image's edges, so that the residuals read as where on the image the corners were
        sizes = {tuple(cam.image_size) for cam in r.calibration.cameras if cam.image_size}
        for w, h in sizes:
            self.plot.plot([0, w, w, 0, 0], [0, 0, h, h, 0], pen=pg.mkPen("#9e9e9e", width=1, style=Qt.DashLine))
        if sizes:
            self.plot.setRange(xRange=(0, max(w for w, _ in sizes)), yRange=(0, max(h for _, h in sizes)),
                               padding=0.03)


class CalibrationWizard(QWizard):
    """cameras: the window's RigController (the live frames, what each camera delivers); jobs: app.workers.Jobs
    (the fit runs in the analysis process); calibrated(calibration): files the result; lab: the virtual lab,
    whose experimenter brings the rig in while the wizard is open."""

    def __init__(self, parent, cameras, jobs, calibrated, *, lab=None):
        super().__init__(parent)
        self.cameras, self.jobs, self.calibrated, self.lab = cameras, jobs, calibrated, lab
        self.rig = None
        self.result = None
        self.setWindowTitle("Calibrate the cameras")
        self.resize(900, 640)
        if lab is not None:
            lab.set_scene("rig")  # the virtual experimenter brings the rig in
        self.rig_page = RigPage(self)
        self.addPage(self.rig_page)
        self.capture_page = CapturePage(self)
        self.addPage(self.capture_page)
        self.addPage(ResultsPage(self))
        self.finished.connect(self._done)

    def accept(self) -> None:
        if self.result is not None:  # kept with it: each camera's name, USB port, settings and view now
            self.calibrated(replace(self.result.calibration, hardware=self.cameras.camera_records()))
        super().accept()

    def _done(self, _code: int) -> None:
        self.capture_page.timer.stop()
        self.rig_page.check_timer.stop()
        if self.lab is not None:
            self.lab.set_scene("subject")
