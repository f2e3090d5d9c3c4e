"""Live processing of the two camera streams: markers per frame, pairing by timestamp, triangulation and the
sway angle, for display (the recorded videos are analysed offline, with sub-frame alignment).

theta is core.sway.angle's, the analysis's own definition. Its plane and sign are those of the last analysed
trial (`adopt_direction`); before any, they are found from the subject's motion, positive from the far
extreme towards the quiet stance seen before it, as the analysis finds them from a trial. While a trial
records they are held (`hold_direction`), so the trace never flips sign at the release."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from core.geometry import dlt
from core.geometry.calibration_io import Calibration
from core.markers.detection import DetectorSettings, MarkerFix, MarkerTracker, detect_and_track
from core.sway.angle import angle_in_plane, orient_forward, principal_sway_axis
from core.capture.sync import LivePairer

GOOD_RESIDUAL_PX = 1.5
# RMS motion (mm) along the principal axis that shows the plane of sway live: a push (3-5 degrees, 50-90 mm at
# the COG marker) shows it; quiet-stance sway (about 5 mm) does not, whose far extreme would give a random sign
LIVE_MIN_SWAY_RMS_MM = 12.0


@dataclass(frozen=True)
class LivePoint:
    """One frame pair. markers_px: (C, 2, 2) [camera, (ankle, cog), (x, y)], NaN = not seen; ankle_mm,
    cog_mm: (3,) or NaN; theta_rad: signed sway angle (core.sway.angle), NaN until the plane of sway is known;
    quality: 'good' (both markers in both cameras, residual small), 'poor' (seen, large residual) or
    'lost'."""

    t_s: float
    markers_px: np.ndarray
    ankle_mm: np.ndarray
    cog_mm: np.ndarray
    theta_rad: float
    h_m: float
    residual_px: float
    skew_s: float
    quality: str


class LiveSwayAngle:
    """theta and h of one ankle/COG pair after another, as the analysis defines them (see the module's
    docstring for where the plane and sign come from)."""

    def __init__(self):
        self._lean = deque(maxlen=300)  # horizontal ankle->COG vectors (mm), 10 s: where the plane is found
        self.direction: np.ndarray | None = None  # (2,) world XY, positive theta
        self.direction_source = ""  # "trial" (the last analysed trial's) or "motion" (found live)
        self._held = False

    def add(self, ankle_mm: np.ndarray, cog_mm: np.ndarray) -> tuple[float, float]:
        """ankle_mm, cog_mm: (3,) world mm. Returns (theta_rad, h_m), NaN while the plane is not known."""
        v = np.asarray(cog_mm, float) - np.asarray(ankle_mm, float)
        self._lean.append(v[:2])
        self._update_direction()
        if self.direction is None:
            return float("nan"), float("nan")
        theta, length = angle_in_plane(v, self.direction)
        return float(theta[0]), float(length[0]) / 1000.0

    def adopt_direction(self, direction_xy) -> None:
        """Use an analysed trial's plane and sign of sway from now on (the live trace then reads as its plot)."""
        d = np.asarray(direction_xy, float)
        if d.shape == (2,) and np.all(np.isfinite(d)) and np.linalg.norm(d) > 0.5:
            self.direction, self.direction_source = d / np.linalg.norm(d), "trial"

    def hold_direction(self, held: bool) -> None:
        """While held, the plane and sign stay as they are (a trial is recording); an unknown one may still be
        found."""
        self._held = held

    def _update_direction(self) -> None:
        if self.direction_source == "trial" or (self._held and self.direction is not None) or len(self._lean) < 30:
            return
        h = np.asarray(self._lean)
        axis = principal_sway_axis(h, min_rms_mm=LIVE_MIN_SWAY_RMS_MM)
        if axis is None:
            return
        if self.direction is not None:  # the sign, once chosen, follows the plane as it is refined
            self.direction = axis if axis @ self.direction >= 0 else -axis
        else:  # the earliest samples in view are the stance before the motion
            self.direction = orient_forward(axis, h, h[: max(3, len(h) // 5)].mean(axis=0))
        self.direction_source = "motion"


class LiveProcessor:
    """Feed frames from either camera with `add(camera_slot, frame)`; it returns the LivePoints completed."""

    def __init__(self, calibration: Calibration | None, settings: DetectorSettings = DetectorSettings(),
                 max_skew_s: float = 1.0 / 60.0):
        self.calibration = calibration
        self.settings = settings
        self.trackers = [MarkerTracker(), MarkerTracker()]
        self.pairer = LivePairer(max_skew_s=max_skew_s)
        self.sway = LiveSwayAngle()

    def detect(self, camera_slot: int, image: np.ndarray) -> MarkerFix:
        """Called on camera_slot's own capture thread; settings may be replaced from the GUI (one assignment)."""
        return detect_and_track(image, self.trackers[camera_slot], self.settings)

    def add_fix(self, camera_slot: int, fix: MarkerFix, t_s: float) -> list[LivePoint]:
        out = []
        for fix0, fix1 in self.pairer.push(camera_slot, (fix, t_s), t_s):
            out.append(self._pair(fix0, fix1))
        return out

    def add(self, camera_slot: int, frame) -> list[LivePoint]:
        return self.add_fix(camera_slot, self.detect(camera_slot, frame.image), frame.t_capture_s)

    def _pair(self, a, b) -> LivePoint:
        (fa, ta), (fb, tb) = a, b
        pts = np.stack([fa.positions, fb.positions])  # (C, 2, 2)
        nan3 = np.full(3, np.nan)
        if self.calibration is None or not np.all(np.isfinite(pts)):
            return LivePoint(ta, pts, nan3, nan3, float("nan"), float("nan"), float("nan"), tb - ta,
                             "lost" if not np.all(np.isfinite(pts)) else "poor")
        tri = dlt.triangulate(self.calibration.cameras, pts)  # (C, 2 markers, 2): the markers as points
        ankle, cog = tri.points_3d
        resid = float(np.nanmax(tri.residuals_px))
        theta, h = self.sway.add(ankle, cog)
        quality = "good" if resid <= GOOD_RESIDUAL_PX else "poor"
        return LivePoint(ta, pts, ankle, cog, theta, h, resid, tb - ta, quality)


# ---- what each camera really delivers --------------------------------------------------------------------
RATE_WINDOW_S = 3.0  # the live rates and losses are over the last seconds
LOSS_SHOWN_SHARE = 0.01  # a camera losing more than this share of its frames is shown in colour
LOSS_WARNING_SHARE = 0.05  # ... more than this during a recording: said at once (the trial is flagged LOST)
MIN_FRAMES_JUDGED = 20  # a share of fewer frames than this says little


@dataclass(frozen=True)
class FrameCounts:
    """One camera's frames as the app received them, counted from their timestamps. Over the last
    RATE_WINDOW_S: delivered_fps (frames that reached the app per second), processed_fps (of those, the ones
    whose markers were found), lost_by_camera and lost_in_processing (frames missing from the timestamps:
    never delivered by the camera, or delivered and lost because the app did not read them in time), expected
    (frames the camera's rate gives over the window). The same since `start` (the recording) in the
    *_since_start fields. simulated: a virtual lab camera (its renderer falling behind counts as this computer's)."""

    delivered_fps: float
    processed_fps: float
    lost_by_camera: int
    lost_in_processing: int
    expected: int
    expected_since_start: int
    lost_by_camera_since_start: int
    lost_in_processing_since_start: int
    simulated: bool = False

    @property
    def lost(self) -> int:
        return self.lost_by_camera + self.lost_in_processing

    @property
    def lost_share(self) -> float:
        return self.lost / self.expected if self.expected else 0.0

    def lost_share_since_start(self, not_recorded: int = 0) -> float:
        """Share of the frames since `start` missing from the recording (`not_recorded`: the recorder's own
        drops, which the timestamps do not show)."""
        lost = self.lost_by_camera_since_start + self.lost_in_processing_since_start + not_recorded
        return lost / self.expected_since_start if self.expected_since_start else 0.0


class FrameTally:
    """Counts one camera's frames from their timestamps, on the capture thread; `counts()` from any thread.

    A gap of more than 1.5 frame periods (the camera's own period, the median of its recent intervals, so a
    camera that runs slow is not said to lose half its frames) holds round(gap / period) - 1 lost frames. Of
    those, the ones the source itself says it lost because it was read too late (`lost_in_processing_total`,
    cumulative: a driver buffer that overflowed) are the app's; the rest the camera never delivered."""

    def __init__(self, nominal_fps: float = 30.0, *, simulated: bool = False):
        self.nominal_fps = float(nominal_fps) if nominal_fps and nominal_fps > 0 else 30.0
        self.simulated = simulated
        self._lock = threading.Lock()
        self._events: deque = deque()  # (t_s, processed, lost_by_camera, lost_in_processing)
        self._intervals: deque = deque(maxlen=61)
        self._t_last: float | None = None
        self._processing_total = 0
        self._start_s: float | None = None
        self._since_start = [0, 0, 0]  # frames delivered, lost by camera, lost in processing

    def _period_s(self) -> float:
        if len(self._intervals) >= 10:
            return float(np.median(self._intervals))
        return 1.0 / self.nominal_fps

    def add(self, t_s: float, *, processed: bool = True, lost_in_processing_total: int = 0) -> None:
        """A frame delivered with timestamp t_s (s). lost_in_processing_total: the source's cumulative count of
        frames it lost because they were not read in time (0 for a source that cannot tell)."""
        with self._lock:
            lost_cam = lost_proc = 0
            if self._t_last is not None:
                dt = t_s - self._t_last
                period = self._period_s()
                missing = int(round(dt / period)) - 1 if dt > 1.5 * period else 0
                if dt > 0:
                    self._intervals.append(dt)
                new_proc = max(0, int(lost_in_processing_total) - self._processing_total)
                lost_proc = min(new_proc, missing) if missing > 0 else 0
                lost_cam = missing - lost_proc
            self._processing_total = max(self._processing_total, int(lost_in_processing_total))
            self._t_last = t_s
            self._events.append((t_s, bool(processed), lost_cam, lost_proc))
            while self._events and self._events[0][0] < t_s - RATE_WINDOW_S:
                self._events.popleft()
            if self._start_s is not None and t_s >= self._start_s:
                self._since_start[0] += 1
                self._since_start[1] += lost_cam
                self._since_start[2] += lost_proc

    def start(self, t_s: float) -> None:
        """Count the *_since_start figures from frames stamped at t_s on (a recording)."""
        with self._lock:
            self._start_s = t_s
            self._since_start = [0, 0, 0]

    def counts(self) -> FrameCounts:
        with self._lock:
            events = list(self._events)
            since = list(self._since_start)
            period = self._period_s()
        if len(events) >= 2:
            span = events[-1][0] - events[0][0]
            delivered = (len(events) - 1) / span if span > 0 else 0.0
            processed = sum(1 for e in events[1:] if e[1]) / span if span > 0 else 0.0
        else:
            span, delivered, processed = 0.0, 0.0, 0.0
        lost_cam = sum(e[2] for e in events[1:])
        lost_proc = sum(e[3] for e in events[1:])
        expected = len(events) - 1 + lost_cam + lost_proc if len(events) >= 2 else 0
        return FrameCounts(delivered_fps=delivered, processed_fps=processed, lost_by_camera=lost_cam,
                           lost_in_processing=lost_proc, expected=expected,
                           expected_since_start=since[0] + since[1] + since[2] if since[0] else 0,
                           lost_by_camera_since_start=since[1], lost_in_processing_since_start=since[2],
                           simulated=self.simulated)


def loss_warning(slot: int, counts: FrameCounts, not_recorded: int = 0) -> str:
    """What to say at once when camera `slot` lost over LOSS_WARNING_SHARE of a recording's frames ('' when
    it did not): how many, the cause the app can tell, and what to do."""
    if counts.expected_since_start < MIN_FRAMES_JUDGED:
        return ""
    share = counts.lost_share_since_start(not_recorded)
    if share <= LOSS_WARNING_SHARE:
        return ""
    busy = counts.lost_in_processing_since_start + not_recorded
    head = f"Camera {slot} has lost {100 * share:.0f} % of this trial's frames"
    if busy >= counts.lost_by_camera_since_start:
        cause = ("the computer is too busy to keep up with it. Close other programs (or wait until they finish), "
                 "then press Stop and repeat trial")
    elif counts.simulated:
        cause = ("the simulated camera drops frames itself, as a webcam in dim light or on a crowded USB "
                 "controller does; press Stop and repeat trial")
    else:
        cause = ("the camera itself sent too few (dim light halves many webcams' rate; two cameras on one USB "
                 "controller starve each other). More light or its own USB port, then press Stop and repeat "
                 "trial")
    return f"{head}: {cause}."


# ---- what the live panel says ----------------------------------------------------------------------------
STALE_PAIR_S = 1.0  # the last frame pair is this much older than the newest frame: the live figures are stale


def pair_gap_s(fps_values) -> float:
    """Frame pairs further apart than this are drawn as a gap in the live plot: 1.5 of the slower camera's
    frame periods (0.05 s before any camera said its rate)."""
    rates = [fps for fps in fps_values if fps]
    return 1.5 / min(rates) if rates else 0.05


@dataclass(frozen=True)
class LiveStatus:
    """What the live panel shows of the newest frame pair. light: 'good', 'poor' or 'lost' (the quality light);
    text: the sway line; sync_text: how far apart the two cameras took the pair, None to leave it as it is."""

    light: str
    text: str
    sync_text: str | None


def live_status(point: LivePoint | None, newest_frame_t_s: float | None, *, calibrated: bool,
                gap_s: float) -> LiveStatus | None:
    """The live panel's status from the last frame pair (`point`) and the newest frame of either camera (s,
    monotonic): stale pairs are said as such; None while there is nothing to say (no pair yet)."""
    if point is None or newest_frame_t_s is None:
        return None
    if newest_frame_t_s - point.t_s > STALE_PAIR_S:
        return LiveStatus("lost", "no frame pairs: the two cameras' frames do not come together", None)
    if np.isfinite(point.theta_rad):
        text = (f"sway {np.degrees(point.theta_rad):+.2f} deg, 3D fit "
                f"{'good' if point.quality == 'good' else 'poor'}, COG {point.h_m:.3f} m")
    elif point.quality == "lost":
        text = "markers not seen in both cameras"
    elif not calibrated:
        text = "no calibration: run the calibration wizard"
    else:
        text = "theta shows once the subject sways (plane of sway not yet seen)"
    apart_ms = abs(1000 * point.skew_s)
    coarse = apart_ms > 500 * gap_s / 1.5  # over half the slower camera's frame period
    return LiveStatus(point.quality, text, f"the two cameras' frames {apart_ms:.0f} ms apart"
                      + (" (coarse)" if coarse else ""))
