"""The live part of the window: each camera's newest frame with its figures, the live sway angle's plot, its
quality light and lines. What they say is computed in core (core.sway.live: FrameTally's counts, loss_warning,
live_status); this only shows it, many times a second, without moving the layout."""

from __future__ import annotations

import time

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QGroupBox, QHBoxLayout, QLabel, QVBoxLayout

from app.live_view import SteadyLabel, camera_line, set_text, steady_range, with_gaps
from app.hold_view import HoldView
from core.study.session import Action, allows
from core.study.trials import LIVE_WINDOW_S
from core.sway.live import GOOD_RESIDUAL_PX, live_status, loss_warning

LIGHT_COLOURS = {"good": "#2e7d32", "poor": "#f9a825", "lost": "#c62828"}


class LivePanel(QGroupBox):
    """The live sway angle: the last LIVE_WINDOW_S of theta (a missing frame pair is a gap), the quality light,
    the sway line and how far apart the two cameras took their frames."""

    def __init__(self):
        super().__init__("Live sway angle")
        lay = QVBoxLayout(self)
        self.plot = pg.PlotWidget()
        self.plot.setLabel("left", "theta", units="deg")
        self.plot.setLabel("bottom", "time", units="s")
        self.curve = self.plot.plot(pen=pg.mkPen("#1565c0", width=2))
        self.plot.setMouseEnabled(False, False)
        self.plot.hideButtons()
        self.plot.setXRange(-LIVE_WINDOW_S, 0.0, padding=0.0)
        self.plot.disableAutoRange()
        self._y_range = None
        lay.addWidget(self.plot, 1)
        row = QHBoxLayout()
        self.quality_light = QLabel()
        self.quality_light.setFixedSize(18, 18)
        row.addWidget(self.quality_light)
        self.label = SteadyLabel("no markers yet", "sway +10.00 deg, 3D fit good, COG 1.000 m")
        row.addWidget(self.label, 1)
        lay.addLayout(row)
        self.label.setToolTip("sway: the body's angle from the vertical (forward +), as the analysis measures "
                              "it. COG: the COG marker's height above the ankle axis. 3D fit: whether the two "
                              f"cameras' sight lines to each marker meet (good under {GOOD_RESIDUAL_PX:g} px "
                              "apart, which a good calibration gives; poor means check the calibration or a "
                              "marker partly hidden). The light: green good, amber poor, red markers not seen.")
        self.sync_label = SteadyLabel("", "the two cameras' frames 99 ms apart (coarse)")  # own line
        self.sync_label.setToolTip("How far apart in time the two cameras took the newest pair of frames. The "
                                   "analysis lines the cameras up to a fraction of a frame, so a steady "
                                   "difference costs nothing; over half a frame it says coarse (the live angle is "
                                   "then rougher than the analysed one).")
        lay.addWidget(self.sync_label)
        self.hold = HoldView()  # issue 34, item 7: fed while a trial records
        lay.addWidget(self.hold)
        self._hold_fed_s = 0.0

    def feed_hold(self, service) -> None:
        """The hold's reading from the live angle since Record, five times a second while recording."""
        sinks = service.sinks
        if not allows(service.state, Action.STOP) or not sinks:
            if self.hold.last is not None:
                self.hold.clear()
            return
        now = time.monotonic()
        if now - self._hold_fed_s < 0.2 or not service.live_t:
            return
        self._hold_fed_s = now
        t = np.fromiter(service.live_t, float)
        since = t >= sinks[0].start_s
        self.hold.update_from(t[since], np.fromiter(service.live_theta, float)[since], sinks[0].start_s)

    def show_trace(self, live_t, live_theta, gap_s: float) -> None:
        """live_t, live_theta: the service's live trace (monotonic s, rad), drawn in degrees up to now."""
        if not live_t:
            return
        t = np.fromiter(live_t, float)
        t -= t[-1]
        deg = np.degrees(np.fromiter(live_theta, float))
        t_plot, deg_plot = with_gaps(t, deg, gap_s)
        self.curve.setData(t_plot, deg_plot, connect="finite")  # a frame pair missing is a gap
        y_range = steady_range(float(deg.min()), float(deg.max()), self._y_range)
        if y_range != self._y_range:
            self._y_range = y_range
            self.plot.setYRange(*y_range, padding=0.0)

    def show_status(self, status) -> None:
        """status: a core.sway.live.LiveStatus, or None (nothing new to say)."""
        if status is None:
            return
        colour = LIGHT_COLOURS[status.light]
        if self.quality_light.property("colour") != colour:  # a new style sheet re-polishes the widget
            self.quality_light.setProperty("colour", colour)
            self.quality_light.setStyleSheet(f"background: {colour}; border-radius: 9px;")
        set_text(self.label, status.text)
        if status.sync_text is not None:
            set_text(self.sync_label, status.sync_text)


def refresh_live(rig, service, views, panel: LivePanel, loss_label: QLabel) -> None:
    """One refresh of everything live: each camera's view and figures, the loss warning while a trial records
    (it stays up after the stop, until the next trial is armed), the live plot and its status."""
    recording = allows(service.state, Action.STOP)
    warnings = []
    sinks = service.sinks
    for k, view in enumerate(views):
        worker = rig.worker(k)
        counts = worker.tally.counts()
        not_recorded = sinks[k].dropped if len(sinks) > k else 0
        if rig.newest[k] is not None:
            frame, fix = rig.newest[k]
            view.show_frame(frame, fix)
            info = worker.source.info
            notes = f" - {'; '.join(info.notes)}" if info is not None and info.notes and not info.simulated else ""
            set_text(view.stats, camera_line(counts, not_recorded) + notes)
        if recording:
            warnings.append(loss_warning(k, counts, not_recorded))
    text = " ".join(w for w in warnings if w)
    if text:
        set_text(loss_label, text)
        loss_label.setVisible(True)
    gap_s = rig.gap_s()
    panel.feed_hold(service)
    panel.show_trace(service.live_t, service.live_theta, gap_s)
    panel.show_status(live_status(service.last_point, rig.newest_frame_t_s(),
                                  calibrated=service.calibration is not None, gap_s=gap_s))
