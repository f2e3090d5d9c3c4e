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
    # where the forward velocity last rose from rest (its zero crossing) before t_release_s, which it can precede
    # by much when the motion is slow to stand out of the noise: the release fit looks for the release from here on
    t_at_rest_s: float = float("nan")


REACTION_ALLOWANCE_S = 0.2
# velocity smoothing windows tried in turn: a noisy record needs a longer one for its release to stand out
VELOCITY_WINDOWS_S = (0.25, 0.5, 1.0)
SPIKE_S = 0.2  # median filter before differentiating: removes glitches of up to three frames at 30 Hz
SETTLED_WINDOW_S = 0.5
STILL_MOVING_FRACTION = 0.3  # of the release's peak velocity, over the record's last SETTLED_WINDOW_S
MIN_AFTER_RELEASE_S = 1.0
SETTLING_S = 4.0  # after the release, long enough for the first overshoot and most of the return


# The two filters below are scipy.ndimage.median_filter(mode="mirror") and scipy.signal.savgol_filter(polyorder
# 2, deriv 1, mode "interp"), written out (tests/test_recoil_filters.py holds them equal): importing
# scipy.signal and scipy.ndimage for them was most of a command's start-up.


def median_smooth(x: np.ndarray, size: int) -> np.ndarray:
    """(N,) running median over an odd window of `size` samples, the ends mirrored (d c b | a b c d | c b a)."""
    half = size // 2
    padded = np.pad(x, half, mode="reflect")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)


def savgol_velocity(x: np.ndarray, window: int, dt_s: float) -> tuple[np.ndarray, float]:
    """Savitzky-Golay first derivative (local quadratic, odd `window` samples) of x (N,) sampled every dt_s:
    (dx/dt (N,), the norm of the filter's weights, which turns a white noise SD into the derivative's). At
    the ends, the derivative of the quadratic fitted to the first (last) window."""
    half = window // 2
    k = np.arange(-half, half + 1, dtype=float)
    weights = k / (dt_s * float(k @ k))  # the quadratic term drops out of the centre's slope by symmetry
    out = np.empty(len(x))
    out[half:len(x) - half] = np.lib.stride_tricks.sliding_window_view(x, window) @ weights
    if half:
        offsets = np.arange(window, dtype=float)
        head = np.polyder(np.polyfit(offsets, x[:window], 2))
        tail = np.polyder(np.polyfit(offsets, x[-window:], 2))
        out[:half] = np.polyval(head, offsets[:half]) / dt_s
        out[len(x) - half:] = np.polyval(tail, offsets[window - half:]) / dt_s
    return out, float(np.linalg.norm(weights))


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
    # a glitch of up to three frames (a mistracked marker, the record's first frame) is no release
    despiked = median_smooth(th, max(3, int(round(SPIKE_S / dt)) | 1))
    # the velocity's noise from the angle's own: second differences of a smooth motion are nearly nothing,
    # so they measure the noise even in a record that moves most of the time
    theta_noise = np.median(np.abs(np.diff(th, 2))) * 1.4826 / np.sqrt(6.0)
    for smooth_s in VELOCITY_WINDOWS_S:  # the shortest window in which the release stands out of the noise
        win = max(5, int(round(smooth_s / dt)) | 1)
        win = min(win, (len(th) // 2) * 2 - 1)
        om, weights_norm = savgol_velocity(despiked, win, dt)
        # the filter's edges extrapolate a polynomial through noise: no release is looked for there
        edge = win // 2
        inner = om.copy()
        if edge:
            inner[:edge] = inner[-edge:] = -np.inf
        i_peak = int(np.argmax(inner))
        peak = om[i_peak]
        noise = theta_noise * weights_norm
        if peak > max(5 * noise, 1e-4):
            break
    if peak <= max(5 * noise, 1e-4):
        raise EstimationError("no release found: the angle never moves forward faster than its noise; "
                              "record a hold-and-release trial (push, hold, then let go)")
    # back from the fastest forward motion to where it began: the velocity's zero crossing (the held
    # body is at rest) or, for a body still drifting, where it fell to a small fraction of the peak
    i_rel = i_peak
    while i_rel > 0 and om[i_rel - 1] > max(0.02 * peak, 3 * noise):  # until at rest, within the noise
        i_rel -= 1
    # the threshold stops the walk where the motion stands out of the noise, which for a slow start (near critical
    # damping, a noisy record) can be 0.4-0.7 s after the release: on, to where the velocity was last at rest (a
    # held body's velocity is noise about zero; the smoothing, centred, moves the crossing earlier, never later)
    i_rest = i_rel
    while i_rest > edge and om[i_rest - 1] > 0:
        i_rest -= 1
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
    # a record stopped while the recoil was under way: too little of the free response to fit. (Motion at
    # the end of a long record is the subject's own, after the recoil, and does not matter.)
    tail = om[(grid > grid[-1] - SETTLED_WINDOW_S - edge * dt) & (np.arange(len(om)) < len(om) - edge)]
    since_release = grid[-1] - grid[i_rel]
    still_moving = np.max(np.abs(tail)) > STILL_MOVING_FRACTION * peak
    if grid[-1] - grid[i_peak] < MIN_AFTER_RELEASE_S or (since_release < SETTLING_S and still_moving):
        raise EstimationError(f"the recording ends {since_release:.1f} s after the release, with the "
                              "subject still moving: the recoil is cut short; keep recording until the subject "
                              "has settled (about 5 s after the release), then analyse again")
    t_rel, t_start = grid[i_rel], grid[i_start]
    i_release = int(np.searchsorted(t_s, t_rel))
    j_start = int(np.searchsorted(t_s, t_start))
    j_end = int(np.searchsorted(t_s, t_start + max_duration_s, side="right"))
    if j_end - j_start < 20:
        raise EstimationError(f"the recoil phase after t = {t_start:.2f} s is only {j_end - j_start} samples "
                              "long; keep recording until the subject has settled")
    return RecoilPhase(i_release=i_release, i_start=j_start, i_end=j_end, t_release_s=float(t_rel),
                       t_start_s=float(t_start), overshoot=overshoot, t_at_rest_s=float(grid[i_rest]))


START_WINDOW_S = 0.2  # the record's first samples, averaged against the noise
AT_START_FRACTION = 0.8  # of the largest displacement from the final angle
MOVING_WITHIN_S = 1.0  # ... and by then it has moved MOVED_FRACTION of the way back (a held body has not)
MOVED_FRACTION = 0.2


def recoil_from_first_sample(t_s: np.ndarray, theta: np.ndarray, *, max_duration_s: float = 30.0
                             ) -> RecoilPhase | None:
    """A record that starts at the release (an angle CSV cut there, as the paper's synthetic records are):
    the release is its first sample when the record begins at (AT_START_FRACTION of) its largest displacement
    from the final angle, either side, instead of near the standing angle a trial starts from before its push,
    and is on its way back within MOVING_WITHIN_S (a record that begins during a hold is not).
    None otherwise (find_recoil then looks for the release). t_s: (N,) s; theta: (N,) rad, NaN allowed."""
    t_s = np.asarray(t_s, float)
    theta = np.asarray(theta, float)
    good = np.isfinite(theta)
    if good.sum() < 20:
        return None
    t, th = t_s[good], theta[good]
    settled = float(np.mean(th[t >= t[-1] - SETTLED_WINDOW_S]))
    start = float(np.mean(th[t <= t[0] + START_WINDOW_S]))
    # the largest displacement of the record averaged as its start is: one noisy sample is not a displacement
    n = max(1, int(np.count_nonzero(t <= t[0] + START_WINDOW_S)))
    smoothed = np.convolve(th - settled, np.full(n, 1.0 / n), mode="valid")
    if abs(start - settled) < AT_START_FRACTION * float(np.max(np.abs(smoothed))):
        return None
    # a record that begins during a hold stays there: its release comes later (find_recoil finds it)
    within = th[(t >= t[0] + MOVING_WITHIN_S - START_WINDOW_S) & (t <= t[0] + MOVING_WITHIN_S)]
    if within.size == 0 or abs(float(np.mean(within)) - start) < MOVED_FRACTION * abs(start - settled):
        return None
    end = int(np.searchsorted(t_s, t_s[0] + max_duration_s, side="right"))
    return RecoilPhase(i_release=0, i_start=0, i_end=end, t_release_s=float(t_s[0]), t_start_s=float(t_s[0]),
                       overshoot=False, t_at_rest_s=float(t_s[0]))
