"""Live processing of the two camera streams: markers per frame, pairing by timestamp, triangulation and the
sway angle, for display (the recorded videos are analysed offline, with sub-frame alignment).

theta is core.sway.angle's, the analysis's own definition. Its plane and sign are those of the last analysed
trial (`adopt_direction`); before any, they are found from the subject's motion, positive from the far
extreme towards the quiet stance seen before it, as the analysis finds them from a trial. While a trial
records they are held (`hold_direction`), so the trace never flips sign at the release."""

from __future__ import annotations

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
