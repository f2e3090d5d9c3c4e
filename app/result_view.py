"""One trial's result on screen: the sway angle measured with the fitted model over it, the residual of the fit
below (a poor fit is seen, not guessed), and the numbers with their 95 % intervals and a verdict. The same view
shows the trial just recorded and any past trial picked in the subject's history."""

from __future__ import annotations

import html

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QGroupBox, QLabel, QVBoxLayout

from core.study.formatting import trial_figures
from core.study.records import FiledResult, FiledTrial, result_of

LEVEL_COLOURS = {"good": "#2e7d32", "acceptable": "#ef6c00", "redo": "#c62828"}  # a calibration's verdict
K_FREQ_AGREEMENT_TIP = ("k_freq: the stiffness from the natural frequency of the sway (FFT), corrected for damping: "
                        "an independent cross-check of k. Agreement within 10 % is expected.")
COUNTS_TIP = ("frames analysed: the frame pairs of the two cameras (paired by timestamp); without a 3D position: "
              "a marker not seen by both cameras, or off its rays; lost: frames missing from each camera's "
              "recording (gaps in its timestamps), of which the recorder dropped the part it could not write in "
              "time.")
RESIDUAL_TIP = ("residual: measured minus fitted angle. RMS near the marker noise and an autocorrelation at 1 s "
                "near 0 mean the model describes the trial; a larger autocorrelation means it misses part of the "
                "motion (look at the residual plot).")


def _estimate_html(e) -> str:
    """'<b>k</b> = 966.8 N m/rad <grey>(95 % CI 965.5 to 968.1)</grey>': the one formatter's text."""
    label = {"k": "<b>k</b>", "k_s": "<b>k<sub>s</sub></b>", "b": "<b>b</b>"}[e.name]
    if e.shown.value is None:
        return f"{label}: none"
    return (f"{label} = {e.shown.value} {e.unit} "
            f"<span style='color:#555'>(95 % CI {e.shown.interval_text()})</span>")


def result_html(source: FiledTrial | FiledResult | None, recorder_drops=None) -> str:
    """The result's text: verdict, label, k (the number to report) with its interval, k_s, b, the two
    cross-checks (FFT natural frequency, the paper's EKF) with their agreement, the residual figures, frames
    and drops, warnings. source: a trial as the study returns it, or a fresh analysis' result
    (core.study.records.result_from_summary); recorder_drops: the frames each camera's recorder dropped (the
    trial's drops), None when not known. Every figure is the one formatter's (core.study.formatting)."""
    figures = trial_figures(source)
    f = figures.fixed
    d = result_of(source)
    warnings = d.warnings if d is not None else ()
    warn = "".join(f"<br><span style='color:#e65100'>{html.escape(w)}</span>" for w in warnings)
    frames, missing = (d.frames, d.frames_missing) if d is not None else (None, None)
    counts = f"frames {frames} analysed, {missing} without a 3D position"
    lost, dropped = d.lost_frames if d is not None else None, recorder_drops
    if lost and any(lost):
        counts += f"; lost {' / '.join(str(x) for x in lost)}"
        if dropped and any(dropped):
            counts += f" (the recorder dropped {' / '.join(str(x) for x in dropped)} of them)"
    source = {"video": "markers tracked in the recorded videos",
              "live": "markers as the live view found them"}.get(figures.marker_source or "", "")
    if not figures.has_estimate:
        return (f"<b>No estimate</b><br>{html.escape(figures.no_estimate_reason)}<br>{counts}"
                + (f"<br>{source}" if source else "") + warn)
    verdict = (f"<b style='color:#c62828'>Poorly determined</b> ({html.escape(figures.determined[8:])}): do not "
               "report it alone" if figures.determined.startswith("poorly")
               else "<b style='color:#2e7d32'>Well determined</b>")
    e = figures.estimates
    lines = [verdict,
             "<i>effective stiffness from hold-and-release"
             + (f", {f['release_amplitude_deg'].value}&deg; release" if f["release_amplitude_deg"].value is not None
                else "") + "</i>",
             _estimate_html(e["k"]) + " <span style='color:#555'>(report this)</span>",
             _estimate_html(e["k_s"]), _estimate_html(e["b"])]
    if f["zeta"].value is not None and f["omega_n"].value is not None:
        lines.append(f"&zeta; = {f['zeta'].value}, &omega;<sub>n</sub> = {f['omega_n'].text()}")
    lines.append(f"k/mgh = {f['k_over_mgh'].value}, h = {f['h_m'].text()}")
    if f["k_freq_corrected"].value is not None:
        lines.append(f"k<sub>freq</sub> corrected for damping = {f['k_freq_corrected'].text()} "
                     f"({f['k_freq_corrected_vs_k_percent'].value:+} % from k); FFT peak "
                     f"{f['k_freq'].text()}")
    else:
        lines.append(f"k<sub>freq</sub>: none ({html.escape(d.k_freq_reason or 'no clear peak')})")
    if f["ekf_b"].value is not None:
        lines.append(f"paper's EKF: b {f['ekf_b'].text()} ({f['ekf_b_vs_b_percent'].value:+} %), "
                     f"k<sub>s</sub> {f['ekf_k_s'].text()} ({f['ekf_k_s_vs_k_s_percent'].value:+} %)")
    residual = ", ".join(p for p in (
        f"RMS {f['residual_rms_deg'].value}&deg;" if f["residual_rms_deg"].value is not None else "",
        f"autocorrelation at 1 s {f['residual_autocorrelation_1s'].value:+}"
        if f["residual_autocorrelation_1s"].value is not None else "") if p)
    if residual:
        lines.append(f"residual {residual}")
    lines.append(counts + (f"; {source}" if source else ""))
    return "<br>".join(lines) + warn


# the EKF plots' key sits beside them, not over them: a legend inside plots this small covered the filter's start
EKF_KEY_HTML = ("<span style='color:#1565c0'><b>&#9472;&#9472;</b></span> the paper's EKF, shaded blue: its 95 % "
                "band<br><span style='color:#c62828'><b>- -</b></span> the reported estimate, shaded red: its 95 % "
                "interval")

EKF_TIP = ("The paper's method (the augmented-state hybrid EKF, last pass over the recoil): its b and k_s as they "
           "settle along the record, with the filter's 95 % band, beside the reported estimate (release model, "
           "dashed) and its 95 % interval (shaded). The two should end close; a large gap is said in the text.")


class _EstimatePanel:
    """One quantity's plot: the EKF's track and band, the reported value and its interval."""

    def __init__(self, plot: pg.PlotItem, name: str, label: str):
        self.plot = plot
        plot.setLabel("left", label)
        plot.setLabel("bottom", "time", units="s")
        plot.getAxis("left").enableAutoSIPrefix(False)
        self.upper = pg.PlotDataItem(pen=pg.mkPen(None))
        self.lower = pg.PlotDataItem(pen=pg.mkPen(None))
        self.band = pg.FillBetweenItem(self.lower, self.upper, brush=pg.mkBrush(21, 101, 192, 45))
        plot.addItem(self.band)
        self.track = plot.plot(pen=pg.mkPen("#1565c0", width=2), name="paper's EKF")
        self.reported = pg.InfiniteLine(angle=0, movable=False,
                                        pen=pg.mkPen("#c62828", width=2, style=Qt.DashLine))
        plot.addItem(self.reported)
        self.interval = pg.LinearRegionItem(orientation="horizontal", movable=False,
                                            brush=pg.mkBrush(198, 40, 40, 40), pen=pg.mkPen(None))
        plot.addItem(self.interval)

    def clear(self) -> None:
        for item in (self.track, self.upper, self.lower):
            item.setData([], [])
        self.reported.setVisible(False)
        self.interval.setVisible(False)

    def show(self, t_s, track, sd, value: float, low: float | None, high: float | None) -> None:
        """t_s, track, sd: (M,) s and the quantity's EKF estimate and 1-sigma; value, low, high: the reported
        estimate and its interval as printed (an open end is drawn to the plot's edge)."""
        t, x, s = (np.asarray(a, float) for a in (t_s, track, sd))
        self.track.setData(t, x)
        self.upper.setData(t, x + 1.96 * s)
        self.lower.setData(t, x - 1.96 * s)
        self.reported.setPos(value)
        self.reported.setVisible(True)
        # the EKF's start is far off by design (it settles along the record): the view spans its second half
        settled = x[len(x) // 2:]
        span = [v for v in (value, low, high, *settled[np.isfinite(settled)]) if v is not None]
        lo_view, hi_view = min(span), max(span)
        pad = 0.25 * max(hi_view - lo_view, 0.02 * abs(value), 1e-6)
        self.interval.setRegion((low if low is not None else lo_view - 10 * pad,
                                 high if high is not None else hi_view + 10 * pad))
        self.interval.setVisible(True)
        self.plot.setYRange(lo_view - pad, hi_view + pad, padding=0)
        self.plot.setXRange(float(t[0]), float(t[-1]), padding=0.02)


class ResultView(QGroupBox):
    """theta measured and fitted (the samples fitted shaded), the residual, and the numbers."""

    def __init__(self):
        super().__init__("Result of the last trial")
        r = self.grid = QGridLayout(self)
        self.theta_plot = pg.PlotWidget()
        self.theta_plot.setLabel("left", "theta", units="deg")
        self.theta_plot.setLabel("bottom", "time", units="s")
        # bottom right: the record holds its push low on the left and settles at the lean on the right
        self.theta_plot.addLegend(offset=(-10, -10))
        self.theta_measured = self.theta_plot.plot(pen=None, symbol="o", symbolSize=3, symbolBrush="#757575",
                                                   symbolPen=None, name="measured")
        self.theta_estimated = self.theta_plot.plot(pen=pg.mkPen("#c62828", width=2), name="fitted model")
        self.fitted_region = pg.LinearRegionItem(movable=False, brush=pg.mkBrush(255, 152, 0, 40))
        self.fitted_region.setVisible(False)
        self.theta_plot.addItem(self.fitted_region)
        r.addWidget(self.theta_plot, 0, 0)
        self.residual_plot = pg.PlotWidget()
        self.residual_plot.setLabel("left", "residual (deg)")
        # no SI scaling: "(x0.001)" beside +-400 reads as hundreds of degrees; tenths of a degree are plain
        self.residual_plot.getAxis("left").enableAutoSIPrefix(False)
        self.residual_plot.setLabel("bottom", "time", units="s")
        self.residual_plot.setToolTip(RESIDUAL_TIP)
        self.residual_curve = self.residual_plot.plot(pen=pg.mkPen("#455a64", width=1), symbol="o", symbolSize=2,
                                                      symbolBrush="#455a64", symbolPen=None)
        self.residual_plot.addLine(y=0.0, pen=pg.mkPen("#c62828", width=1))
        self.residual_plot.setXLink(self.theta_plot)
        r.addWidget(self.residual_plot, 1, 0)
        self.ekf_plots = pg.GraphicsLayoutWidget()
        self.ekf_plots.setObjectName("ekfPlots")
        self.ekf_plots.setToolTip(EKF_TIP)
        self.ekf_panels = {name: _EstimatePanel(self.ekf_plots.addPlot(row=0, col=col), name, label)
                           for col, (name, label) in enumerate((("b", "b (N m s/rad)"), ("k_s", "k_s (N m/rad)")))}
        r.addWidget(self.ekf_plots, 2, 0)
        self.ekf_note = QLabel("")
        self.ekf_note.setObjectName("ekfNote")
        self.ekf_note.setWordWrap(True)
        self.ekf_note.setVisible(False)
        r.addWidget(self.ekf_note, 3, 0)
        r.setRowStretch(0, 3)
        r.setRowStretch(1, 1)
        r.setRowStretch(2, 2)
        self.label = QLabel("No trial yet: arm with Space, record, and the result of the trial appears here.")
        self.label.setObjectName("resultLabel")
        self.label.setTextFormat(Qt.RichText)
        self.label.setWordWrap(True)
        self.label.setMinimumWidth(300)
        self.label.setMaximumWidth(400)
        self.label.setAlignment(Qt.AlignTop | Qt.AlignLeft)
        self.label.setToolTip(K_FREQ_AGREEMENT_TIP + "\n\n" + RESIDUAL_TIP + "\n\n" + COUNTS_TIP)
        side = QVBoxLayout()
        side.setContentsMargins(0, 0, 0, 0)
        side.addWidget(self.label, 1)
        self.ekf_key = QLabel(EKF_KEY_HTML)
        self.ekf_key.setObjectName("ekfKey")
        self.ekf_key.setTextFormat(Qt.RichText)
        self.ekf_key.setWordWrap(True)
        self.ekf_key.setMaximumWidth(400)
        self.ekf_key.setAlignment(Qt.AlignBottom | Qt.AlignLeft)
        self.ekf_key.setToolTip(EKF_TIP)
        self.ekf_key.setVisible(False)
        side.addWidget(self.ekf_key)
        r.addLayout(side, 0, 1, 4, 1)
        for plot in (self.theta_plot, self.residual_plot, self.ekf_plots):  # no empty axes before there is data
            plot.setVisible(False)
        r.setColumnStretch(0, 1)
        r.setColumnStretch(1, 0)

    def show_trial(self, title: str, t_s, theta_rad, theta_model_rad, in_fit, source: FiledTrial | FiledResult,
                   recorder_drops=None) -> None:
        """t_s, theta_rad, theta_model_rad: (N,) s and rad (NaN = none); in_fit: (N,) bool, the samples the
        reported b and k_s were fitted to; source: the result's figures (a trial as the study returns it, or a
        fresh analysis' result: core.study.records.result_from_summary); recorder_drops: as result_html's."""
        self.setTitle(title)
        self.theta_plot.setVisible(True)
        t_s = np.asarray(t_s, float)
        if theta_rad is None or len(t_s) == 0:
            self.theta_measured.setData([], [])
        else:
            self.theta_measured.setData(t_s, np.degrees(theta_rad))
        model = np.asarray(theta_model_rad if theta_model_rad is not None else np.full(len(t_s), np.nan), float)
        has_model = np.isfinite(model)
        result = result_of(source)
        # nothing of another trial's fit may stay beside this one
        if result is None or result.k is None or not has_model.any():
            self.theta_estimated.setData([], [])
            self.residual_curve.setData([], [])
            self.fitted_region.setVisible(False)
            self.residual_plot.setVisible(False)  # no fit, no residual: no empty axes, the record takes the room
            self.grid.setRowStretch(1, 0)
        else:
            self.residual_plot.setVisible(True)
            self.grid.setRowStretch(1, 1)
            self.theta_estimated.setData(t_s[has_model], np.degrees(model[has_model]))
            both = has_model & np.isfinite(theta_rad)
            self.residual_curve.setData(t_s[both], np.degrees(np.asarray(theta_rad)[both] - model[both]))
            fitted = np.asarray(in_fit, bool)
            if fitted.any():
                self.fitted_region.setRegion((t_s[fitted][0], t_s[fitted][-1]))
            self.fitted_region.setVisible(bool(fitted.any()))
        self._show_estimates(source)
        self.label.setText(result_html(source, recorder_drops))

    def _show_estimates(self, source: FiledTrial | FiledResult) -> None:
        """The paper's EKF b and k_s along the recoil (with the filter's 95 % band) beside the reported value and
        its 95 % interval; without them, the reason in words instead of empty axes."""
        figures = trial_figures(source)
        result = result_of(source)
        ekf = result.ekf_cross_check if result is not None else None
        if not figures.has_estimate:
            why = f"no b and k_s plot: no estimate ({figures.no_estimate_reason or 'see above'})"
        elif not ekf:
            why = ("no b and k_s plot: the paper's EKF gave no pass over this trial (it diverged, or the trial was "
                   "analysed by an older AnkleCam: analyse it again)")
        else:
            why = ""
        self.ekf_plots.setVisible(not why)
        self.ekf_key.setVisible(not why)
        self.grid.setRowStretch(2, 0 if why else 2)
        self.ekf_note.setText(why)
        self.ekf_note.setVisible(bool(why))
        for name, panel in self.ekf_panels.items():
            if why:
                panel.clear()
            else:
                e = figures.estimates[name]
                panel.show(ekf.t_s, getattr(ekf, f"{name}_track"), getattr(ekf, f"{name}_sd"), float(e.shown.value),
                           None if e.shown.low is None else float(e.shown.low),
                           None if e.shown.high is None else float(e.shown.high))
