"""Calibration and triangulation from point tables, the command line's `calibrate` and `triangulate`: one CSV of
known 3D points and their image positions per camera (point,X,Y,Z,x,y) to a calibration with its leave-one-out
error; one CSV of image points per camera (point,x,y) to 3D points, joined by point id."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core import tables
from core.errors import AnkleCamError, InputError
from core.geometry import calibration_io, dlt


@dataclass(frozen=True)
class PointCalibration:
    """calibration: the cameras in the files' order with their RMS and point counts; fits: each camera's DLT
    fit; loo: the leave-one-out 3D error (None with one camera), in the world's units (mm for our rigs)."""

    calibration: calibration_io.Calibration
    fits: tuple[dlt.DltFit, ...]
    loo: dict | None


def calibrate_from_point_files(point_files: list[Path], *, distortion: bool = False) -> PointCalibration:
    """One DLT camera per `point,X,Y,Z,x,y` file (mm, px) and, with two or more, the leave-one-out 3D error.
    InputError naming the file when a file is unreadable, or one camera's file is given twice."""
    per_cam = [tables.read_calibration_points(p) for p in point_files]
    for a in range(len(per_cam)):
        for b in range(a + 1, len(per_cam)):
            if np.array_equal(per_cam[a][2], per_cam[b][2]):
                raise InputError(f"{point_files[a]} and {point_files[b]} hold the same image points: one camera's "
                                 "file given twice? Give each camera's own points")
    fits = []
    for (ids, X, x), path in zip(per_cam, point_files):
        try:
            fits.append(dlt.fit_dlt(X, x, distortion=distortion, ids=ids))
        except AnkleCamError as exc:
            raise type(exc)(f"{path}: {exc}") from exc
    loo = None
    if len(per_cam) >= 2:
        loo = dlt.leave_one_out([p[1] for p in per_cam], [p[2] for p in per_cam], [p[0] for p in per_cam],
                                distortion=distortion).as_dict()
    cal = calibration_io.Calibration(cameras=[f.camera for f in fits], rms_px=[f.rms_px for f in fits],
                                     n_points=[len(p[0]) for p in per_cam], loo=loo,
                                     source="anklecam calibrate " + " ".join(str(p) for p in point_files))
    return PointCalibration(calibration=cal, fits=tuple(fits), loo=loo)


@dataclass(frozen=True)
class TriangulatedPoint:
    """One point id: X_mm (3,) world units (NaN when fewer than 2 cameras saw it), residual_px the RMS of its
    reprojection errors over the cameras that saw it (None when not triangulated), residuals_px (C,) per
    camera (NaN = not seen), cameras the number that saw it."""

    point: str
    X_mm: tuple[float, float, float]
    residual_px: float | None
    residuals_px: tuple[float, ...]
    cameras: int

    @property
    def triangulated(self) -> bool:
        return bool(np.isfinite(self.X_mm[0]))

    def as_dict(self) -> dict:
        return {"point": self.point, "X": self.X_mm[0], "Y": self.X_mm[1], "Z": self.X_mm[2],
                "residual_px": self.residual_px, "residuals_px": list(self.residuals_px), "cameras": self.cameras}


def joined_image_points(per_camera: list[tuple[list[str], np.ndarray]]) -> tuple[list[str], np.ndarray]:
    """Point ids in the order first seen over the cameras, and points_2d (C, N, 2) px, NaN = not seen by that
    camera."""
    ids: list[str] = []
    for cam_ids, _ in per_camera:
        ids += [i for i in dict.fromkeys(cam_ids) if i not in ids]
    obs = np.full((len(per_camera), len(ids), 2), np.nan)
    column = {pid: n for n, pid in enumerate(ids)}
    for c, (cam_ids, x) in enumerate(per_camera):
        for pid, xy in zip(cam_ids, x):
            obs[c, column[pid]] = xy
    return ids, obs


def triangulate_point_files(cal: calibration_io.Calibration, point_files: list[Path]) -> list[TriangulatedPoint]:
    """3D points from one `point,x,y` file per camera (top-left px, in the calibration's camera order)."""
    if len(point_files) != len(cal.cameras):
        raise InputError(f"the calibration has {len(cal.cameras)} cameras but {len(point_files)} --points2d "
                         "files were given; give one per camera, in the calibration's order")
    ids, obs = joined_image_points([tables.read_image_points(p) for p in point_files])
    tri = dlt.triangulate(cal.cameras, obs)
    points = []
    for n, pid in enumerate(ids):
        X, r = tri.points_3d[n], tri.residuals_px[n]
        seen = np.isfinite(r)
        rms = float(np.sqrt(np.mean(r[seen] ** 2))) if seen.any() and np.isfinite(X[0]) else None
        points.append(TriangulatedPoint(point=pid, X_mm=tuple(float(v) for v in X), residual_px=rms,
                                        residuals_px=tuple(float(v) for v in r), cameras=int(tri.n_cameras[n])))
    return points
