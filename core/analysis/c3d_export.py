"""Marker trajectories as C3D (what OpenSim, Visual3D and Mokka read), with the maintained `c3d` package.

Two points, ANKLE and COG, in mm in the calibration's world frame (Z up); a frame where a marker was not
triangulated carries residual -1 (the C3D convention for "invalid"). C3D needs a constant frame rate: the
frames are placed at the median frame period of the trial (the exact timestamps stay in frames.csv).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from core.errors import InputError


def write_c3d(path: str | Path, t_s: np.ndarray, ankle_mm: np.ndarray, cog_mm: np.ndarray,
              residual_px: np.ndarray | None = None) -> Path:
    """t_s: (N,) s; ankle_mm, cog_mm: (N, 3) mm, NaN = missing; residual_px: (N, 2) or None."""
    import c3d

    t = np.asarray(t_s, float)
    if t.size < 2:
        raise InputError("a C3D file needs at least two frames")
    rate = 1.0 / float(np.median(np.diff(t)))
    writer = c3d.Writer(point_rate=rate, point_units="mm  ")
    writer.set_point_labels(["ANKLE", "COG"])
    frames = []
    res = np.zeros((t.size, 2)) if residual_px is None else np.nan_to_num(np.asarray(residual_px, float))
    for i in range(t.size):
        pts = np.zeros((2, 5), np.float32)
        for m, X in enumerate((ankle_mm[i], cog_mm[i])):
            if np.all(np.isfinite(X)):
                pts[m, :3] = X
                pts[m, 3] = max(float(res[i, m]), 0.0)
            else:
                pts[m, 3] = -1.0
        frames.append((pts, np.zeros((0, 0), np.float32)))
    writer.add_frames(frames)
    path = Path(path)
    try:
        with open(path, "wb") as fh, warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="No analog data")  # markers only: there is none
            writer.write(fh)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path


def read_c3d_points(path: str | Path) -> tuple[float, list[str], np.ndarray]:
    """(rate Hz, labels, points (N, P, 4) x, y, z, residual) from a C3D file; for checks and tests."""
    import c3d

    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No analog data")
        reader = c3d.Reader(fh)
        labels = [s.strip() for s in reader.point_labels]
        pts = np.array([p[:, :4] for _, p, _ in reader.read_frames()])
        return float(reader.point_rate), labels, pts
