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
