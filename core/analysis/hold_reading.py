"""What the live angle says before the release (issue 34, item 7): whether the subject stands quiet, is being
pushed, is held or has been released; how far back the hold is from the quiet stance, and how much the marker
jitters while the angle is still. Qt-free; the app shows it under the live plot (app/hold_view.py).

It shows no target angle. A guidance that did (the hold against C x jitter / 0.25, the release amplitude the
model w = C sigma / A says a trial needs for a +-25 % interval, C learnt from the subject's earlier trials) was
measured on the virtual lab and did not lower the share of poorly determined trials: there the width of b's and
k_s's intervals is set by the subject's damping ratio (log w on log zeta: R^2 0.56, slope 3, over 198 trials
with every factor drawn at random), hardly by jitter over amplitude (R^2 0.02), and pushing further made trials
worse, because stiffness falls with the sway amplitude, so k_s = k - m g h falls several times faster and zeta
rises towards 1 (docs/release-guidance.md, docs/benchmarks/release-guidance.txt,
benchmarks/bench_release_guidance.py).

sigma is the angle's jitter while it is still: the SD about a straight line over each still window of
WINDOW_S (the quiet stance before the push, the hold), pooled over the windows seen so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WINDOW_S = 0.8  # a still window: long enough for a jitter, short beside a 2 s hold
STILL_SLOPE_RAD_S = 0.01  # still: the line through the window moves less than this (0.6 deg/s)...
STILL_JITTER_RAD = 0.006  # ... and the angle stays within this SD of it (0.34 deg)
MIN_WINDOW_SAMPLES = 6  # a 0.8 s window holds 8 at 10 frame pairs a second (15 fps, a camera losing a third)
QUIET_S = 0.6  # the quiet stance: the first still window of the recording, before the push
MIN_HOLD_RAD = 0.01  # held: still and at least this far from the quiet stance (0.6 deg)
STATES = ("waiting", "quiet", "moving", "held", "released")


@dataclass(frozen=True)
class HoldReading:
    """What the live angle says now. state: one of STATES ('waiting': too few samples; 'released': a hold and
    motion after it). hold_rad: how far the angle is (held) or was last held (released) from the quiet stance,
    NaN when not held or when no quiet stance was seen; noise_rad: the jitter of the still windows so far (NaN
    before the first)."""

    state: str
    hold_rad: float
    noise_rad: float

    def text(self) -> str:
        """The reading in a clinician's words: measured figures, no target."""
        jitter = f"marker jitter {math.degrees(self.noise_rad):.3f} deg" if math.isfinite(self.noise_rad) else ""
        hold = f"{math.degrees(self.hold_rad):.1f} deg back from the quiet stance" if math.isfinite(
            self.hold_rad) else ""
        if self.state == "waiting":
            return "hold: waiting for the angle"
        if self.state == "quiet":
            return f"quiet stance ({jitter})" if jitter else "quiet stance"
        if self.state == "moving":
            return "moving" + (f" ({jitter} while still)" if jitter else "")
        if self.state == "held":
            where = hold or "how far back is not known (the quiet stance was not seen)"
            return f"held {where}" + (f"; {jitter}" if jitter else "")
        return f"released from {hold}" if hold else "released"

    @staticmethod
    def details() -> str:
        """What the figures are, for a tooltip."""
        return ("How far the subject is held back from the quiet stance at the start of the recording, and how "
                f"much the angle jitters while still (its SD about a straight line over {WINDOW_S:g} s). No target "
                "angle is given: on the virtual lab a trial's precision was set by the subject's damping, not by "
                "how far the subject was pushed, and pushing further did not help (docs/release-guidance.md).")


def _line_fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope per s, SD of the residuals about the line) of one window."""
    tc = t - t.mean()
    slope = float(tc @ (y - y.mean()) / (tc @ tc)) if tc @ tc > 0 else 0.0
    resid = y - y.mean() - slope * tc
    return slope, float(np.sqrt(resid @ resid / max(len(y) - 2, 1)))


def _windows(t: np.ndarray, th: np.ndarray) -> list[tuple[float, float, float, bool]]:
    """The consecutive WINDOW_S windows with samples enough of finite t (N,) s and th (N,) rad, as (end time s,
    mean rad, jitter rad, still)."""
    out = []
    if t.size < MIN_WINDOW_SAMPLES:
        return out
    edges = np.arange(t[0], t[-1] + 1e-9, WINDOW_S)
    starts = np.searchsorted(t, edges)
    ends = np.searchsorted(t, edges + WINDOW_S)
    for i0, i1 in zip(starts, ends):
        if i1 - i0 < MIN_WINDOW_SAMPLES or t[i1 - 1] - t[i0] < 0.6 * WINDOW_S:
            continue
        slope, jitter = _line_fit(t[i0:i1], th[i0:i1])
        still = abs(slope) < STILL_SLOPE_RAD_S and jitter < STILL_JITTER_RAD
        out.append((float(t[i1 - 1]), float(th[i0:i1].mean()), jitter, bool(still)))
    return out


def _finite(t_s, theta_rad) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, float)
    th = np.asarray(theta_rad, float)
    ok = np.isfinite(t) & np.isfinite(th)
    return t[ok], th[ok]


def angle_jitter_rad(t_s, theta_rad) -> float:
    """The marker jitter of an angle record (t_s (N,) s, theta_rad (N,) rad, NaN = not measured): the RMS of the
    jitters of its still windows, NaN when it has none."""
    jitters = [w[2] for w in _windows(*_finite(t_s, theta_rad)) if w[3]]
    return float(np.sqrt(np.mean(np.square(jitters)))) if jitters else float("nan")


def hold_reading(t_s, theta_rad, *, t_start_s: float | None = None) -> HoldReading:
    """The reading now, from the live angle since the recording began: t_s (N,) s, theta_rad (N,) rad (NaN = not
    measured), oldest first; t_start_s: when the recording began (the quiet stance is looked for only when the
    angle was measured from then on: before the plane of sway is known, the first angles come from the push)."""
    t, th = _finite(t_s, theta_rad)
    windows = _windows(t, th)
    still = [w for w in windows if w[3]]
    noise = float(np.sqrt(np.mean([w[2] ** 2 for w in still]))) if still else float("nan")
    if t.size < MIN_WINDOW_SAMPLES:
        return HoldReading("waiting", float("nan"), noise)
    # the quiet stance: the first still window, when it ends within the recording's first seconds
    from_start = t_start_s is None or t[0] <= t_start_s + 0.3
    quiet = still[0][1] if from_start and still and still[0][0] <= t[0] + QUIET_S + WINDOW_S else float("nan")
    # released: a still window away from the quiet stance (a hold) and motion after it
    held_mean, released = float("nan"), False
    for _, mean, _, is_still in windows:
        away = not math.isfinite(quiet) or abs(mean - quiet) >= MIN_HOLD_RAD
        if is_still and away and not released:
            held_mean = mean
        released = released or (math.isfinite(held_mean) and not is_still)
    if released:
        return HoldReading("released", abs(held_mean - quiet), noise)
    # now: the last WINDOW_S of samples, still or not
    recent = t > t[-1] - WINDOW_S
    slope, jitter = _line_fit(t[recent], th[recent])
    if not (recent.sum() >= MIN_WINDOW_SAMPLES and abs(slope) < STILL_SLOPE_RAD_S and jitter < STILL_JITTER_RAD):
        return HoldReading("moving", float("nan"), noise)
    hold = abs(float(th[recent].mean()) - quiet)  # NaN without a quiet stance
    if math.isfinite(hold) and hold >= MIN_HOLD_RAD or not math.isfinite(quiet) and still:
        return HoldReading("held", hold, noise)
    return HoldReading("quiet", float("nan"), noise)
