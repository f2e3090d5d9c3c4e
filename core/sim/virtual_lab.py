"""The virtual lab: two simulated webcams with known geometry (the paper's layout), the ground truth for
every end-to-end test and the demo. This module holds the camera models; rendering lives in core.sim.render.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from core.geometry.dlt import DltCamera

IMAGE_SIZE = (640, 480)
RIG_TARGET_MM = np.array([90.0, 90.0, 750.0])


@dataclass(frozen=True)
class TrueCamera:
    """A pinhole camera with known truth. K: (3, 3) px; R: (3, 3) world->camera; center_mm: (3,);
    k1, k2: radial distortion about the principal point (OpenCV's convention)."""

    K: np.ndarray
    R: np.ndarray
    center_mm: np.ndarray
    image_size: tuple[int, int] = IMAGE_SIZE
    k1: float = 0.0
    k2: float = 0.0

    @cached_property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix scaled so P[2, 3] = 1."""
        P = self.K @ self.R @ np.hstack([np.eye(3), -self.center_mm[:, None]])
        return P / P[2, 3]

    def as_dlt_camera(self) -> DltCamera:
        return self._dlt_camera

    @cached_property
    def _dlt_camera(self) -> DltCamera:
        return DltCamera(dlt=self.P.reshape(-1)[:11], image_size=self.image_size, k1=self.k1, k2=self.k2)

    def depth_mm(self, points_3d: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) distance along the optical axis."""
        return (np.asarray(points_3d, float) - self.center_mm) @ self.R[2]

    def project(self, points_3d: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N, 2) observed (distorted) pixels."""
        return self.as_dlt_camera().project(points_3d)


def look_at(center_mm, target_mm, *, focal_px: float, image_size=IMAGE_SIZE, k1: float = 0.0,
            k2: float = 0.0, roll_rad: float = 0.0) -> TrueCamera:
    """A camera at center_mm looking at target_mm with world Z up and image y down."""
    center_mm = np.asarray(center_mm, dtype=float)
    forward = np.asarray(target_mm, dtype=float) - center_mm
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    if roll_rad:
        c, s = np.cos(roll_rad), np.sin(roll_rad)
        right, down = c * right + s * down, -s * right + c * down
    R = np.vstack([right, down, forward])
    w, h = image_size
    K = np.array([[focal_px, 0.0, (w - 1) / 2.0], [0.0, focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return TrueCamera(K=K, R=R, center_mm=center_mm, image_size=tuple(image_size), k1=k1, k2=k2)


def paper_cameras(distance_mm: float = 2500.0, mm_per_px: float = 4.0, *, k1: float = 0.0, k2: float = 0.0,
                  azimuths_deg=(25.0, 65.0), height_mm: float = 1000.0) -> list[TrueCamera]:
    """Two webcams about 2.5 m from the rig, both seeing both faces, ~4 mm per pixel (II.D)."""
    cams = []
    for az in np.radians(azimuths_deg):
        horiz = np.sqrt(max(distance_mm ** 2 - (height_mm - RIG_TARGET_MM[2]) ** 2, 1.0))
        center = RIG_TARGET_MM + np.array([-horiz * np.cos(az), -horiz * np.sin(az),
                                           height_mm - RIG_TARGET_MM[2]])
        cams.append(look_at(center, RIG_TARGET_MM, focal_px=distance_mm / mm_per_px, k1=k1, k2=k2,
                            roll_rad=np.radians(1.0 if az < np.pi / 4 else -1.5)))
    return cams
