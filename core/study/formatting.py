"""One formatter for a trial's result: the screen, the CSV, the PDF and the command line show the same
quantities under the same names, in the same units, rounded by one rule.

The rule: an estimate is shown with its 95 % interval (the primary spread; the SE stays in the CSV and JSON,
labelled), to the decimals that give the interval's nearer half-width two significant digits (never fewer than
0, never more than 6); the value is rounded to nearest and the interval's ends outwards (the low end down, the
high end up). So a printed interval never collapses to one number and a printed value never lies outside its
printed interval, whatever the interval (`tests/test_formatting.py` holds both over many random intervals).

`trial_figures(source)` reads a result once, typed (core.study.records: a trial as the study returns it, or a
fresh analysis' summary read into the same `FiledResult` by `result_from_summary`), into a frozen
`TrialFigures`; every output renders that."""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import ROUND_CEILING, ROUND_FLOOR, ROUND_HALF_EVEN, Decimal
from typing import Mapping

from core.study.records import FiledResult, FiledTrial, result_from_summary, result_of

MAX_DECIMALS = 6
SIGNIFICANT_DIGITS_OF_HALF_WIDTH = 2
K_FREQ_DISAGREEMENT_FLAGGED = 10.0  # % between k and k_freq_corrected


def _finite(v) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def interval_decimals(value: float | None, low: float | None, high: float | None) -> int:
    """Decimals that give the interval's nearer finite half-width (value - low, high - value) two significant
    digits; an interval open on both sides (or none) gives the value three significant digits."""
    halves = [h for h in ((value - low) if value is not None and low is not None else None,
                          (high - value) if value is not None and high is not None else None)
              if h is not None and math.isfinite(h) and h > 0]
    if halves:
        scale = min(halves)
        digits = SIGNIFICANT_DIGITS_OF_HALF_WIDTH
    elif value is not None and value != 0:
        scale, digits = abs(value), 3
    else:
        return 0
    return int(min(max(digits - 1 - math.floor(math.log10(scale)), 0), MAX_DECIMALS))


def _quantized(x: float, decimals: int, rounding) -> Decimal:
    return Decimal(repr(float(x))).quantize(Decimal(1).scaleb(-decimals), rounding=rounding)


@dataclass(frozen=True)
class ShownEstimate:
    """An estimate as every output prints it: value, interval ends (None = open: no lower end above 0, or no
    upper bound) and the SE, as Decimals rounded by the rule above."""

    value: Decimal | None
    low: Decimal | None
    high: Decimal | None
    se: Decimal | None
    decimals: int

    def cells(self) -> tuple:
        """(value, low, high) for a table: an open low end is 0, an open high end 'no upper bound'."""
        if self.value is None:
            return (None, None, None)
        return (self.value, Decimal(0) if self.low is None else self.low,
                "no upper bound" if self.high is None else self.high)

    def interval_text(self) -> str:
        if self.value is None:
            return "none"
        low = "0" if self.low is None else str(self.low)
        high = "no upper bound" if self.high is None else str(self.high)
        return f"{low} to {high}"


def show_estimate(value, ci95=None, se=None) -> ShownEstimate:
    """value: the estimate; ci95: (low, high) or None; the low end of a positive value's interval is open when
    it is None or <= 0 (a log-scale profile's), the high end when None or infinite; se: the SE or None."""
    v = _finite(value)
    if v is None:
        return ShownEstimate(None, None, None, None, 0)
    lo = hi = None
    if ci95:
        lo, hi = _finite(ci95[0]), _finite(ci95[1])
        # a positive quantity's interval from a log-scale profile reaches 0 where the data set no lower end
        lo = None if lo is not None and lo <= 0 < v else lo
    d = interval_decimals(v, lo, hi)
    value_d = _quantized(v, d, ROUND_HALF_EVEN)
    low_d = _quantized(min(lo, v), d, ROUND_FLOOR) if lo is not None else None
    high_d = _quantized(max(hi, v), d, ROUND_CEILING) if hi is not None else None
    s = _finite(se)
    se_d = _quantized(s, min(d + 1, MAX_DECIMALS), ROUND_HALF_EVEN) if s is not None and s >= 0 else None
    return ShownEstimate(value_d, low_d, high_d, se_d, d)


@dataclass(frozen=True)
class Estimate:
    """One reported quantity: name (as in the CSV and JSON), label (for a person), unit (for a person),
    csv_unit (in column names), and how it is shown."""

    name: str
    label: str
    unit: str
    csv_unit: str
    shown: ShownEstimate

    def text(self) -> str:
        """'966.8 N m/rad (95 % CI 965.5 to 968.1)'"""
        if self.shown.value is None:
            return "none"
        return f"{self.shown.value} {self.unit} (95 % CI {self.shown.interval_text()})"


@dataclass(frozen=True)
class Fixed:
    """A figure shown to a fixed number of decimals (no interval): zeta, k/mgh, h, the FFT cross-check..."""

    name: str
    label: str
    unit: str
    value: Decimal | None

    def text(self) -> str:
        if self.value is None:
            return "none"
        return f"{self.value} {self.unit}".rstrip()


# name -> (label, unit, csv column, decimals)
FIXED = {
    "k_freq": ("k_freq (FFT peak)", "N m/rad", "k_freq_Nm_per_rad", 0),
    "k_freq_corrected": ("k_freq corrected for damping", "N m/rad", "k_freq_corrected_Nm_per_rad", 0),
    "k_freq_corrected_vs_k_percent": ("k_freq corrected vs k", "%", "k_freq_corrected_vs_k_percent", 1),
    "zeta": ("zeta", "", "zeta", 2),
    "omega_n": ("omega_n", "rad/s", "omega_n_rad_s", 2),
    "k_over_mgh": ("k/mgh", "", "k_over_mgh", 2),
    "h_m": ("h", "m", "h_m", 3),
    "release_amplitude_deg": ("release", "deg", "release_amplitude_deg", 1),
    "peak_velocity_deg_s": ("peak velocity", "deg/s", "peak_velocity_deg_s", 1),
    "residual_rms_deg": ("residual RMS", "deg", "residual_rms_deg", 3),
    "residual_autocorrelation_1s": ("residual autocorrelation at 1 s", "", "residual_autocorrelation_1s", 2),
    "ekf_b": ("b by the paper's EKF", "N m s/rad", "ekf_b_Nms_per_rad", 1),
    "ekf_k_s": ("k_s by the paper's EKF", "N m/rad", "ekf_k_s_Nm_per_rad", 0),
    "ekf_b_vs_b_percent": ("EKF b vs b", "%", "ekf_b_vs_b_percent", 1),
    "ekf_k_s_vs_k_s_percent": ("EKF k_s vs k_s", "%", "ekf_k_s_vs_k_s_percent", 1),
}
ESTIMATES = {"k": ("k", "N m/rad", "Nm_per_rad"), "k_s": ("k_s", "N m/rad", "Nm_per_rad"),
             "b": ("b", "N m s/rad", "Nms_per_rad")}


def _fixed(name: str, value) -> Fixed:
    label, unit, _, decimals = FIXED[name]
    v = _finite(value)
    return Fixed(name, label, unit, None if v is None else _quantized(v, decimals, ROUND_HALF_EVEN))


def fixed_text(name: str, value) -> str:
    """One FIXED figure with its unit ('0.45', '5.71 rad/s'), 'none' without a value."""
    return _fixed(name, value).text()


def percent_of(value, reference) -> float | None:
    """100 (value - reference) / reference, None when either is missing or the reference is 0."""
    v, r = _finite(value), _finite(reference)
    if v is None or r is None or r == 0:
        return None
    return 100.0 * (v - r) / r


@dataclass(frozen=True)
class TrialFigures:
    """A trial's result as every output shows it. estimates: k, k_s, b; fixed: FIXED's figures by name;
    determined: 'well', 'poorly: damping b and ...', or None without an estimate; no_estimate_reason: why
    there is none (or ''); marker_source: 'video' (tracked in the decoded videos) or 'live' (the live view's
    fixes); release_model: the release model preferred, or None."""

    estimates: dict
    fixed: dict
    determined: str | None
    no_estimate_reason: str
    marker_source: str | None
    release_model: str | None

    @property
    def has_estimate(self) -> bool:
        return self.estimates["k"].shown.value is not None

    def field_texts(self) -> dict:
        """{label: text} of every figure with a value: what each output must show, identically."""
        out = {e.label: e.text() for e in self.estimates.values() if e.shown.value is not None}
        out.update({f.label: f.text() for f in self.fixed.values() if f.value is not None})
        return out

    def csv_values(self) -> dict:
        """{column: value} for the CSV: the shown Decimals (the CSV writes them as printed)."""
        out = {}
        for e in self.estimates.values():
            value, low, high = e.shown.cells()
            out.update({f"{e.name}_{e.csv_unit}": value, f"{e.name}_se_{e.csv_unit}": e.shown.se,
                        f"{e.name}_ci95_low_{e.csv_unit}": low, f"{e.name}_ci95_high_{e.csv_unit}": high})
        out.update({FIXED[name][2]: f.value for name, f in self.fixed.items()})
        return out


def trial_figures(source: FiledTrial | FiledResult | None) -> TrialFigures:
    """source: a trial as the study returns it (its current result; the trial's reason when it has no
    estimate), or a result: a fresh analysis' summary read by core.study.records.result_from_summary, or a
    stored one."""
    d = result_of(source)
    estimates = {}
    for name, (label, unit, csv_unit) in ESTIMATES.items():
        estimates[name] = Estimate(name, label, unit, csv_unit,
                                   show_estimate(getattr(d, name, None), getattr(d, f"{name}_ci95", None),
                                                 getattr(d, f"{name}_se", None)))
    ekf = d.ekf_cross_check if d is not None else None
    ekf_b, ekf_k_s = (ekf.b, ekf.k_s) if ekf is not None else (None, None)
    k = d.k if d is not None else None
    kfc = d.k_freq_corrected if d is not None else None
    raw = {name: getattr(d, name, None) for name in FIXED}
    raw.update(ekf_b=ekf_b, ekf_k_s=ekf_k_s, k_freq_corrected_vs_k_percent=percent_of(kfc, k),
               ekf_b_vs_b_percent=percent_of(ekf_b, d.b if d is not None else None),
               ekf_k_s_vs_k_s_percent=percent_of(ekf_k_s, d.k_s if d is not None else None))
    if _finite(k) is None:  # without an estimate no derived figure stands
        raw = {name: None for name in raw}
    fixed = {name: _fixed(name, raw[name]) for name in FIXED}
    if _finite(k) is None:
        determined = None
    else:
        determined = "poorly: " + " and ".join(d.poorly_determined) if d.poorly_determined else "well"
    trial_reason = source.reason if isinstance(source, FiledTrial) else ""
    reason = str((d.error if d is not None else None) or trial_reason or "") if _finite(k) is None else ""
    return TrialFigures(estimates=estimates, fixed=fixed, determined=determined, no_estimate_reason=reason,
                        marker_source=d.marker_source if d is not None else None,
                        release_model=d.release_model if d is not None else None)


def k_freq_flagged(figures: TrialFigures) -> bool:
    """The FFT cross-check (corrected for damping) differs from k by more than K_FREQ_DISAGREEMENT_FLAGGED %."""
    v = figures.fixed["k_freq_corrected_vs_k_percent"].value
    return v is not None and abs(float(v)) > K_FREQ_DISAGREEMENT_FLAGGED


def cross_check_text(figures: TrialFigures) -> list[str]:
    """The two cross-checks of the reported estimate, in words: the FFT natural frequency against k, the
    paper's EKF against b and k_s."""
    f = figures.fixed
    lines = []
    if f["k_freq_corrected"].value is not None:
        lines.append(f"k_freq corrected for damping {f['k_freq_corrected'].text()} "
                     f"({f['k_freq_corrected_vs_k_percent'].value:+} % from k); k_freq (FFT peak) "
                     f"{f['k_freq'].text()}")
    if f["ekf_b"].value is not None:
        lines.append(f"paper's EKF: b {f['ekf_b'].text()} ({f['ekf_b_vs_b_percent'].value:+} % from b), "
                     f"k_s {f['ekf_k_s'].text()} ({f['ekf_k_s_vs_k_s_percent'].value:+} % from k_s)")
    return lines


ESTIMATOR_TEXT = {"paper EKF": "the paper's iterated EKF (II.F)",
                  "free-recoil output-error": "free-recoil output-error fit from the first sample (no --mass: no "
                                              "reaction bound, so not the release model; give --mass and --h-m for "
                                              "it)"}


def record_fit_lines(record) -> list[str]:
    """An angle record's fit (core.analysis.trial.RecordFit) as the command line prints it, through the one
    formatter's names, units and rounding; its notes last."""
    result = result_from_summary(record.summary)
    notes = [f"note: {n}" for n in record.notes]
    if record.estimator == "release model":
        return result_lines(result) + notes
    figures = trial_figures(result)
    fit, e, f = record.fit, figures.estimates, figures.fixed
    lines = [f"b   = {e['b'].text()}", f"k_s = {e['k_s'].text()}",
             f"theta_f = {fit.theta_f:.4f} rad, zeta = {fixed_text('zeta', fit.zeta)}, omega_n = "
             f"{fixed_text('omega_n', fit.omega_n)}",
             f"estimator: {ESTIMATOR_TEXT[record.estimator]}; {fit.iterations} EKF passes, converged: "
             f"{fit.converged}; measured {'theta and omega' if fit.measure == 'theta+omega' else 'theta only'}"]
    if record.mass_known:
        lines.append(f"k   = {e['k'].text()} (k/mgh {f['k_over_mgh'].value})")
        checks = cross_check_text(figures)
        lines += checks if checks else [f"k_freq: none ({result.k_freq_reason or 'no clear peak'})"]
    return lines + notes


def analysis_lines(result: FiledResult, slow_error: Mapping | None, distortion: Mapping | None = None) -> list[str]:
    """A fresh analysis of videos as `anklecam analyze` prints it: result_lines, then how it was fitted (inertia,
    equilibrium, the marker error's slow part, slow_error's slow_fraction and time_constant_s, when it was
    modelled; the angle's error tied to the angle itself, distortion's tau_mrad, when the intervals allow for
    it), the recoil and the frame counts."""
    lines = [*result_lines(result),
             f"I = {result.inertia_kgm2:.1f} kg m^2, theta_f = {result.theta_f:.4f} rad"]
    if slow_error:
        lines.append(f"marker error: {100 * slow_error['slow_fraction']:.0f} % of it correlated over time (time "
                     f"constant {slow_error['time_constant_s']:.2f} s); fitted with the model")
    if distortion:
        lines.append(f"angle error tied to the angle itself (video compression): SD {distortion['tau_mrad']:.2f} mrad, "
                     "allowed for in the intervals")
    drops = " / ".join(str(d) for d in result.lost_frames) if result.lost_frames else "not known"
    lines.append(f"recoil from t = {result.t_recoil_s:.2f} s; {result.frames} frames, {result.frames_missing} "
                 f"missing; camera drops {drops}")
    return lines


def result_lines(source: FiledTrial | FiledResult | None) -> list[str]:
    """A trial's result (as trial_figures takes it) as plain text lines (the command line's): the same figures,
    names, units and rounding as the screen, the CSV and the PDF."""
    figures = trial_figures(source)
    d = result_of(source)
    if not figures.has_estimate:
        return [f"no estimate: {figures.no_estimate_reason or 'see the warnings'}"]
    f, e = figures.fixed, figures.estimates
    amplitude = f["release_amplitude_deg"]
    lines = ["effective stiffness from hold-and-release"
             + (f", {amplitude.text()} release" if amplitude.value is not None else "")
             + (f", peak velocity {f['peak_velocity_deg_s'].text()}" if f["peak_velocity_deg_s"].value is not None
                else "") + ":",
             f"k   = {e['k'].text()} (report this)",
             f"k_s = {e['k_s'].text()}",
             f"b   = {e['b'].text()}",
             "determined: " + figures.determined]
    if figures.release_model:
        lines.append(f"estimator: release model ({figures.release_model} preferred)")
    if f["zeta"].value is not None and f["omega_n"].value is not None:
        lines.append(f"zeta = {f['zeta'].value}, omega_n = {f['omega_n'].text()}")
    lines.append(f"k/mgh = {f['k_over_mgh'].value}, h = {f['h_m'].text()}")
    checks = cross_check_text(figures)
    lines += checks if checks else [f"k_freq: none ({d.k_freq_reason or 'no clear peak'})"]
    residual = [p for p in (f"RMS {f['residual_rms_deg'].text()}" if f["residual_rms_deg"].value is not None else "",
                            f"autocorrelation at 1 s {f['residual_autocorrelation_1s'].value:+}"
                            if f["residual_autocorrelation_1s"].value is not None else "") if p]
    if residual:
        lines.append("residual " + ", ".join(residual))
    return lines


@dataclass(frozen=True)
class ShownSpread:
    """A mean and SD over trials as every output prints them: the SD to two significant digits, the mean to
    the same decimals (three significant digits without an SD); the CV to 0.1 %. None where there is none."""

    mean: Decimal | None
    sd: Decimal | None
    cv_percent: Decimal | None

    def text(self) -> str:
        """'929.9 ± 5.9 (CV 0.6 %)'"""
        if self.mean is None:
            return "none"
        if self.sd is None:
            return str(self.mean)
        return f"{self.mean} \u00b1 {self.sd}" + (f" (CV {self.cv_percent} %)" if self.cv_percent is not None else "")


def show_spread(mean, sd, cv_percent=None) -> ShownSpread:
    m, s, cv = _finite(mean), _finite(sd), _finite(cv_percent)
    if m is None:
        return ShownSpread(None, None, None)
    if s is not None and s > 0:
        d = int(min(max(SIGNIFICANT_DIGITS_OF_HALF_WIDTH - 1 - math.floor(math.log10(s)), 0), MAX_DECIMALS))
    else:
        d = interval_decimals(m, None, None)
    return ShownSpread(_quantized(m, d, ROUND_HALF_EVEN), None if s is None else _quantized(s, d, ROUND_HALF_EVEN),
                       None if cv is None else _quantized(cv, 1, ROUND_HALF_EVEN))


def _pooled_text(pooled, key: str) -> str:
    shown = show_estimate(pooled.value(key), pooled.ci95(key))
    return f"{shown.value} (95 % CI {shown.interval_text()})"


def subject_lines(summary, shared_error: str = "") -> list[str]:
    """A subject's SubjectSummary (core.study.report) as the command line prints it: the trials, k's spread over
    the accepted ones, the pooled estimate (shared_error: what its interval also includes), and the study's
    test-retest figures; the same rounding as the CSV and the PDF."""
    k = summary.spreads["k"]
    lines = [f"{summary.trials} trials, {summary.accepted} accepted; k over accepted: "
             + show_spread(k.mean, k.sd, k.cv_percent).text() + " N m/rad"]
    pooled = summary.pooled
    lines.append("pooled over accepted trials: " + (
        f"k {_pooled_text(pooled, 'k')} N m/rad, k_s {_pooled_text(pooled, 'k_s')} N m/rad, "
        f"b {_pooled_text(pooled, 'b')} N m s/rad" + (f"; {shared_error}" if shared_error else "")
        if pooled is not None else summary.pooled_note or "none"))
    retest = summary.retest.get("k")
    lines.append("test-retest: " + (
        f"ICC(3,1) of k {retest['icc']:.2f} ({retest['icc_ci95'][0]:.2f} to {retest['icc_ci95'][1]:.2f}), SEM "
        f"{retest['sem']:.1f}, MDC95 {retest['mdc95']:.1f} N m/rad over {retest['n_subjects']} subjects"
        if retest else summary.retest_note or "none"))
    return lines
