"""Lens intrinsics from several views of one flat checkerboard (Zhang's method, as OpenCV's calibrateCamera).

The rig-based DLT can fit radial distortion itself (core.geometry.dlt.fit_dlt(distortion=True)); this is the other
route: wave one board in front of a camera, then use its focal length and distortion as a check or a prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import CalibrationError

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


@dataclass(frozen=True)
class Intrinsics:
    """K: (3, 3) pixels; distortion: (5,) OpenCV's (k1, k2, p1, p2, k3); rms_px: overall reprojection RMS;
    per_view_rms_px: (V,); views_used: names of the views whose board was found."""

    K: np.ndarray
    distortion: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    image_size: tuple[int, int]
    views_used: list[str]
    views_rejected: list[str]

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    def as_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": float(self.K[0, 2]), "cy": float(self.K[1, 2]),
                "distortion": self.distortion.tolist(), "rms_px": self.rms_px,
                "per_view_rms_px": self.per_view_rms_px.tolist(), "image_size": list(self.image_size),
                "views_used": self.views_used, "views_rejected": self.views_rejected}


def find_board(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Inner corners of one board, sub-pixel: (M, 2) pixels in OpenCV's order, or None when not found."""
    ok, corners = cv2.findChessboardCorners(gray, pattern,
                                            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics(images: dict[str, np.ndarray], pattern: tuple[int, int], square_mm: float, *,
                         fix_aspect_ratio: bool = True, min_views: int = 5) -> Intrinsics:
    """images: name -> (H, W) or (H, W, 3) uint8 views of one board with pattern = (corners per row, rows)."""
    if square_mm <= 0:
        raise CalibrationError(f"the square size must be positive (got {square_mm} mm)")
    obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:pattern[0], 0:pattern[1]].T.reshape(-1, 2) * square_mm
    object_points, image_points, used, rejected, sizes = [], [], [], [], set()
    for name, image in images.items():
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        sizes.add(gray.shape[::-1])
        corners = find_board(gray, pattern)
        if corners is None:
            rejected.append(name)
            continue
        object_points.append(obj)
        image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
        used.append(name)
    if len(sizes) > 1:
        raise CalibrationError(f"the views differ in size ({sorted(sizes)}); use one camera mode for all")
    if len(used) < min_views:
        raise CalibrationError(
            f"the {pattern[0]}x{pattern[1]} board was found in only {len(used)} of {len(images)} views; at least "
            f"{min_views} are needed (show the whole board, tilted differently in each view)")
    size = sizes.pop()
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0
    K0 = np.eye(3)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, K0, None, flags=flags)
    per_view = []
    for o, i, r, t in zip(object_points, image_points, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - i).reshape(-1, 2) ** 2, axis=1)))))
    return Intrinsics(K=K, distortion=dist.reshape(-1), rms_px=float(rms), per_view_rms_px=np.array(per_view),
                      image_size=size, views_used=used, views_rejected=rejected)
