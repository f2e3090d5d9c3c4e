"""Reading the CSV tables the CLI takes, with errors that name the file, the row and the fix."""

from __future__ import annotations

import csv
import math
import unicodedata
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.files import MAX_TEXT_FILE_BYTES, read_text_file


# What makes a spreadsheet run a cell as a formula, as it reads the cell: after NFKC (the full-width, small,
# superscript and subscript forms of = + - @ are the signs themselves; superscript and subscript minus become
# U+2212) and with every character that prints nothing left out
FORMULA_SIGNS = ("=", "+", "-", "@", "\u2212")
# letters and symbols that print as blanks (Hangul fillers, the braille blank): a reader sees nothing there either
BLANK_GLYPHS = frozenset("\u115f\u1160\u3164\uffa0\u2800")


def printing_characters(text: str) -> str:
    """The characters of text that print something: control and format characters (NUL, DEL, tab, BOM,
    zero-width, bidi controls, soft hyphen), separators and spaces of every kind (NBSP, line and paragraph
    separators), combining marks and blank glyphs left out."""
    return "".join(ch for ch in text if unicodedata.category(ch)[0] not in "CZM" and ch not in BLANK_GLYPHS)


def looks_like_formula(text: str) -> bool:
    """Whether a spreadsheet could take text as a formula: it starts with = + - @ (or a tab or CR, as CSV
    injection guidance has it) once read as a spreadsheet reads it, with or without Unicode compatibility
    normalisation (NFKC)."""
    if text.startswith(("\t", "\r")):
        return True
    seen = printing_characters(text)
    return seen.startswith(FORMULA_SIGNS) or \
        printing_characters(unicodedata.normalize("NFKC", seen)).startswith(FORMULA_SIGNS)


def read_csv_rows(path: str | Path, required: list[str], optional: list[str] = (), *, follow_links: bool = True,
                  max_bytes: int = MAX_TEXT_FILE_BYTES, what: str = "the table") -> tuple[list[dict], list[str]]:
    """Rows of a headed CSV as dicts of the stripped strings; checks the header has `required`. follow_links=False
    and max_bytes for a study's own files (core.files.read_text_file)."""
    path = Path(path)
    text = read_text_file(path, what, follow_links=follow_links, max_bytes=max_bytes)
    if "\x00" in text:
        raise InputError(f"{path} is not a text CSV file (it holds NUL bytes)")
    # (line number in the file, text): blank lines and '#' comments are skipped, yet errors name the true line
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), start=1)
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{path} is empty; expected a header {','.join(required)} and data rows")
    _refuse_commented_rows(path, text, lines[0])
    try:
        return _rows(path, lines, required, optional)
    except csv.Error as exc:  # a quote left open, a field over the csv module's limit
        raise InputError(f"{path} is not a CSV table the way it is written ({exc}); check the quoting") from None


def _refuse_commented_rows(path: Path, text: str, header_line: tuple[int, str]) -> None:
    """A '#' line after the header with as many fields as the header is a data row whose first field starts
    with '#' (a point id such as '#5'), not a comment: it is refused instead of silently dropped."""
    header_n, header_text = header_line
    fields = len(next(csv.reader([header_text])))
    for n, ln in enumerate(text.splitlines(), start=1):
        if n > header_n and ln.lstrip().startswith("#") and fields > 1 and ln.count(",") >= fields - 1:
            raise InputError(f"{path} line {n} starts with '#' but holds a whole row ({ln.strip()[:40]!r}); lines "
                             "starting with '#' are comments, so a point id cannot start with '#': rename the "
                             "point, or delete the line")


def _rows(path: Path, lines: list[tuple[int, str]], required: list[str], optional
          ) -> tuple[list[dict], list[str]]:
    numbers = [n for n, _ in lines]
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip() for h in next(reader)]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"{path}: the header lacks {', '.join(missing)}; expected {','.join(required)}"
                         f"{(' [,' + ','.join(optional) + ']') if optional else ''} (got {','.join(header)})")
    rows = []
    for cells in reader:
        lineno = numbers[reader.line_num - 1]  # a quoted field may span lines: the record's last line
        if len(cells) < len(header):
            cells = cells + [""] * (len(header) - len(cells))
        rows.append({"__line__": lineno, **{h: c.strip() for h, c in zip(header, cells)}})
    if not rows:
        raise InputError(f"{path} has a header but no data rows")
    return rows, header


def parse_float(value: str, path, row: dict, column: str, *, allow_missing: bool = False) -> float:
    if value == "" or value.lower() in ("nan", "na"):
        if allow_missing:
            return math.nan
        what = "is empty" if value == "" else f"holds {value!r}"
        raise InputError(f"{path} line {row['__line__']}: '{column}' {what}; every row needs a number there")
    try:
        v = float(value)
    except ValueError:
        raise InputError(f"{path} line {row['__line__']}: '{column}' = {value!r} is not a number") from None
    if math.isinf(v) or (math.isnan(v) and not allow_missing):
        raise InputError(f"{path} line {row['__line__']}: '{column}' = {value!r} is not a finite number")
    return v


def parse_count(value: str, path, row: dict, column: str) -> int:
    """A frame index or a count: a non-negative whole number, written as one (not 2.5, 1e3 or -1)."""
    text = value.strip()
    if not (text.isascii() and text.isdigit()) or len(text) > 18:
        raise InputError(f"{path} line {row['__line__']}: '{column}' = {value!r} is not a whole number "
                         "from 0 up")
    return int(text)


def read_calibration_points(path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """`point,X,Y,Z,x,y` -> ids, points_3d (N, 3) mm, points_2d (N, 2) px."""
    rows, _ = read_csv_rows(path, ["point", "X", "Y", "Z", "x", "y"])
    ids = [r["point"] for r in rows]
    _check_ids(path, rows, ids)
    X = np.array([[parse_float(r[c], path, r, c) for c in ("X", "Y", "Z")] for r in rows])
    x = np.array([[parse_float(r[c], path, r, c) for c in ("x", "y")] for r in rows])
    return ids, X, x


def read_image_points(path) -> tuple[list[str], np.ndarray]:
    """`point,x,y` -> ids, points_2d (N, 2) px; empty or NaN cells = not seen."""
    rows, _ = read_csv_rows(path, ["point", "x", "y"])
    ids = [r["point"] for r in rows]
    _check_ids(path, rows, ids)
    x = np.array([[parse_float(r[c], path, r, c, allow_missing=True) for c in ("x", "y")] for r in rows])
    return ids, x


def read_angle_record(path) -> tuple[np.ndarray, np.ndarray, bool]:
    """`t_s,theta_rad[,omega_rad_s]` -> t_s (N,), y (N, 1 or 2), has_omega. Empty cells = missing sample."""
    rows, header = read_csv_rows(path, ["t_s", "theta_rad"], ["omega_rad_s"])
    has_omega = "omega_rad_s" in header
    t = np.array([parse_float(r["t_s"], path, r, "t_s") for r in rows])
    cols = ["theta_rad", "omega_rad_s"] if has_omega else ["theta_rad"]
    y = np.array([[parse_float(r[c], path, r, c, allow_missing=True) for c in cols] for r in rows])
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise InputError(f"{path} line {rows[i + 1]['__line__']}: time runs backwards or repeats "
                         f"(t_s {t[i]:g} then {t[i + 1]:g}); the record must be in time order")
    return t, y, has_omega


def _check_ids(path, rows, ids) -> None:
    seen = {}
    for r, pid in zip(rows, ids):
        if pid == "":
            raise InputError(f"{path} line {r['__line__']}: the point id is empty")
        if pid in seen:
            raise InputError(f"{path} line {r['__line__']}: point id {pid!r} repeats line {seen[pid]}; "
                             "each point once per file")
        seen[pid] = r["__line__"]
