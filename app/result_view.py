"""One trial's result on screen: the sway angle measured with the fitted model over it, the residual of the fit
below (a poor fit is seen, not guessed), and the numbers with their 95 % intervals and a verdict. The same view
shows the trial just recorded and any past trial picked in the subject's history."""

from __future__ import annotations

import html

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QGroupBox, QLabel

from core.analysis.release import interval_text, shown_digits
from core.study.report import k_freq_vs_k_percent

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


def _digits(d: dict, name: str, least: int) -> int:
    se = d.get(f"{name}_se")
    return shown_digits(se if se is not None else float("nan"), least)


def _value(d: dict, name: str, least_digits: int) -> str:
    """'1000.3 &plusmn; 0.4': as many decimals as the SE needs to show (see shown_digits)."""
    se, digits = d.get(f"{name}_se"), _digits(d, name, least_digits)
    return f"{d[name]:.{digits}f}" + (f" &plusmn; {se:.{digits}f}" if se is not None else "")


def _ci(d: dict, name: str, least_digits: int) -> str:
    lo_hi = d.get(f"{name}_ci95")
    return (f" <span style='color:#555'>(95 % CI {interval_text(lo_hi, _digits(d, name, least_digits))})</span>"
            if lo_hi else "")


def result_html(d: dict) -> str:
    """The result's text: verdict, label, k (the number to report) with its interval, k_s, b, the FFT
    cross-check with its agreement, the residual figures, frames and drops, warnings."""
    warn = "".join(f"<br><span style='color:#e65100'>{html.escape(w)}</span>" for w in d.get("warnings") or [])
    counts = f"frames {d.get('frames_analysed')} analysed, {d.get('frames_missing')} without a 3D position"
    lost, dropped = d.get("lost_frames"), d.get("recorder_drops")
    if lost and any(lost):
        counts += f"; lost {' / '.join(str(x) for x in lost)}"
        if dropped and any(dropped):
            counts += f" (the recorder dropped {' / '.join(str(x) for x in dropped)} of them)"
    if d.get("k") is None:
        return f"<b>No estimate</b><br>{html.escape(d.get('error') or d.get('reason') or '')}<br>{counts}{warn}"
    poorly = d.get("poorly_determined")
    verdict = (f"<b style='color:#c62828'>Poorly determined</b> ({' and '.join(poorly)}): do not report it alone"
               if poorly else "<b style='color:#2e7d32'>Well determined</b>")
    amplitude = d.get("release_amplitude_deg")
    kf = d.get("k_freq_corrected")
    agreement = k_freq_vs_k_percent(kf, d["k"])
    if agreement is not None:
        kf_text = f"{kf:.0f} N m/rad ({agreement:+.1f} % from k)"
    else:
        kf_text = f"none ({d.get('k_freq_reason') or 'no clear peak'})"
    rms, ac, slow = d.get("residual_rms_deg"), d.get("residual_autocorrelation_1s"), d.get("slow_error")
    residual = ("residual " + ", ".join(p for p in (
        f"RMS {rms:.3f}&deg;" if rms is not None else "",
        f"autocorr. 1 s {ac:+.2f}" if ac is not None else "",
        f"{100 * slow['slow_fraction']:.0f} % correlated over {slow['time_constant_s']:.2f} s, modelled"
        if slow else "") if p) if rms is not None or ac is not None else "")
    zeta, omega = d.get("zeta"), d.get("omega_n")
    return (f"{verdict}<br><i>effective stiffness from hold-and-release"
            + (f", {amplitude:.1f}&deg; release" if amplitude is not None else "") + "</i><br>"
            f"<b>k</b> = {_value(d, 'k', 0)} N m/rad{_ci(d, 'k', 0)} "
            "<span style='color:#555'>(report this; &plusmn; is 1 SE)</span><br>"
            f"<b>k<sub>s</sub></b> = {_value(d, 'k_s', 0)} N m/rad{_ci(d, 'k_s', 0)}<br>"
            f"<b>b</b> = {_value(d, 'b', 1)} N m s/rad{_ci(d, 'b', 1)}<br>"
            + (f"&zeta; = {zeta:.2f}, &omega;<sub>n</sub> = {omega:.2f} rad/s<br>" if zeta is not None and
               omega is not None else "")
            + f"k/mgh = {d['k_over_mgh']:.2f}, h = {d['h_m']:.3f} m<br>"
            f"k<sub>freq</sub> = {kf_text}<br>"
            + (f"{residual}<br>" if residual else "") + f"{counts}{warn}")


class ResultView(QGroupBox):
    """theta measured and fitted (the samples fitted shaded), the residual, and the numbers."""

    def __init__(self):
        super().__init__("Result of the last trial")
        r = self.grid = QGridLayout(self)
        self.theta_plot = pg.PlotWidget()
        self.theta_plot.setLabel("left", "theta", units="deg")
        self.theta_plot.setLabel("bottom", "time", units="s")
        self.theta_plot.addLegend(offset=(10, 10))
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
        r.setRowStretch(0, 3)
        r.setRowStretch(1, 1)
        self.label = QLabel("no trial analysed yet")
        self.label.setObjectName("resultLabel")
        self.label.setTextFormat(Qt.RichText)
        self.label.setWordWrap(True)
        self.label.setMinimumWidth(300)
        self.label.setMaximumWidth(400)
        self.label.setAlignment(Qt.AlignTop | Qt.AlignLeft)
        self.label.setToolTip(K_FREQ_AGREEMENT_TIP + "\n\n" + RESIDUAL_TIP + "\n\n" + COUNTS_TIP)
        r.addWidget(self.label, 0, 1, 2, 1)
        r.setColumnStretch(0, 1)
        r.setColumnStretch(1, 0)

    def show_trial(self, title: str, t_s, theta_rad, theta_model_rad, in_fit, d: dict) -> None:
        """t_s, theta_rad, theta_model_rad: (N,) s and rad (NaN = none); in_fit: (N,) bool, the samples the
        reported b and k_s were fitted to; d: the result's figures (a trial row or an analysis summary)."""
        self.setTitle(title)
        t_s = np.asarray(t_s, float)
        if theta_rad is None or len(t_s) == 0:
            self.theta_measured.setData([], [])
        else:
            self.theta_measured.setData(t_s, np.degrees(theta_rad))
        model = np.asarray(theta_model_rad if theta_model_rad is not None else np.full(len(t_s), np.nan), float)
        has_model = np.isfinite(model)
        if d.get("k") is None or not has_model.any():  # nothing of another trial's fit may stay beside this one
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
        self.label.setText(result_html(d))
