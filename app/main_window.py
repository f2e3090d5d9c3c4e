"""The main window: both cameras live with marker overlays, the live sway angle, the session controls and
the result of the last trial. Composes widgets and threads; the science is in core."""

from __future__ import annotations

import os
import time
from pathlib import Path


import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QEvent, QObject, QRect, QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QImage, QKeySequence, QPageSize, QPainter, QShortcut
from PySide6.QtPrintSupport import QPrintDialog, QPrinter
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDialog, QFileDialog,
                               QFormLayout, QGridLayout, QGroupBox, QHBoxLayout, QLabel, QLineEdit, QMainWindow,
                               QMessageBox, QProgressBar, QPushButton, QTabWidget, QVBoxLayout,
                               QWidget)

from app.camera_picker import SETTINGS
from app.capture import CameraThread
from app.history import TrialHistory
from app.live_view import CameraView, SteadyLabel, camera_line, set_text, steady_range, with_gaps
from app.release_guidance_view import ReleaseGuidanceView
from app.result_view import LEVEL_COLOURS, ResultView
from app.subject_dialog import SubjectDialog
from app.workers import AnalysisProcess, JobThread
from core.errors import AnkleCamError, SessionError
from core.markers.detection import tune_from_click, with_hsv
from core.analysis.video_analysis import fitted_columns
from core.capture.view_check import camera_record
from core.geometry.calibration_io import calibration_verdict
from core.study.report import frame_counts_text
from core.study.report_pdf import report_page_images, write_report_of_study
from core.study.subject_stats import guidance_history, pooled_estimate, pooled_key, read_fitted_record, \
    subject_records
from core.study.session import State
from core.study.store import Study
from core.sway.live import GOOD_RESIDUAL_PX, loss_warning
from core.study.trials import LIVE_WINDOW_S, AnalysisRequest, AnalysisRequested, StateChanged, TrialFiled, TrialService

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)  # software painting: keep it cheap

SIMULATED_TRIAL_LEAD_S = 0.1
SPACE_REPEAT_S = 0.4
MIN_SPACE_RECORDING_S = 2.0
STALE_PAIR_S = 1.0  # the last frame pair is this much older than the newest frame: the live figures are stale


class QtTrialService(QObject):
    """The thin Qt adapter over core's TrialService: its events as signals (emitted on the GUI thread, which
    is where the service is driven)."""

    state_changed = Signal(object)  # core.study.trials.StateChanged
    analysis_requested = Signal(object)  # AnalysisRequested
    trial_filed = Signal(object)  # TrialFiled

    def __init__(self, service: TrialService):
        super().__init__()
        self.service = service
        service.add_listener(self._relay)

    def _relay(self, event) -> None:
        if isinstance(event, StateChanged):
            self.state_changed.emit(event)
        elif isinstance(event, AnalysisRequested):
            self.analysis_requested.emit(event)
        elif isinstance(event, TrialFiled):
            self.trial_filed.emit(event)


RECENT_STUDIES = 6


def recent_studies() -> list[str]:
    """The study folders this user opened last, newest first: a folder that is there but belongs to another
    user (another account's study in the same settings) is not listed; one that is missing is (its drive may
    be unplugged), and opening it says so."""
    value = QSettings(*SETTINGS).value("recent_studies", [])
    values = [value] if isinstance(value, str) else list(value or [])
    return [v for v in values if isinstance(v, str) and _this_users(v)][:RECENT_STUDIES]


def _this_users(folder: str) -> bool:
    try:
        owner = os.stat(folder).st_uid
    except OSError:
        return True  # missing (listed, and refused when chosen) or unreadable (said when opened)
    return not hasattr(os, "getuid") or owner == os.getuid()


def remember_study(folder: str) -> None:
    folder = str(Path(folder).resolve())
    QSettings(*SETTINGS).setValue("recent_studies", [folder] + [v for v in recent_studies() if v != folder])


def last_folder(default: Path) -> str:
    """Where the last file dialog was answered (a study, a report), else `default`: the next one starts there."""
    value = QSettings(*SETTINGS).value("last_folder", "")
    return value if isinstance(value, str) and value and Path(value).is_dir() else str(default)


def remember_folder(folder: str | Path) -> None:
    QSettings(*SETTINGS).setValue("last_folder", str(Path(folder)))


def study_not_found_text(folder: str | Path) -> str:
    return f"{folder}: not found: is the drive connected? (nothing was created there)"


class MainWindow(QMainWindow):
    trial_finished = Signal(object)  # the VideoAnalysis of the trial just analysed
    study_switch_requested = Signal(str)  # the study folder to open instead (the launcher reopens the app on it)
    pooled_fitted = Signal(str, str, object)  # subject, key, (estimate, note): from the job's thread to this one

    def __init__(self, sources, study, *, lab=None, auto_stop_s: float | None = None):
        super().__init__()
        self.pooled_fitted.connect(self._keep_pooled)  # a bound method: runs on the GUI thread, which owns the study
        self.sources = sources
        self.study = study
        self.lab = lab
        self.simulated = lab is not None
        self.setWindowTitle("AnkleCam" + (" - SIMULATED" if self.simulated else ""))
        self.service = TrialService(study, simulated=self.simulated)
        self.service.max_record_s = auto_stop_s
        self.events = QtTrialService(self.service)
        self.events.state_changed.connect(self._on_state_changed)
        self.events.analysis_requested.connect(self._analyse)
        self.events.trial_filed.connect(self._on_trial_filed)
        self.newest = [None, None]
        self.jobs: list[JobThread] = []
        self.camera_info: dict = {}  # slot -> CameraInfo, as each camera last opened
        self._views_checked: set = set()  # (calibration id, slot) whose view was compared with the calibration
        self._reanalysis_queue: list[int] | None = None  # trials still to analyse again in a batch
        self._reanalysis_total = 0
        self._formats_said: set[str] = set()
        self.analysis_process = AnalysisProcess()
        self.analysis_process.start()
        self._build()
        self.cameras = []
        self._start_cameras()
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._refresh)
        self.timer.start(33)
        QShortcut(QKeySequence(Qt.Key_Space), self, activated=self.toggle_session)
        self._last_space_s = -1e9
        self._build_menu()
        self._refresh_subjects()
        remember_study(str(self.study.folder))
        self._show_calibration()
        self._say_what_was_cut_off()

    def _say_what_was_cut_off(self) -> None:
        """Trials the study found still recording when it opened: AnkleCam or the computer stopped during them
        (a crash, a power cut, a window closed mid-trial). Their frames are kept; the clinician is told."""
        names = []
        for trial_id in getattr(self.study, "recovered", []):
            try:
                trial = self.study.trial(trial_id)
            except AnkleCamError:
                continue
            names.append(f"trial {trial['number']} of {trial['subject_id']}")
        if names:
            self.message.setText(f"AnkleCam stopped during {', '.join(names)} last time: the frames recorded are "
                                 "kept and the trial is listed as interrupted (it can be analysed from its videos)")

    @property
    def calibration(self):
        return self.service.calibration

    @property
    def calibration_id(self):
        return self.service.calibration_id

    def _start_cameras(self) -> None:
        self.cameras = [CameraThread(src, k, self.service.live.detect) for k, src in enumerate(self.sources)]
        for cam in self.cameras:
            cam.worker.frame_captured.connect(self._on_frame)
            cam.worker.camera_opened.connect(self._on_camera_opened)
            cam.worker.camera_failed.connect(self._on_camera_failed)
        for cam in self.cameras:
            cam.start()

    def reconnect(self) -> None:
        """Stop both capture threads and open the cameras again (after one was unplugged and plugged back)."""
        if self.service.state == State.RECORDING:
            self.message.setText("stop the recording before reconnecting the cameras")
            return
        for cam in self.cameras:
            cam.stop()
        for tracker in self.service.live.trackers:
            tracker.reset()
        self.newest = [None, None]
        self._views_checked.clear()  # a camera plugged back in may have been moved meanwhile
        self._start_cameras()
        self.reconnect_button.setVisible(False)
        self.message.setText("cameras reconnected")

    # ---- layout ------------------------------------------------------------------------------------------
    def _build(self) -> None:
        central = QWidget()
        root = QVBoxLayout(central)
        if self.simulated:
            banner = QLabel("SIMULATED - virtual lab cameras, not a patient")
            banner.setObjectName("simulatedBanner")
            banner.setAlignment(Qt.AlignCenter)
            banner.setStyleSheet("background: #f57c00; color: white; font-weight: bold; font-size: 16px; "
                                 "padding: 4px;")
            root.addWidget(banner)
        top = QHBoxLayout()
        self.calibration_label = QLabel()
        top.addWidget(self.calibration_label, 1)
        self.calibrate_button = QPushButton("Calibrate...")
        self.calibrate_button.clicked.connect(self.open_wizard)
        top.addWidget(self.calibrate_button)
        self.subject_button = QPushButton("Add subject...")
        self.subject_button.clicked.connect(self.add_subject)
        top.addWidget(self.subject_button)
        self.edit_subject_button = QPushButton("Edit subject...")
        self.edit_subject_button.setToolTip("change the selected subject's mass, height or notes")
        self.edit_subject_button.clicked.connect(self.edit_subject)
        top.addWidget(self.edit_subject_button)
        self.reconnect_button = QPushButton("Reconnect cameras")
        self.reconnect_button.setStyleSheet("background: #c62828; color: white; font-weight: bold;")
        self.reconnect_button.clicked.connect(self.reconnect)
        self.reconnect_button.setVisible(False)
        top.addWidget(self.reconnect_button)
        root.addLayout(top)
        self.loss_warning = QLabel("")
        self.loss_warning.setObjectName("lossWarning")
        self.loss_warning.setWordWrap(True)
        self.loss_warning.setStyleSheet("background: #c62828; color: white; font-weight: bold; padding: 4px;")
        self.loss_warning.setVisible(False)
        self.loss_warning.setToolTip("Over 5 % of a camera's frames lost, the trial is flagged LOST and may have "
                                     "too few frames with both markers in 3D to be analysed.")
        loss_row = QHBoxLayout()  # across the window: seen at once
        loss_row.addWidget(self.loss_warning, 1)
        # a trial that will not be analysable is stopped and recorded again at once (issue 34, item 1)
        self.repeat_button = QPushButton("Stop and repeat trial")
        self.repeat_button.setObjectName("repeatTrial")
        self.repeat_button.setToolTip("Stop this recording and arm the trial again. What was recorded stays in the "
                                      "trial's folder, listed as interrupted and rejected; it is not analysed.")
        self.repeat_button.setStyleSheet("background: #c62828; color: white; font-weight: bold; padding: 4px;")
        self.repeat_button.clicked.connect(self.stop_and_repeat)
        self.repeat_button.setVisible(False)
        loss_row.addWidget(self.repeat_button)
        root.addLayout(loss_row)

        grid = QGridLayout()
        self.views = [CameraView("Camera 0"), CameraView("Camera 1")]
        for k, v in enumerate(self.views):
            v.clicked.connect(lambda x, y, k=k: self.tune_marker_colour(k, x, y))
        grid.addWidget(self.views[0], 0, 0)
        grid.addWidget(self.views[1], 0, 1)
        live_box = QGroupBox("Live sway angle")
        live_lay = QVBoxLayout(live_box)
        self.live_plot = pg.PlotWidget()
        self.live_plot.setLabel("left", "theta", units="deg")
        self.live_plot.setLabel("bottom", "time", units="s")
        self.live_curve = self.live_plot.plot(pen=pg.mkPen("#1565c0", width=2))
        self.live_plot.setMouseEnabled(False, False)
        self.live_plot.hideButtons()
        self.live_plot.setXRange(-LIVE_WINDOW_S, 0.0, padding=0.0)
        self.live_plot.disableAutoRange()
        self._live_range = None
        live_lay.addWidget(self.live_plot, 1)
        row = QHBoxLayout()
        self.quality_light = QLabel()
        self.quality_light.setFixedSize(18, 18)
        row.addWidget(self.quality_light)
        self.live_label = SteadyLabel("no markers yet", "sway +10.00 deg, 3D fit good, COG 1.000 m")
        row.addWidget(self.live_label, 1)
        live_lay.addLayout(row)
        self.live_label.setToolTip("sway: the body's angle from the vertical (forward +), as the analysis measures "
                                   "it. COG: the COG marker's height above the ankle axis. 3D fit: whether the two "
                                   f"cameras' sight lines to each marker meet (good under {GOOD_RESIDUAL_PX:g} px "
                                   "apart, which a good calibration gives; poor means check the calibration or a "
                                   "marker partly hidden). The light: green good, amber poor, red markers not seen.")
        self.sync_label = SteadyLabel("", "the two cameras' frames 99 ms apart (coarse)")  # own line
        self.sync_label.setToolTip("How far apart in time the two cameras took the newest pair of frames. The "
                                   "analysis lines the cameras up to a fraction of a frame, so a steady "
                                   "difference costs nothing; over half a frame it says coarse (the live angle is "
                                   "then rougher than the analysed one).")
        live_lay.addWidget(self.sync_label)
        self.release_guidance = ReleaseGuidanceView()  # issue 34, item 7: fed by _refresh while recording
        live_lay.addWidget(self.release_guidance)
        grid.addWidget(live_box, 0, 2)
        grid.setColumnStretch(0, 3)
        grid.setColumnStretch(1, 3)
        grid.setColumnStretch(2, 3)
        root.addLayout(grid, 3)

        bottom = QHBoxLayout()
        session_box = QGroupBox("Trial")
        s = QFormLayout(session_box)
        self.subject_combo = QComboBox()
        s.addRow("Subject", self.subject_combo)
        self.state_label = QLabel("idle")
        self.state_label.setObjectName("stateLabel")
        self.state_label.setStyleSheet("font-size: 18px; font-weight: bold;")
        s.addRow("State", self.state_label)
        buttons = QHBoxLayout()
        self.arm_button = QPushButton("Arm (Space)")
        self.arm_button.clicked.connect(self.arm)
        self.record_button = QPushButton("Record (Space)")
        self.record_button.clicked.connect(self.start_recording)
        self.stop_button = QPushButton("Stop (Space)")
        self.stop_button.clicked.connect(self.stop_recording)
        for b in (self.arm_button, self.record_button, self.stop_button):
            buttons.addWidget(b)
        s.addRow(buttons)
        self.auto_stop = QCheckBox("Stop by itself once the subject has settled")
        self.auto_stop.setChecked(True)
        self.auto_stop.toggled.connect(lambda on: setattr(self.service, "auto_stop", on))
        s.addRow(self.auto_stop)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1)
        self.progress.setValue(0)
        self.progress.setTextVisible(False)
        s.addRow("Analysis", self.progress)
        review = QHBoxLayout()
        self.note_edit = QLineEdit()
        self.note_edit.setPlaceholderText("note on this trial")
        self.accept_button = QPushButton("Accept")
        self.accept_button.clicked.connect(lambda: self.review(True))
        self.reject_button = QPushButton("Reject")
        self.reject_button.clicked.connect(lambda: self.review(False))
        review.addWidget(self.note_edit, 1)
        review.addWidget(self.accept_button)
        review.addWidget(self.reject_button)
        s.addRow(review)
        self.message = QLabel("")
        self.message.setObjectName("trialMessage")
        self.message.setWordWrap(True)
        self.message.setAlignment(Qt.AlignLeft | Qt.AlignTop)
        # a form row gives a wrapped label one line's height: three, so that a message is read whole
        self.message.setMinimumHeight(3 * self.message.fontMetrics().lineSpacing() + 4)
        s.addRow(self.message)
        bottom.addWidget(session_box, 2)

        self.result_view = ResultView()
        self.no_trial_yet = QLabel("No trial yet: arm and record one, or show a past trial from the Subject's "
                                   "trials tab.", self.result_view)
        self.no_trial_yet.setObjectName("noTrialYet")
        self.no_trial_yet.setAlignment(Qt.AlignCenter)
        self.no_trial_yet.setWordWrap(True)
        self.no_trial_yet.setAutoFillBackground(True)  # covers the empty plots, axes and legend
        self.no_trial_yet.setStyleSheet("background: palette(window); color: #555; font-size: 15px;")
        self.result_view.installEventFilter(self)
        self.history = TrialHistory(self.study)
        self.history.trial_chosen.connect(self.show_past_trial)
        self.history.reanalyse_requested.connect(self.reanalyse)
        self.history.reanalyse_all_requested.connect(self.reanalyse_subject)
        self.history.report_requested.connect(self.export_report)
        self.history.reviewed.connect(self._update_pooled)
        self.tabs = QTabWidget()
        self.tabs.addTab(self.result_view, "Result")
        self.tabs.addTab(self.history, "Subject's trials")
        # read again when looked at: a trial filed meanwhile (anklecam analyze --study) is listed too
        self.tabs.currentChanged.connect(lambda i: self.history.refresh() if self.tabs.widget(i) is self.history
                                         else None)
        self.subject_combo.currentTextChanged.connect(self._on_subject_changed)
        bottom.addWidget(self.tabs, 5)
        root.addLayout(bottom, 2)
        self.setCentralWidget(central)
        self.statusBar().showMessage(f"study: {self.study.folder}")
        self._update_buttons(State.IDLE.value)

    def eventFilter(self, watched, event) -> bool:
        if watched is self.result_view and event.type() == QEvent.Resize:
            self.no_trial_yet.setGeometry(self.result_view.rect())
        return super().eventFilter(watched, event)

    def _show_trial_view(self, *args) -> None:
        """The result view with a trial in it (the "no trial yet" cover goes)."""
        self.no_trial_yet.setVisible(False)
        self.result_view.show_trial(*args)

    # ---- live --------------------------------------------------------------------------------------------
    def _on_frame(self, frame, fix) -> None:
        slot = frame.camera_id if frame.camera_id in (0, 1) else 0
        self.newest[slot] = (frame, fix)
        self.service.add_fix(slot, fix, frame.t_capture_s)

    def _refresh(self) -> None:
        self._update_calibrate_button()
        self._check_views()
        warnings = []
        for k, view in enumerate(self.views):
            w = self.cameras[k].worker
            counts = w.tally.counts()
            sinks = self.service.sinks
            not_recorded = sinks[k].dropped if len(sinks) > k else 0
            if self.newest[k] is not None:
                frame, fix = self.newest[k]
                view.show_frame(frame, fix)
                info = w.source.info
                notes = f" - {'; '.join(info.notes)}" if info is not None and info.notes and not info.simulated else ""
                set_text(view.stats, camera_line(counts, not_recorded) + notes)
            if self.service.state == State.RECORDING:
                warnings.append(loss_warning(k, counts, not_recorded))
        if self.service.state == State.RECORDING:
            text = " ".join(w for w in warnings if w)
            if text:
                set_text(self.loss_warning, text)
                self.loss_warning.setVisible(True)
                self.repeat_button.setVisible(True)
        live_t, live_theta = self.service.live_t, self.service.live_theta
        self._feed_release_guidance()
        if live_t:
            t = np.fromiter(live_t, float)
            t -= t[-1]
            deg = np.degrees(np.fromiter(live_theta, float))
            t_plot, deg_plot = with_gaps(t, deg, self._pair_gap_s())
            self.live_curve.setData(t_plot, deg_plot, connect="finite")  # a frame pair missing is a gap
            y_range = steady_range(float(deg.min()), float(deg.max()), self._live_range)
            if y_range != self._live_range:
                self._live_range = y_range
                self.live_plot.setYRange(*y_range, padding=0.0)
        point = self.service.last_point
        newest_t = max((n[0].t_capture_s for n in self.newest if n is not None), default=None)
        if point is not None and newest_t is not None and newest_t - point.t_s > STALE_PAIR_S:
            self._show_quality("#c62828")
            set_text(self.live_label, "no frame pairs: the two cameras' frames do not come together")
            point = None
        if point is not None:
            self._show_quality({"good": "#2e7d32", "poor": "#f9a825", "lost": "#c62828"}[point.quality])
            if np.isfinite(point.theta_rad):
                set_text(self.live_label, f"sway {np.degrees(point.theta_rad):+.2f} deg, 3D fit "
                                          f"{'good' if point.quality == 'good' else 'poor'}, COG {point.h_m:.3f} m")
            elif point.quality == "lost":
                set_text(self.live_label, "markers not seen in both cameras")
            elif self.service.calibration is None:
                set_text(self.live_label, "no calibration: run the calibration wizard")
            else:
                set_text(self.live_label, "theta shows once the subject sways (plane of sway not yet seen)")
            apart_ms = abs(1000 * point.skew_s)
            coarse = apart_ms > 500 * self._pair_gap_s() / 1.5
            set_text(self.sync_label, f"the two cameras' frames {apart_ms:.0f} ms apart"
                     + (" (coarse)" if coarse else ""))

    def _feed_release_guidance(self) -> None:
        """The release guidance from the live angle since Record, five times a second while recording."""
        sinks = self.service.sinks
        if self.service.state != State.RECORDING or not sinks:
            if self.release_guidance.last is not None:
                self.release_guidance.clear()
            return
        now = time.monotonic()
        if now - getattr(self, "_guidance_fed_s", 0.0) < 0.2 or not self.service.live_t:
            return
        self._guidance_fed_s = now
        t = np.fromiter(self.service.live_t, float)
        since = t >= sinks[0].start_s
        self.release_guidance.update_from(t[since], np.fromiter(self.service.live_theta, float)[since],
                                          sinks[0].start_s)

    def _pair_gap_s(self) -> float:
        """Frame pairs further apart than this are drawn as a gap in the live plot: 1.5 of the slower camera's
        frame periods."""
        rates = [info.fps for info in self.camera_info.values() if info is not None and info.fps]
        return 1.5 / min(rates) if rates else 0.05

    def _show_quality(self, colour: str) -> None:
        if self.quality_light.property("colour") != colour:  # a new style sheet re-polishes the widget
            self.quality_light.setProperty("colour", colour)
            self.quality_light.setStyleSheet(f"background: {colour}; border-radius: 9px;")

    def tune_marker_colour(self, slot: int, x: float, y: float) -> None:
        """A click on a marker sets the colour range both cameras look for."""
        if self.newest[slot] is None:
            return
        try:
            hsv = tune_from_click(self.newest[slot][0].image, x, y)
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        self.service.set_detector_settings(with_hsv(self.service.live.settings, hsv))
        self.message.setText(f"marker colour set from camera {slot}: H {hsv.h_lo}-{hsv.h_hi}, S >= {hsv.s_lo}, "
                             f"V >= {hsv.v_lo}")

    # ---- session -----------------------------------------------------------------------------------------
    def _subject_id(self) -> str:
        return self.subject_combo.currentText()

    def _build_menu(self) -> None:
        menu = self.menuBar().addMenu("&File")
        open_action = menu.addAction("&Open study...")
        open_action.setShortcut(QKeySequence.Open)
        open_action.triggered.connect(lambda: self.open_study())
        new_action = menu.addAction("&New study...")
        new_action.setShortcut(QKeySequence.New)
        new_action.triggered.connect(lambda: self.new_study())
        self.recent_menu = menu.addMenu("Recent studies")
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        menu.addSeparator()
        for kind, text in (("csv", "&Export CSV report..."), ("pdf", "Export &PDF report..."),
                           ("print", "P&rint report...")):
            action = menu.addAction(text)
            action.triggered.connect(lambda _=False, kind=kind: self.export_report(kind))
        menu.addSeparator()
        quit_action = menu.addAction("&Quit")
        self._build_camera_menu()
        # the platform's own Quit keys, and Ctrl+Q wherever the platform has none (Cmd+Q on a Mac)
        keys = [k for k in QKeySequence.keyBindings(QKeySequence.Quit) if not k.isEmpty()]
        quit_action.setShortcuts(keys or [QKeySequence("Ctrl+Q")])
        quit_action.setShortcutContext(Qt.ApplicationShortcut)
        quit_action.triggered.connect(self.close)
        self.quit_action = quit_action

    def _build_camera_menu(self) -> None:
        menu = self.menuBar().addMenu("&Cameras")
        self.camera_settings_actions = []
        for slot, cam in enumerate(self.cameras):
            action = menu.addAction(f"Camera {slot} settings...")
            action.setShortcut(QKeySequence(f"Ctrl+Shift+{slot + 1}"))
            adjustable = hasattr(cam.worker.source, "apply_settings")
            action.setEnabled(adjustable)
            if not adjustable:
                action.setToolTip("a simulated camera has no exposure or gain to set")
            action.triggered.connect(lambda _=False, slot=slot: self.open_camera_settings(slot))
            self.camera_settings_actions.append(action)

    def open_camera_settings(self, slot: int) -> None:
        from app.camera_settings import CameraSettingsDialog

        self.camera_settings = CameraSettingsDialog(self, slot)
        self.camera_settings.open()

    def toggle_session(self) -> None:
        """The Space key: arm, record, stop. Presses closer than SPACE_REPEAT_S are one press (a held or bounced
        key), and a stop within MIN_SPACE_RECORDING_S of the start is not taken: a trial is never ended by the
        same burst of presses that started it."""
        now = time.monotonic()
        if now - self._last_space_s < SPACE_REPEAT_S:
            return
        self._last_space_s = now
        state = self.service.state
        if state == State.RECORDING and self.service.recording_s() < MIN_SPACE_RECORDING_S:
            self.message.setText(f"recording: Space stops it after {MIN_SPACE_RECORDING_S:g} s (or press Stop)")
            return
        if state in (State.IDLE, State.DONE, State.FAILED, State.INTERRUPTED):
            self.arm()
        elif state == State.ARMED:
            self.start_recording()
        elif state == State.RECORDING:
            self.stop_recording()

    def arm(self) -> None:
        try:
            self.service.arm(self._subject_id())
            self.release_guidance.set_earlier(guidance_history(self.study, self._subject_id()))
            if self.lab is not None:
                self.lab.prepare_trial()  # the virtual subject of the next trial, simulated before Record
            self.message.setText("armed: press Space or Record to start")
        except AnkleCamError as exc:
            self.message.setText(str(exc))

    def start_recording(self) -> None:
        try:
            if self.service.state != State.ARMED:
                raise SessionError("arm the trial first")
            start_s = None
            if self.lab is not None:
                self.lab.prepare_trial()  # the varied subject simulated first (done at Arm already, normally)
                # the virtual experimenter pushes, holds, lets go, starting a moment from now: by then every
                # camera process has heard of it, so each recorded frame shows the new trial
                origin = self.lab.scene_now() + SIMULATED_TRIAL_LEAD_S
                self.lab.start_trial(origin)
                start_s = self.lab.wall_origin() + origin
            formats = []
            for cam in self.cameras:
                info = cam.worker.source.info
                formats.append(((info.width, info.height) if info else (640, 480), info.fps if info else 30.0))
            sinks = self.service.start_recording(formats, start_s=start_s,
                                                 cameras=[cam.worker.source.info for cam in self.cameras])
            for sink, cam in zip(sinks, self.cameras):
                cam.worker.tally.start(sink.start_s)  # the share lost is of this trial's frames
                cam.worker.attach_sink(sink)
            trial = self.service.trial
            self.message.setText(f"recording trial {trial['number']} of {trial['subject_id']}")
        except AnkleCamError as exc:
            self.message.setText(str(exc))

    def stop_recording(self) -> None:
        if self.service.state == State.RECORDING:
            self.service.stop_recording()

    def stop_and_repeat(self) -> None:
        """The loss warning's button: the trial in hand is stopped, kept (not analysed) and armed again."""
        if self.service.state != State.RECORDING:
            return
        try:
            stopped = self.service.stop_to_repeat(self.loss_warning.text())
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        self.arm()
        if self.service.state == State.ARMED:
            self.message.setText(f"trial {stopped['number']} of {stopped['subject_id']} stopped to be repeated (its "
                                 "frames are kept in its folder, listed as interrupted and rejected): press Record "
                                 "or Space to record it again")

    def _analyse(self, event) -> None:
        request = event.request
        self.progress.setRange(0, 0)
        self._analysing = request  # one at a time: the state machine has one trial analysing
        # the result first: the trial folder's PNG plots are drawn after it is on screen (_on_trial_filed)
        job = JobThread(lambda: self.analysis_process.call(AnalysisRequest.run, request, False), "analysis")
        # bound methods of this window, so the results are filed on the GUI thread (the study's connection lives
        # there), not on the job's thread
        job.job.job_finished.connect(self._on_analysed)
        job.job.job_failed.connect(self._on_analysis_failed)
        self._start_job(job)

    def _on_analysed(self, analysis) -> None:
        request = self._analysing
        if getattr(self, "_shut_down", False):  # the study is closed: it lists the trial to analyse again
            return
        self.service.analysis_finished(request, analysis)
        if analysis.result is not None:
            job = JobThread(lambda: self.analysis_process.call(AnalysisRequest.write_plots, request, analysis),
                            "plots")
            job.job.job_failed.connect(lambda message: self.statusBar().showMessage(
                f"the trial's PNG plots were not drawn ({message}); its result and record are filed"))
            self._start_job(job)

    def _on_analysis_failed(self, message: str) -> None:
        if not getattr(self, "_shut_down", False):
            self.service.analysis_failed(self._analysing, message)

    def _on_trial_filed(self, event) -> None:
        self.progress.setRange(0, 1)
        trial, analysis = event.trial, event.analysis
        if analysis is None:
            self.progress.setValue(0)
            self.message.setText(f"analysis of trial {trial['number']} of {trial['subject_id']} failed: "
                                 f"{event.reason}. Its videos are kept: Analyse again from the Subject's trials tab, "
                                 "or arm the next trial")
            self.history.refresh()
            if self._reanalysis_queue is not None:  # the batch goes on; this trial keeps its earlier results
                QTimer.singleShot(0, self._next_reanalysis)
            self.trial_finished.emit(None)
            return
        self.progress.setValue(1)
        self.analysis = analysis
        if event.reanalysis:  # a trial analysed again keeps its review: what moved and why, not "accept or reject"
            self.message.setText(event.reanalysis + self._counts_of(trial))
        else:
            self.message.setText((f"trial {trial['number']} of {trial['subject_id']} analysed: Accept or Reject below "
                                  "act on it (a note helps)" if analysis.result is not None else
                                  f"trial {trial['number']} of {trial['subject_id']}: no estimate ({analysis.error}). "
                                  "Reject it, or record the trial again") + self._counts_of(trial))
        self._show_result(analysis)
        self.history.refresh()
        if self._reanalysis_queue is not None:  # a batch: stay on the list, go on with the next
            QTimer.singleShot(0, self._next_reanalysis)
        else:
            self.tabs.setCurrentWidget(self.result_view)
            self.history.message.setText("")
        self._update_pooled()
        self.trial_finished.emit(analysis)

    def _counts_of(self, trial: dict) -> str:
        """The trial's frame counts as the report gives them (core.study.report.frame_counts_text)."""
        listed = next((t for t in self.study.trials(trial["subject_id"]) if t["id"] == trial["id"]), None)
        return f". {frame_counts_text(listed)}." if listed else ""

    def _on_camera_opened(self, slot: int, info) -> None:
        """A camera that delivers another size than it was calibrated at cannot be measured with; another
        frame rate can, coarser. Both are said at once, in a dialog."""
        self.camera_info[slot] = info
        self._check_camera_formats()

    def _check_camera_formats(self) -> None:
        new = [p for p in self.service.check_cameras(self.camera_info) if p not in self._formats_said]
        if new:
            self._formats_said.update(new)
            self.message.setText(new[0])
            self.notice("Camera format", "\n\n".join(new))

    def _on_camera_failed(self, slot: int, message: str) -> None:
        self.service.interrupt(message)
        named = message if message.startswith(f"camera {slot}") else f"camera {slot}: {message}"
        self.message.setText(f"{named}. Every frame recorded so far was kept.")
        self.reconnect_button.setVisible(True)
        self.notice("Camera stopped", f"Camera {slot} stopped:\n{message}\n\nThe frames recorded so far are kept. "
                                      "Check the cable, then press Reconnect cameras.")

    def notice(self, title: str, text: str) -> None:
        """A non-modal message: the app keeps running (and recording the other camera's state) behind it."""
        box = QMessageBox(QMessageBox.Warning, title, text, QMessageBox.Ok, self)
        box.setModal(False)
        box.show()
        self.last_notice = box

    def review(self, accepted: bool) -> None:
        try:
            self.service.review(accepted, self.note_edit.text())
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        self.note_edit.clear()  # a note belongs to its trial
        trial = self.service.trial
        self.message.setText(f"trial {trial['number']} {'accepted' if accepted else 'rejected'}")
        self.history.refresh()
        self._update_pooled()

    def _on_state_changed(self, event) -> None:
        if event.old == State.RECORDING:  # the service closed the sinks; the capture threads let go of them
            for cam in self.cameras:
                cam.worker.attach_sink(None)
        if event.new == State.ARMED:
            self.note_edit.clear()
            self.loss_warning.setVisible(False)
        if event.new != State.RECORDING:
            self.repeat_button.setVisible(False)
        trial = event.trial
        named = f"trial {trial['number']} of {trial['subject_id']}" if trial else "the trial"
        if event.new == State.ANALYSING:
            self.message.setText(f"analysing {named}... (a few seconds; the cameras stay live)")
        elif event.new == State.INTERRUPTED and event.old == State.RECORDING:
            self.message.setText(f"{named} was interrupted ({event.reason}); its frames are kept")
        self.state_label.setText(event.new.value)
        self._update_buttons(event.new.value)
        self._name_review_buttons()

    def _name_review_buttons(self) -> None:
        """Accept and Reject say which trial they act on."""
        trial = self.service.trial
        suffix = f" trial {trial['number']}" if trial and self.service.state in (State.DONE, State.FAILED) else ""
        self.accept_button.setText("Accept" + suffix)
        self.reject_button.setText("Reject" + suffix)

    def _update_buttons(self, state: str) -> None:
        self.arm_button.setEnabled(state in ("idle", "done", "failed", "interrupted"))
        self.record_button.setEnabled(state == "armed")
        self.stop_button.setEnabled(state == "recording")
        self.accept_button.setEnabled(state == "done")
        self.reject_button.setEnabled(state in ("done", "failed"))
        self._update_calibrate_button()

    def _update_calibrate_button(self) -> None:
        """The wizard captures the rig from the live frames: it opens once both cameras deliver them."""
        cameras_ready = all(n is not None for n in self.newest)
        enabled = cameras_ready and self.service.state in (State.IDLE, State.DONE, State.FAILED, State.INTERRUPTED)
        if self.calibrate_button.isEnabled() != enabled:
            self.calibrate_button.setEnabled(enabled)
        tip = "" if cameras_ready else "waiting for both cameras to deliver frames"
        if self.calibrate_button.toolTip() != tip:
            self.calibrate_button.setToolTip(tip)

    # ---- results -----------------------------------------------------------------------------------------
    def _show_result(self, analysis) -> None:
        d = dict(analysis.summary())
        trial = self.service.trial
        d.update(frames_analysed=d["frames"], lost_frames=[c["drops"] for c in d["sync"]["cameras"]],
                 recorder_drops=trial["drops"] if trial else None)  # the same counts as the study and report
        model, in_fit = fitted_columns(analysis.result, analysis.t_s)
        self._show_trial_view(f"Result of trial {trial['number']} of {trial['subject_id']}" if trial else
                                    "Result of the last trial", analysis.t_s, analysis.measured_theta_rad(), model,
                                    in_fit, d)

    def show_past_trial(self, trial: dict) -> None:
        """A trial picked in the history, shown as after its recording (from its filed record)."""
        title = f"Trial {trial['number']} of {trial['subject_id']}, {trial['started_utc'][:10]}"
        trial = {**trial, "frames_analysed": trial.get("result_frames"), "recorder_drops": trial["drops"]}
        try:
            rec = read_fitted_record(self.study, trial)
        except AnkleCamError as exc:
            self._show_trial_view(title, [], None, None, [], trial)
            self.history.message.setText(f"no plot for trial {trial['number']}: {exc}")
        else:
            self._show_trial_view(title, rec.t_s, rec.theta_rad, rec.theta_model_rad, rec.in_release_fit, trial)
        self.tabs.setCurrentWidget(self.result_view)
        self.message.setText(self._past_trial_text(trial))

    def _past_trial_text(self, shown: dict) -> str:
        """The left panel's words while a past trial is shown: which one, and what its buttons act on."""
        text = (f"Showing trial {shown['number']} of {shown['subject_id']} ({shown['started_utc'][:10]}, "
                f"{shown['state']}): accept or reject it in the Subject's trials tab.")
        current = self.service.trial
        if current is not None and self.service.state in (State.DONE, State.FAILED):
            if current["id"] == shown["id"]:
                return (f"Showing trial {shown['number']} of {shown['subject_id']}, the one just recorded: Accept "
                        "and Reject below act on it.")
            text += (f" Accept and Reject below act on trial {current['number']} of {current['subject_id']}, the "
                     "one just recorded.")
        return text

    def reanalyse(self, trial_id: int) -> None:
        try:
            self.service.reanalyse(trial_id)
        except AnkleCamError as exc:
            self.history.message.setText(str(exc))
            return
        self.history.message.setText("analysing again (the earlier result is kept)...")

    def reanalyse_subject(self, subject_id: str) -> None:
        """Every recorded trial of the subject analysed again, one after the other, with progress."""
        self._reanalysis_queue = [t["id"] for t in self.study.trials(subject_id)
                                  if t["state"] in ("done", "failed", "interrupted")]
        self._reanalysis_total = len(self._reanalysis_queue)
        self._next_reanalysis()

    def _next_reanalysis(self) -> None:
        queue = self._reanalysis_queue
        if queue is None:
            return
        if not queue:
            self._reanalysis_queue = None
            n = self._reanalysis_total
            self.history.message.setText(f"{n} trial{'s' if n != 1 else ''} analysed again (the earlier results are "
                                         "kept)")
            return
        trial_id = queue.pop(0)
        done = self._reanalysis_total - len(queue)
        try:
            self.service.reanalyse(trial_id)
        except AnkleCamError as exc:
            self.history.message.setText(f"trial {done} of {self._reanalysis_total} not analysed again: {exc}")
            QTimer.singleShot(0, self._next_reanalysis)
            return
        self.history.message.setText(f"analysing again: {done} of {self._reanalysis_total}...")

    def _on_subject_changed(self, subject_id: str) -> None:
        self.history.set_subject(subject_id)
        self._update_pooled()

    def _update_pooled(self) -> None:
        """The subject's pooled estimate, fitted in the analysis process (records read here, on the study's
        thread); shown when it comes back."""
        subject = self._subject_id()
        if not subject:
            return
        try:
            key = pooled_key(self.study, subject)
            kept = self.study.cached_pooled(subject, key)  # kept with the study: the same results, the same code
            data = subject_records(self.study, subject) if kept is None else None
        except AnkleCamError as exc:
            self.history.set_pooled(subject, None, str(exc))
            return
        if kept is not None:
            self.history.set_pooled(subject, *kept)
            return
        if len(data.records) < 2:
            self.history.set_pooled(subject, *pooled_estimate(data))  # says why, without a fit
            return
        self.history.set_pooled(subject, None, "fitting...")
        job = JobThread(lambda: self.analysis_process.call(pooled_estimate, data), "pooled")
        job.job.job_finished.connect(lambda result, subject=subject, key=key: self.pooled_fitted.emit(subject, key,
                                                                                                     result))
        job.job.job_failed.connect(lambda message, subject=subject: self.history.set_pooled(subject, None, message))
        self._start_job(job)

    def _keep_pooled(self, subject: str, key: str, result) -> None:
        """Kept with the study (so an export never fits it again), then shown."""
        try:
            self.study.cache_pooled(subject, key, *result)
        except AnkleCamError as exc:
            self.history.message.setText(f"the pooled estimate could not be kept with the study: {exc}")
        self.history.set_pooled(subject, *result)

    def _start_job(self, job: JobThread) -> None:
        self.jobs = [j for j in self.jobs if j.thread.isRunning()]  # finished jobs need no keeping
        self.jobs.append(job)
        job.start()

    # ---- subjects, calibration, report -------------------------------------------------------------------
    def _refresh_subjects(self, select: str | None = None) -> None:
        self.subject_combo.clear()
        for s in self.study.subjects():
            self.subject_combo.addItem(s.id)
        if select:
            self.subject_combo.setCurrentText(select)

    def add_subject(self) -> None:
        self.subject_dialog = SubjectDialog(self, self.study.add_subject)
        self.subject_dialog.accepted.connect(lambda: self._refresh_subjects(select=self.subject_dialog.saved.id))
        self.subject_dialog.open()

    def edit_subject(self) -> None:
        subject_id = self._subject_id()
        if not subject_id:
            self.message.setText("add a subject first")
            return
        self.subject_dialog = SubjectDialog(self, self.study.update_subject, self.study.subject(subject_id))
        self.subject_dialog.accepted.connect(self._subject_edited)
        self.subject_dialog.open()

    def _subject_edited(self) -> None:
        s = self.subject_dialog.saved
        self.message.setText(f"{s.id}: {s.mass_kg:g} kg, {s.height_m:g} m saved; trials analysed before keep their "
                             "results (Analyse again uses the new values)")
        self.history.refresh()

    def _show_calibration(self) -> None:
        if self.calibration is None:
            self.calibration_label.setText("<b style='color:#c62828'>No calibration</b>: run Calibrate... with the "
                                           "rig in view")
        else:
            loo = self.calibration.loo
            verdict = calibration_verdict(self.calibration)
            colour = LEVEL_COLOURS[verdict.level]
            self.calibration_label.setText(
                f"Calibration #{self.calibration_id}, {self.calibration.created_utc[:16].replace('T', ' ')} UTC, "
                + (f"LOO {loo['mean']:.2f} mm: " if loo else "")
                + f"<b style='color:{colour}'>{verdict.level}</b>")
            self.calibration_label.setToolTip(verdict.text())

    def camera_records(self) -> tuple:
        """What to keep of each camera with a new calibration (its info, USB port and a frame of its view)."""
        records = []
        for slot, cam in enumerate(self.cameras):
            info, newest = self.camera_info.get(slot), self.newest[slot]
            records.append(camera_record(info, newest[0].image, getattr(cam.worker.source, "usb_path", ""))
                           if info is not None and newest is not None else None)
        return tuple(records)

    def _check_views(self) -> None:
        """Once per camera and calibration, as its first frame arrives: is it as it was calibrated?"""
        for slot, newest in enumerate(self.newest):
            key = (self.calibration_id, slot)
            if newest is None or key in self._views_checked or slot not in self.camera_info:
                continue
            self._views_checked.add(key)
            problems = self.service.check_camera_view(slot, self.camera_info[slot], newest[0].image)
            if problems:
                self.message.setText(problems[0])
                self.notice("Camera changed since calibration", "\n\n".join(problems))

    def set_calibration(self, cal) -> None:
        try:
            self.service.set_calibration(cal)
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        if self.message.text().startswith("calibrate the cameras first"):
            self.message.setText("calibrated: add a subject, then arm a trial")
        self._show_calibration()
        self._check_camera_formats()

    def open_wizard(self) -> None:
        from app.wizard import CalibrationWizard

        self.wizard = CalibrationWizard(self)
        self.wizard.open()

    def export_report(self, kind: str = "csv") -> None:
        """The subject's report: 'csv' or 'pdf' to a file the clinician names, or 'print'. Written in the
        analysis process from a read-only view of the study (the pooled fit and the plots take seconds)."""
        subject = self._subject_id()
        if not subject:
            self.message.setText("add a subject first")
            return
        if kind == "print":
            job = JobThread(lambda: self.analysis_process.call(report_page_images, self.study.folder, subject),
                            "report")
            job.job.job_finished.connect(self._print_pages)
        else:
            suffix, name = {"csv": ("csv", "CSV (*.csv)"), "pdf": ("pdf", "PDF (*.pdf)")}[kind]
            start = Path(last_folder(self.study.folder)) / f"{subject}-report.{suffix}"
            path, _ = QFileDialog.getSaveFileName(self, f"Export the {suffix.upper()} report", str(start), name)
            if not path:
                return
            remember_folder(Path(path).parent)
            job = JobThread(lambda: self.analysis_process.call(write_report_of_study, self.study.folder, subject,
                                                               path, kind), "report")
            job.job.job_finished.connect(lambda written: self._say_report(f"report written: {written.out}"))
        job.job.job_failed.connect(lambda message: self.notice("Report not written", message))
        self._say_report("making the report...")
        self._start_job(job)

    def _say_report(self, text: str) -> None:
        self.message.setText(text)
        self.history.message.setText(text)

    def _print_pages(self, images: list) -> None:
        printer = QPrinter(QPrinter.HighResolution)
        printer.setPageSize(QPageSize(QPageSize.A4))
        dialog = QPrintDialog(printer, self)
        if dialog.exec() != QDialog.Accepted:
            self._say_report("printing cancelled")
            return
        painter = QPainter()
        if not painter.begin(printer):
            self.notice("Not printed", "the printer could not be started; check it is on and chosen")
            return
        for i, data in enumerate(images):
            if i:
                printer.newPage()
            image = QImage.fromData(data, "PNG")
            page = painter.viewport()
            size = image.size().scaled(page.size(), Qt.KeepAspectRatio)
            painter.drawImage(QRect(page.x(), page.y(), size.width(), size.height()), image)
        painter.end()
        self._say_report(f"report sent to the printer ({len(images)} pages)")

    # ---- studies -----------------------------------------------------------------------------------------
    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        here = str(self.study.folder.resolve())
        for folder in recent_studies():
            if folder != here:
                missing = not Path(folder).exists()
                action = self.recent_menu.addAction(folder + (" (not found)" if missing else ""))
                action.triggered.connect(lambda _=False, folder=folder: self.open_study(folder))
        if self.recent_menu.isEmpty():
            self.recent_menu.addAction("(none yet)").setEnabled(False)

    def _busy_with_a_trial(self) -> bool:
        if self.service.state in (State.ARMED, State.RECORDING, State.ANALYSING):
            self.message.setText(f"a trial is {self.service.state.value}: finish it before opening another study")
            return True
        return False

    def open_study(self, folder: str | None = None) -> bool:
        """Switch to another, existing study (a folder with its study.sqlite): checked to open here first, then
        this window closes and the app opens again on it. Nothing is ever created here (File > New study... does
        that): a missing folder is refused with its path. Refused while a trial is recording or analysing."""
        if self._busy_with_a_trial():
            return False
        if folder is None:
            folder = QFileDialog.getExistingDirectory(self, "Open a study folder",
                                                      last_folder(self.study.folder.parent))
            if not folder:
                return False
            remember_folder(Path(folder).parent)
        if not Path(folder).exists():
            self.message.setText(study_not_found_text(folder))
            self.notice("Study not found", study_not_found_text(folder))
            return False
        return self._switch_to(folder, create=False)

    def new_study(self) -> bool:
        """File > New study...: a new folder, named in a dialog, made into an empty study; then the app opens on
        it. An existing folder that is not empty is refused (a study is never made over other files)."""
        if self._busy_with_a_trial():
            return False
        path, _ = QFileDialog.getSaveFileName(self, "New study: name its folder",
                                              last_folder(self.study.folder.parent))
        if not path:
            return False
        folder = Path(path)
        remember_folder(folder.parent)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            self.notice("Study not created", f"{folder} already exists and is not an empty folder: choose a new name "
                                             "(to open an existing study, use File > Open study...)")
            return False
        if not folder.parent.is_dir():
            self.notice("Study not created", study_not_found_text(folder.parent))
            return False
        return self._switch_to(str(folder), create=True)

    def _switch_to(self, folder: str, *, create: bool) -> bool:
        if Path(folder).resolve() == self.study.folder.resolve():
            self.message.setText(f"{folder} is the study already open")
            return False
        try:
            Study(folder, create=create).close()  # opens it, and lets go at once: the new window takes it
        except AnkleCamError as exc:
            hint = "" if create else "\n\nTo start a study there, use File > New study..."
            self.notice("Study not opened", f"{folder} cannot be opened as a study:\n{exc}{hint}")
            return False
        remember_study(folder)
        self.study_switch_requested.emit(str(folder))
        self.close()
        return True

    # ---- shutdown ----------------------------------------------------------------------------------------
    def shutdown(self) -> None:
        if getattr(self, "_shut_down", False):
            return
        self._shut_down = True
        self.service.close()  # a recording in progress is kept as interrupted
        self.timer.stop()
        for cam in self.cameras:
            cam.stop()
        for job in self.jobs:
            job.wait()
        self.analysis_process.shutdown()

    def closeEvent(self, event) -> None:
        """Closing while a trial records asks first (its frames are kept either way, as interrupted); a quit
        by SIGTERM or Ctrl+C in the terminal does not ask: nobody may be there to answer."""
        from app.launcher import TERMINATION_SIGNALS_RECEIVED

        if self.service.state == State.RECORDING and not TERMINATION_SIGNALS_RECEIVED:
            trial = self.service.trial
            box = QMessageBox(QMessageBox.Question, "A trial is recording",
                              f"Trial {trial['number']} of {trial['subject_id']} is recording. Close AnkleCam "
                              "anyway? The frames recorded so far are kept and the trial is listed as "
                              "interrupted.", QMessageBox.Yes | QMessageBox.No, self)
            box.setObjectName("closeWhileRecording")
            box.setDefaultButton(QMessageBox.No)
            self.close_question = box
            # while the question is open the recording goes on, but does not stop by itself: after Yes the trial
            # ends as the question says (interrupted), never analysed or half-analysed behind it
            held = self.service.auto_stop, self.service.max_record_s
            self.service.auto_stop, self.service.max_record_s = False, None
            box.exec()
            self.service.auto_stop, self.service.max_record_s = held
            if box.standardButton(box.clickedButton()) != QMessageBox.Yes:
                event.ignore()
                return
        self.shutdown()
        super().closeEvent(event)
