"""Small file-system helpers with our error messages."""

from __future__ import annotations

from pathlib import Path

from core.errors import InputError


def ensure_dir(path: str | Path) -> Path:
    """Create a folder (and its parents) or raise InputError saying why it cannot be."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the folder {out}: {exc.strerror or exc}") from exc
    return out


MAX_TEXT_FILE_BYTES = 64 * 1024 * 1024  # a calibration, rig, record or table of any real trial is far smaller


def read_text_file(path: str | Path, what: str, *, max_bytes: int = MAX_TEXT_FILE_BYTES) -> str:
    """The text of a UTF-8 file (a BOM is allowed), or InputError naming `what` and the problem: missing, a
    folder, larger than max_bytes, not text."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{what} {path} does not exist; check the path")
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder, not a file")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise InputError(f"{what} {path} is {size / 1e6:.0f} MB, more than the {max_bytes / 1e6:.0f} MB such a "
                             "file can be; check that it is the right file")
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path} is not a text file ({exc.reason})") from exc
