"""Finding the release and the recoil phase of a hold-and-release trial (Fig. 1, section III).

The release is where the body leaves the held posture: walking back from the fastest forward motion to where
the forward velocity began (its zero crossing, or 2 % of its peak). The recoil phase starts at the first extreme
after release (velocity crossing zero, Fig. 1D), where the paper starts the analysis; an over-damped subject
has no such extreme, and the phase then starts 0.2 s after the fastest forward motion, when the subject's own
reaction to the release (a torque that outlasts it) is over and the motion is a free response again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from core.errors import EstimationError


@dataclass(frozen=True)
class RecoilPhase:
    """Indices into the trial: i_release, i_start (recoil start), i_end (exclusive); times in s."""

    i_release: int
    i_start: int
    i_end: int
    t_release_s: float
    t_start_s: float
    overshoot: bool


REACTION_ALLOWANCE_S = 0.2


def _fill(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    good = np.isfinite(x)
    return np.interp(t, t[good], x[good])


def find_recoil(t_s: np.ndarray, theta: np.ndarray, *, max_duration_s: float = 30.0) -> RecoilPhase:
    """t_s: (N,) s; theta: (N,) rad, positive forward, NaN allowed. Raises EstimationError when the record
    holds no release."""
    t_s = np.asarray(t_s, float)
    theta = np.asarray(theta, float)
    if np.isfinite(theta).sum() < 20:
        raise EstimationError("too few valid angle samples to find the release (need 20 or more)")
    dt = float(np.median(np.diff(t_s)))
    grid = np.arange(t_s[0], t_s[-1] + 0.5 * dt, dt)
    th = np.interp(grid, t_s, _fill(t_s, theta))
    win = max(5, int(round(0.25 / dt)) | 1)
    win = min(win, (len(th) // 2) * 2 - 1)
    om = savgol_filter(th, win, 2, deriv=1, delta=dt)
    i_peak = int(np.argmax(om))
    peak = om[i_peak]
    noise = np.median(np.abs(om - np.median(om))) * 1.4826
    if peak <= max(5 * noise, 1e-4):
        raise EstimationError("no release found: the angle never moves forward faster than its noise; "
                              "record a hold-and-release trial (push, hold, then let go)")
    # back from the fastest forward motion to where it began: the velocity's zero crossing (the held
    # body is at rest) or, for a body still drifting, where it fell to a small fraction of the peak
    i_rel = i_peak
    while i_rel > 0 and om[i_rel - 1] > 0.02 * peak:
        i_rel -= 1
    i_start = None
    for i in range(i_peak, len(om) - 1):
        if om[i] > 0 and om[i + 1] <= 0:
            i_start = i + 1 if abs(om[i + 1]) < abs(om[i]) else i
            break
    overshoot = i_start is not None
    settled = np.mean(th[-max(3, len(th) // 10):])
    amp_release = abs(th[i_rel] - settled)
    if overshoot:
        amp = abs(th[i_start] - settled)
        if amp < 0.1 * amp_release:
            overshoot = False  # a wiggle in an over-damped approach, not a recoil
    if not overshoot:
        # No extreme to start from. Past the fastest forward motion the subject's own reaction to the release
        # is over and the motion is a free response (from a non-zero velocity, which the fit estimates).
        i_start = min(i_peak + int(round(REACTION_ALLOWANCE_S / dt)), len(th) - 1)
    t_rel, t_start = grid[i_rel], grid[i_start]
    i_release = int(np.searchsorted(t_s, t_rel))
    j_start = int(np.searchsorted(t_s, t_start))
    j_end = int(np.searchsorted(t_s, t_start + max_duration_s, side="right"))
    if j_end - j_start < 20:
        raise EstimationError(f"the recoil phase after t = {t_start:.2f} s is only {j_end - j_start} samples "
                              "long; keep recording until the subject has settled")
    return RecoilPhase(i_release=i_release, i_start=j_start, i_end=j_end, t_release_s=float(t_rel),
                       t_start_s=float(t_start), overshoot=overshoot)
