"""Calibration rigs: boards of known squares at known 3D poses (calibration_targets/*.json).

Schema ("anklecam-rig", format_version 1), units mm:
    boards: [{id, squares: [cols, rows], square_mm, origin_mm: [x, y, z] (outer corner of square (0, 0)),
              col_axis: unit vector along the columns, row_axis: unit vector along the rows}]
Corner (i, j), i = 0..cols, j = 0..rows, lies at origin + square_mm (i col_axis + j row_axis). The square at
(0, 0) is black. OpenCV detects only the inner corners (i = 1..cols-1, j = 1..rows-1).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.files import read_text_file
from core.jsonutil import parse_json

RIG_FORMAT = "anklecam-rig"
TARGETS_DIR = Path(__file__).resolve().parents[2] / "calibration_targets"
PAPER_RIG_PATH = TARGETS_DIR / "paper_rig.json"


@dataclass(frozen=True)
class Board:
    id: str
    cols: int
    rows: int
    square_mm: float
    origin_mm: np.ndarray
    col_axis: np.ndarray
    row_axis: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.col_axis, self.row_axis)

    def corner(self, i, j) -> np.ndarray:
        i = np.asarray(i, dtype=float)[..., None]
        j = np.asarray(j, dtype=float)[..., None]
        return self.origin_mm + self.square_mm * (i * self.col_axis + j * self.row_axis)

    def all_corners(self) -> tuple[np.ndarray, list[str]]:
        """Every square corner (outer included): (N, 3) mm and ids 'board:i,j'."""
        jj, ii = np.mgrid[0:self.rows + 1, 0:self.cols + 1]
        pts = self.corner(ii.ravel(), jj.ravel())
        return pts, [f"{self.id}:{i}:{j}" for i, j in zip(ii.ravel(), jj.ravel())]

    def inner_corners(self) -> tuple[np.ndarray, list[str]]:
        """Inner corners in OpenCV's row-major order for pattern size (cols-1, rows-1): (N, 3), ids."""
        jj, ii = np.mgrid[1:self.rows, 1:self.cols]
        pts = self.corner(ii.ravel(), jj.ravel())
        return pts, [f"{self.id}:{i}:{j}" for i, j in zip(ii.ravel(), jj.ravel())]


@dataclass(frozen=True)
class Rig:
    name: str
    boards: list[Board]
    source: str = ""

    def corners(self, inner_only: bool = False) -> tuple[np.ndarray, list[str]]:
        """Unique 3D corners of the rig (shared edges counted once): (N, 3) mm and ids."""
        pts, ids = [], []
        seen: dict[tuple, str] = {}
        for board in self.boards:
            p, names = board.inner_corners() if inner_only else board.all_corners()
            for x, n in zip(p, names):
                key = tuple(np.round(x, 6))
                if key in seen:
                    continue
                seen[key] = n
                pts.append(x)
                ids.append(n)
        return np.array(pts), ids

    def as_dict(self) -> dict:
        return {"format": RIG_FORMAT, "format_version": 1, "name": self.name, "units": "mm",
                "boards": [{"id": b.id, "squares": [b.cols, b.rows], "square_mm": b.square_mm,
                            "origin_mm": b.origin_mm.tolist(), "col_axis": b.col_axis.tolist(),
                            "row_axis": b.row_axis.tolist()} for b in self.boards]}


def _vector(value, where: str, unit: bool = False) -> np.ndarray:
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and
                                                                not isinstance(v, bool) for v in value)):
        raise InputError(f"{where} must be a list of 3 numbers")
    v = np.array(value, dtype=float)
    if not np.all(np.isfinite(v)):
        raise InputError(f"{where} is not finite")
    if unit:
        n = np.linalg.norm(v)
        if abs(n - 1.0) > 1e-6:
            raise InputError(f"{where} must be a unit vector (length {n:.4f})")
    return v


def rig_from_dict(data, source: str = "rig") -> Rig:
    if not isinstance(data, dict) or data.get("format") != RIG_FORMAT:
        raise InputError(f"{source}: not an AnkleCam rig file (format must be {RIG_FORMAT!r})")
    if data.get("format_version") != 1:
        raise InputError(f"{source}: unsupported rig format_version {data.get('format_version')!r}")
    boards_json = data.get("boards")
    if not isinstance(boards_json, list) or not boards_json:
        raise InputError(f"{source}: 'boards' must be a non-empty list")
    boards, ids = [], set()
    for k, bj in enumerate(boards_json):
        where = f"{source}: board {k}"
        if not isinstance(bj, dict):
            raise InputError(f"{where} must be an object")
        bid = bj.get("id")
        if not isinstance(bid, str) or not bid or bid in ids:
            raise InputError(f"{where}: 'id' must be a unique non-empty string")
        ids.add(bid)
        sq = bj.get("squares")
        if not (isinstance(sq, list) and len(sq) == 2 and all(isinstance(s, int) and not isinstance(s, bool)
                                                               and 2 <= s <= 40 for s in sq)):
            raise InputError(f"{where} ({bid}): 'squares' must be [cols, rows], whole numbers 2..40")
        size = bj.get("square_mm")
        if not isinstance(size, (int, float)) or isinstance(size, bool) or not (1.0 <= size <= 500.0):
            raise InputError(f"{where} ({bid}): 'square_mm' must be a number of mm between 1 and 500")
        col = _vector(bj.get("col_axis"), f"{where} ({bid}) col_axis", unit=True)
        row = _vector(bj.get("row_axis"), f"{where} ({bid}) row_axis", unit=True)
        if abs(col @ row) > 1e-6:
            raise InputError(f"{where} ({bid}): col_axis and row_axis must be perpendicular")
        boards.append(Board(id=bid, cols=sq[0], rows=sq[1], square_mm=float(size),
                            origin_mm=_vector(bj.get("origin_mm"), f"{where} ({bid}) origin_mm"),
                            col_axis=col, row_axis=row))
    return Rig(name=str(data.get("name", "")), boards=boards, source=source)


def load_rig(path: str | Path = PAPER_RIG_PATH) -> Rig:
    path = Path(path)
    if not path.exists():
        raise InputError(f"rig file {path} does not exist; the paper's rig is {PAPER_RIG_PATH}")
    data = parse_json(read_text_file(path, "rig file"), f"rig file {path}")
    return rig_from_dict(data, source=str(path))
