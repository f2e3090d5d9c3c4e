"""Guidance before the release (issue 34, item 7): while the subject is held, how far the release must go for the
trial to be well determined, from the marker noise measured so far in the recording and the subject's earlier
trials. Qt-free; the app shows it (app/release_guidance_view.py).

The model. After the release the body moves as A s(t), A the release amplitude (rad, from the held angle to the
final equilibrium) and s(t) the response of eq. 6 (b, k_s, the inertia), which for the linear pendulum does not
depend on A. The angle is measured with a marker noise of SD sigma (rad). The Fisher information of b and of
k_s is then A^2 / sigma^2 times what s(t) and the sampling give, so the 95 % interval's relative half-width of
either is

    w = C sigma / A

with C fixed by the trial's shape (damping, frame rate, how long the recoil is recorded, how slowly the noise
varies) but not by A or sigma. A trial is poorly determined when w > W (core.analysis.release's
POORLY_DETERMINED_HALF_WIDTH, 0.25) for b or k_s, so it needs

    A >= C sigma / W.

sigma is the angle's jitter while it is still: the SD about a straight line over each still window of
WINDOW_S (the quiet stance before the push, the hold), pooled over the windows seen so far. C is the median of
C_i = w_i A_i / sigma_i over the subject's earlier trials (w_i the larger of b's and k_s's relative
half-widths, OPEN_INTERVAL_HALF_WIDTH when an interval is open, A_i its hold's distance from the quiet stance
and sigma_i the jitter of its still windows before the release, both measured as live), which carries the
subject's damping and the lab's noise; before any, DEFAULT_CONSTANT, measured on the virtual lab with
person-like subjects (benchmarks/bench_release_guidance.py, docs/benchmarks/release-guidance.txt).

How far the model holds. Within one trial (the same subject and noise) it holds on the release fit: half the
amplitude or twice the noise, twice the width (tests/test_release_guidance.py, within 25 %). Across trials C
varies with the damping ratio (about 5 at zeta 0.3-0.6, tens near critical damping, where the recoil barely
swings back and b and k_s trade off along a ridge) and with how slowly the noise varies, so the first trial of
a subject is guided by the virtual lab's C and the later ones by the subject's own; near critical damping a
larger push helps less than the model says. Stiffness falls slowly with the amplitude (Loram et al. 2007),
which the model leaves out: a few percent of C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from core.analysis.release import POORLY_DETERMINED_HALF_WIDTH

WINDOW_S = 0.8  # a still window: long enough for a jitter, short beside a 2 s hold
STILL_SLOPE_RAD_S = 0.01  # still: the line through the window moves less than this (0.6 deg/s)...
STILL_JITTER_RAD = 0.006  # ... and the angle stays within this SD of it (0.34 deg)
MIN_WINDOW_SAMPLES = 8
QUIET_S = 0.6  # the quiet stance: the first still window of the recording, before the push
MIN_HOLD_RAD = 0.01  # held: still and at least this far from the quiet stance (0.6 deg)
MARGIN = 1.15  # the guided angle is this much beyond the needed one: C and sigma are estimates
# an earlier trial whose interval is open (or wider than +-100 %) counts as +-100 %: C at least that (a bound)
OPEN_INTERVAL_HALF_WIDTH = 1.0
# C on the virtual lab (PERSON_LIKE subjects, 30 fps, the hold's jitter): median 5, quartiles 4-8, of 20 trials
# (docs/benchmarks/release-guidance.txt)
DEFAULT_CONSTANT = 5.0


@dataclass(frozen=True)
class EarlierTrial:
    """One of the subject's analysed trials: amplitude_rad its release amplitude, noise_rad the angle's jitter
    while still before its release, half_width the larger relative 95 % half-width of b and k_s."""

    amplitude_rad: float
    noise_rad: float
    half_width: float

    @property
    def constant(self) -> float:
        """C = w A / sigma (see the module's model)."""
        return self.half_width * self.amplitude_rad / self.noise_rad


@dataclass(frozen=True)
class Guidance:
    """What to show while a trial records. state: 'waiting' (too few samples), 'quiet' (still, not pushed yet),
    'moving', 'held', 'released' (a hold and motion after it). hold_rad: the angle's distance from the quiet stance now (NaN when no quiet stance was
    seen); noise_rad: the jitter so far (NaN when no still window yet); needed_rad: the release amplitude the
    trial needs (C sigma / W, NaN without sigma); guided_rad: needed_rad times MARGIN, the angle to hold;
    constant: C; from_trials: how many earlier trials C comes from (0: DEFAULT_CONSTANT)."""

    state: str
    hold_rad: float
    noise_rad: float
    needed_rad: float
    guided_rad: float
    constant: float
    from_trials: int

    @property
    def enough(self) -> bool | None:
        """Whether the hold is at the guided angle (None when either is not known)."""
        if not (math.isfinite(self.hold_rad) and math.isfinite(self.guided_rad)):
            return None
        return self.hold_rad >= self.guided_rad

    def text(self) -> str:
        """The guidance in a clinician's words."""
        if not math.isfinite(self.needed_rad):
            return "release guidance: measuring the marker noise (hold the subject still)"
        needed = f"{math.degrees(self.guided_rad):.1f} deg"
        if self.state == "released":
            return f"released ({needed} back was the guided hold)"
        if self.state != "held":
            return f"push the subject back at least {needed} before letting go"
        if not math.isfinite(self.hold_rad):
            return f"held; let go once at least {needed} back (the quiet stance was not seen)"
        held = f"held {math.degrees(self.hold_rad):.1f} deg"
        if self.enough:
            return f"{held}, {needed} needed: far enough, let go"
        return f"{held}, {needed} needed: push further before letting go"

    def details(self) -> str:
        """The figures behind it, for a tooltip."""
        if not math.isfinite(self.noise_rad):
            return "The marker noise is measured while the subject stands still."
        source = (f"the subject's {self.from_trials} earlier trial{'s' if self.from_trials != 1 else ''}"
                  if self.from_trials else "the virtual lab (no earlier trial of this subject yet)")
        return (f"Marker noise {math.degrees(self.noise_rad):.3f} deg while still. The 95 % interval of b and k_s "
                f"is about C x noise / release amplitude wide (C = {self.constant:.0f}, from {source}); under "
                f"+-{100 * POORLY_DETERMINED_HALF_WIDTH:.0f} % needs {math.degrees(self.needed_rad):.2f} deg, "
                f"shown with a {100 * (MARGIN - 1):.0f} % margin.")


def _line_fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope per s, SD of the residuals about the line) of one window."""
    tc = t - t.mean()
    slope = float(tc @ (y - y.mean()) / (tc @ tc)) if tc @ tc > 0 else 0.0
    resid = y - y.mean() - slope * tc
    return slope, float(np.sqrt(resid @ resid / max(len(y) - 2, 1)))


def _windows(t_s, theta_rad) -> list[tuple[float, float, float, bool]]:
    """The consecutive WINDOW_S windows with samples enough, as (end time s, mean rad, jitter rad, still)."""
    t = np.asarray(t_s, float)
    th = np.asarray(theta_rad, float)
    ok = np.isfinite(t) & np.isfinite(th)
    t, th = t[ok], th[ok]
    out = []
    if t.size < MIN_WINDOW_SAMPLES:
        return out
    edges = np.arange(t[0], t[-1] + 1e-9, WINDOW_S)
    starts = np.searchsorted(t, edges)
    ends = np.searchsorted(t, edges + WINDOW_S)
    for i0, i1 in zip(starts, ends):
        if i1 - i0 < MIN_WINDOW_SAMPLES or t[i1 - 1] - t[i0] < 0.75 * WINDOW_S:
            continue
        slope, jitter = _line_fit(t[i0:i1], th[i0:i1])
        still = abs(slope) < STILL_SLOPE_RAD_S and jitter < STILL_JITTER_RAD
        out.append((float(t[i1 - 1]), float(th[i0:i1].mean()), jitter, bool(still)))
    return out


def still_windows(t_s, theta_rad) -> list[tuple[float, float, float]]:
    """t_s (N,) s, theta_rad (N,) rad (NaN = not measured). The consecutive WINDOW_S windows in which the angle
    is still, as (end time s, mean rad, jitter rad), oldest first."""
    return [w[:3] for w in _windows(t_s, theta_rad) if w[3]]


def angle_jitter_rad(t_s, theta_rad) -> float:
    """The marker noise of an angle record: the RMS of the jitters of its still windows (NaN when none)."""
    windows = still_windows(t_s, theta_rad)
    return float(np.sqrt(np.mean([w[2] ** 2 for w in windows]))) if windows else float("nan")


def constant_from(earlier: Sequence[EarlierTrial]) -> tuple[float, int]:
    """(C, how many trials it comes from): the median of the earlier trials' C, DEFAULT_CONSTANT without any."""
    values = [e.constant for e in earlier
              if all(math.isfinite(v) and v > 0 for v in (e.amplitude_rad, e.noise_rad, e.half_width))]
    if not values:
        return DEFAULT_CONSTANT, 0
    return float(np.median(values)), len(values)


def needed_amplitude_rad(noise_rad: float, constant: float,
                         half_width: float = POORLY_DETERMINED_HALF_WIDTH) -> float:
    """The release amplitude (rad) at which the relative half-width C sigma / A is half_width."""
    return constant * noise_rad / half_width


def guidance(t_s, theta_rad, earlier: Sequence[EarlierTrial] = (), *, t_start_s: float | None = None) -> Guidance:
    """The guidance now, from the live angle since the recording began: t_s (N,) s, theta_rad (N,) rad (NaN =
    not measured), oldest first; earlier: the subject's analysed trials (earlier_trial); t_start_s: when the
    recording began (the quiet stance is looked for only when the angle was measured from then on: before the
    plane of sway is known, the first angles come from the push)."""
    t = np.asarray(t_s, float)
    th = np.asarray(theta_rad, float)
    constant, n = constant_from(earlier)
    windows = still_windows(t, th)
    noise = float(np.sqrt(np.mean([w[2] ** 2 for w in windows]))) if windows else float("nan")
    needed = needed_amplitude_rad(noise, constant) if windows else float("nan")
    finite = np.isfinite(th)
    if finite.sum() < MIN_WINDOW_SAMPLES:
        return Guidance("waiting", float("nan"), noise, needed, needed * MARGIN, constant, n)
    # the quiet stance: the first still window, when it ends within the recording's first seconds
    t0 = float(t[finite][0])
    from_start = t_start_s is None or t0 <= t_start_s + 0.3
    quiet = windows[0][1] if from_start and windows and windows[0][0] <= t0 + QUIET_S + WINDOW_S else float("nan")
    # now: the last WINDOW_S of samples, still or not
    tf, thf = t[finite], th[finite]
    recent = tf > tf[-1] - WINDOW_S
    slope, jitter = _line_fit(tf[recent], thf[recent])
    still_now = recent.sum() >= MIN_WINDOW_SAMPLES and abs(slope) < STILL_SLOPE_RAD_S and jitter < STILL_JITTER_RAD
    # released: a still window away from the quiet stance (a hold) and motion after it
    held_before = released = False
    for _, mean, _, still in _windows(t, th):
        away = not math.isfinite(quiet) or abs(mean - quiet) >= MIN_HOLD_RAD
        held_before = held_before or (still and away)
        released = released or (held_before and not still)
    if released:
        state, hold = "released", float("nan")
    elif not still_now:
        state, hold = "moving", float("nan")
    else:
        hold = abs(float(thf[recent].mean()) - quiet) if math.isfinite(quiet) else float("nan")
        state = "held" if (math.isfinite(hold) and hold >= MIN_HOLD_RAD) or (
            not math.isfinite(quiet) and len(windows) > 0) else "quiet"
    return Guidance(state, hold if state == "held" else float("nan"), noise, needed, needed * MARGIN, constant, n)


def relative_half_width(trial: dict) -> float:
    """The larger relative 95 % half-width of b and k_s of a study's trial row: inf when an interval is open,
    NaN when the trial has no estimate."""
    widths = []
    for key in ("b", "k_s"):
        value, ci = trial.get(key), trial.get(f"{key}_ci95")
        if value is None or not ci or not math.isfinite(value) or value <= 0 or any(math.isnan(v) for v in ci):
            return float("nan")
        widths.append((ci[1] - ci[0]) / 2 / value if all(math.isfinite(v) for v in ci) else math.inf)
    return max(widths)


def earlier_trial(trial: dict, t_s, theta_rad) -> EarlierTrial | None:
    """A trial row of the study (with its result) or an analysis's summary, and its per-frame angle record (t_s
    (N,) s, theta_rad (N,) rad, the analysis's frames.csv): what the guidance learns from it, or None when it
    has no estimate, no release or no still window before its release. Its amplitude is the hold's, measured as
    the live guidance measures it (from the quiet stance; the reported release amplitude when no quiet stance is
    in the record), so that C relates the same figures."""
    t_release = trial.get("t_release_s")
    width = relative_half_width(trial)
    if t_release is None or math.isnan(width):
        return None
    t = np.asarray(t_s, float)
    before = t < t_release - 0.1
    if not before.any():
        return None
    held = guidance(t[before], np.asarray(theta_rad, float)[before], t_start_s=float(t[0]))
    amplitude = held.hold_rad if held.state == "held" and math.isfinite(held.hold_rad) else (
        math.radians(trial["release_amplitude_deg"]) if trial.get("release_amplitude_deg") is not None else math.nan)
    if not (math.isfinite(held.noise_rad) and held.noise_rad > 0 and math.isfinite(amplitude) and amplitude > 0):
        return None
    return EarlierTrial(amplitude_rad=amplitude, noise_rad=held.noise_rad,
                        half_width=min(width, OPEN_INTERVAL_HALF_WIDTH))
