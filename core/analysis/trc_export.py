"""Marker trajectories as OpenSim's TRC (Track Row Column) text, beside the C3D of the same trial.

The layout OpenSim's documentation gives ("Marker (.trc) Files"): a header of three lines
(`PathFileType 4 (X/Y/Z) <file name>`, the key names DataRate CameraRate NumFrames NumMarkers Units OrigDataRate
OrigDataStartFrame OrigNumFrames, their values), a row naming each marker over its three columns after
`Frame#` and `Time`, a row labelling the columns X1 Y1 Z1 X2 ..., a blank row, then one tab-separated row per
frame: its number (from 1), its time in seconds, X Y Z of each marker. A marker not triangulated in a frame is
left blank, which OpenSim reads as missing (NaN).

Two markers, ANKLE and COG, in mm in the calibration's world frame (Z up). DataRate is the trial's median frame
rate (as in the C3D); the Time column keeps each frame's own timestamp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.errors import InputError
from core.files import atomic_write

TRC_MARKERS = ("ANKLE", "COG")
TRC_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                   "OrigDataStartFrame", "OrigNumFrames")


def _cell(value: float) -> str:
    return f"{value:.6f}" if np.isfinite(value) else ""


def trc_text(file_name: str, t_s: np.ndarray, ankle_mm: np.ndarray, cog_mm: np.ndarray) -> str:
    """The TRC file's text. t_s: (N,) s, N >= 2, finite, increasing at the median; ankle_mm, cog_mm: (N, 3) mm,
    NaN = missing."""
    t = np.asarray(t_s, float).reshape(-1)
    markers = [np.asarray(ankle_mm, float), np.asarray(cog_mm, float)]
    if t.size < 2:
        raise InputError("a TRC file needs at least two frames")
    if any(m.shape != (t.size, 3) for m in markers):
        raise InputError(f"a TRC file needs (N, 3) marker positions for the {t.size} frames")
    if not np.all(np.isfinite(t)):
        raise InputError("a TRC file needs a finite time for every frame")
    period_s = float(np.median(np.diff(t)))
    if not period_s > 0:
        raise InputError("a TRC file needs frame times that increase (their median step is not positive)")
    rate = 1.0 / period_s
    n = t.size
    values = (f"{rate:.6g}", f"{rate:.6g}", str(n), str(len(markers)), "mm", f"{rate:.6g}", "1", str(n))
    lines = ["\t".join(("PathFileType", "4", "(X/Y/Z)", file_name)),
             "\t".join(TRC_HEADER_KEYS),
             "\t".join(values),
             "\t".join(["Frame#", "Time"] + [f"{name}\t\t" for name in TRC_MARKERS]).rstrip("\t"),
             "\t".join(["", ""] + [f"{axis}{m + 1}" for m in range(len(markers)) for axis in "XYZ"]),
             ""]
    xyz = np.hstack(markers)  # (N, 3 * markers)
    for i in range(n):
        lines.append("\t".join([str(i + 1), f"{t[i]:.6f}", *(_cell(v) for v in xyz[i])]))
    return "\n".join(lines) + "\n"


def write_trc(path: str | Path, t_s: np.ndarray, ankle_mm: np.ndarray, cog_mm: np.ndarray) -> Path:
    """markers.trc written whole or not at all (an exclusively created temporary, then a rename)."""
    path = Path(path)
    text = trc_text(path.name, t_s, ankle_mm, cog_mm)
    with atomic_write(path, "the TRC marker file") as fh:
        fh.write(text.encode("ascii"))
    return path
