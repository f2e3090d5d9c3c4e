"""Live processing of the two camera streams: markers per frame, pairing by timestamp, triangulation and the
sway angle, for display (the recorded videos are analysed offline, with sub-frame alignment)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from core import dlt
from core.calibration_io import Calibration
from core.markers import DetectorSettings, MarkerFix, MarkerTracker, detect_and_track
from core.sync import LivePairer

GOOD_RESIDUAL_PX = 1.5


@dataclass(frozen=True)
class LivePoint:
    """One frame pair. markers_px: (C, 2, 2) [camera, (ankle, cog), (x, y)], NaN = not seen; ankle_mm,
    cog_mm: (3,) or NaN; theta_rad: signed sway angle (forward = the direction of the standing lean);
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


class LiveProcessor:
    """Feed frames from either camera with `add(camera_slot, frame)`; it returns the LivePoints completed."""

    def __init__(self, calibration: Calibration | None, settings: DetectorSettings = DetectorSettings(),
                 max_skew_s: float = 1.0 / 60.0):
        self.calibration = calibration
        self.settings = settings
        self.trackers = [MarkerTracker(), MarkerTracker()]
        self.pairer = LivePairer(max_skew_s=max_skew_s)
        self._lean = deque(maxlen=300)  # horizontal ankle->COG vectors, for the forward direction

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

    def _forward(self) -> np.ndarray:
        """The plane of sway from recent motion (its principal horizontal axis), signed so the standing
        lean is forward; the ankle marker's lateral offset from the midline then drops out of theta."""
        h = np.array(self._lean)
        mean = h.mean(axis=0)
        if len(h) >= 30:
            _, s, vt = np.linalg.svd(h - mean, full_matrices=False)
            if s[0] / np.sqrt(len(h)) > 3.0:  # mm: the body has swayed enough to show its plane
                self._plane = vt[0]
        d = getattr(self, "_plane", None)
        if d is None:
            norm = np.linalg.norm(mean)
            return mean / norm if norm > 1e-6 else np.array([1.0, 0.0])
        return d if mean @ d >= 0 else -d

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
        v = cog - ankle
        self._lean.append(v[:2])
        forward = self._forward()
        theta = float(np.arctan2(v[:2] @ forward, v[2]))
        h = float(np.hypot(v[:2] @ forward, v[2]) / 1000.0)
        quality = "good" if resid <= GOOD_RESIDUAL_PX else "poor"
        return LivePoint(ta, pts, ankle, cog, theta, h, resid, tb - ta, quality)
