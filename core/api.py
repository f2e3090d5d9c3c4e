"""AnkleCam's science for a script or a notebook: load a calibration, triangulate, estimate a record.

    from core import api
    cal = api.load_calibration("calibration.json")                      # the app's or `anklecam calibrate`'s
    ankle_mm, cog_mm = api.triangulate(cal, ankle_px), api.triangulate(cal, cog_px)   # (C, N, 2) px -> (N, 3)
    result = api.estimate_markers(t_s, ankle_mm, cog_mm, mass_kg=75.0)  # result.k, result.fit.b, ...

The same functions the app and the command line run (core.geometry and core.analysis.trial), under names that
stay put while the modules behind them move. Units: world mm (Z up), pixels with the origin at the centre of
the top-left pixel, angles in radians, time in seconds, mass in kg. examples/quickstart.py runs all three.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.analysis.trial import TrialResult, analyse_angle, analyse_markers, angle_only
from core.errors import InputError
from core.geometry.calibration_io import Calibration, load_calibration as _load_calibration
from core.geometry.dlt import Triangulation, triangulate as _triangulate

__all__ = ["Calibration", "Triangulation", "TrialResult", "estimate_angle", "estimate_markers", "load_calibration",
           "triangulate", "triangulation"]


def load_calibration(path: str | Path, *, image_origin: str = "top-left",
                     image_height: float | None = None) -> Calibration:
    """A calibration file: AnkleCam's JSON, or an 11-row DLT coefficient CSV (one column per camera; a CSV
    with a bottom-left image origin needs image_height in px). Raises CalibrationError or InputError saying
    what is wrong with the file."""
    return _load_calibration(path, image_origin=image_origin, image_height=image_height)


def triangulation(calibration: Calibration, points_px) -> Triangulation:
    """points_px: (C, N, 2) observed pixels of N points in each of the calibration's C cameras (NaN where a
    camera did not see one). The full result: points_3d (N, 3) mm, residuals_px (N, C), n_cameras (N,)."""
    obs = np.asarray(points_px, dtype=float)
    if obs.ndim != 3 or obs.shape[0] != len(calibration.cameras) or obs.shape[2] != 2:
        raise InputError(f"points_px must be (cameras, points, 2) with {len(calibration.cameras)} cameras, got "
                         f"an array of shape {obs.shape}")
    return _triangulate(calibration.cameras, obs)


def triangulate(calibration: Calibration, points_px) -> np.ndarray:
    """(N, 3) world points in mm from (C, N, 2) observed pixels; NaN rows where fewer than two cameras saw
    the point. The linear least squares of the paper's eq. 5, refined on the reprojection error."""
    return triangulation(calibration, points_px).points_3d


def estimate_markers(t_s, ankle_mm, cog_mm, *, mass_kg: float, method: str = "best") -> TrialResult:
    """A hold-and-release trial from its two markers: t_s (N,) s; ankle_mm, cog_mm (N, 3) world mm (NaN rows
    = not triangulated). method "best": the release model (b, k_s) with the paper's EKF as a cross-check;
    "paper": the paper's iterated EKF (II.F). Returns the trial's result: k, k_se (N m/rad), fit.b, fit.k_s,
    fit.zeta, ..., and as_dict() for the record the app files."""
    return analyse_markers(np.asarray(t_s, float), np.asarray(ankle_mm, float), np.asarray(cog_mm, float),
                           mass_kg=mass_kg, method=method)


def estimate_angle(t_s, theta_rad, *, mass_kg: float, h_m: float, method: str = "best") -> TrialResult:
    """The same from a sway angle record: theta_rad (N,) rad (NaN = not measured), h_m the COG height above
    the ankle in m (then the inertia is m h^2)."""
    return analyse_angle(np.asarray(t_s, float), angle_only(theta_rad, h_m), mass_kg=mass_kg, method=method)
