"""numba kernels with an on-disk cache that only this user can write: the EKF's inner loops, the release
model's inner solve and the marker centroid are compiled once (at install, `make`), then loaded by every
process that needs them."""

from __future__ import annotations

import os
import stat
import tempfile

from numba import config as numba_config
from numba import njit


def _private_cache_dir() -> str | None:
    """A cache folder of this user's own in the temporary folder: made with mode 0700, and refused when it
    is a link or someone else's (numba's cache files are code, so nobody else's may be loaded)."""
    path = os.path.join(tempfile.gettempdir(), f"anklecam-numba-{os.getuid() if hasattr(os, 'getuid') else 0}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        info = os.lstat(path)
    except OSError:
        return None
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode) or \
            (hasattr(os, "getuid") and info.st_uid != os.getuid()) or info.st_mode & 0o022:
        return None
    return path if os.access(path, os.W_OK) else None


def compiled(fn=None, *, nogil: bool = False, error_model: str = "python"):
    """njit with numba's on-disk cache, so only the first run waits for the compiler. numba keeps it beside
    the module or in the user's cache folder; where neither can be written (a read-only install, an
    unwritable HOME) it goes to a private temporary folder, and without even that it is compiled each run.
    nogil: the kernel lets other threads run meanwhile (the two cameras' tracking threads). error_model:
    "numpy" lets a division by zero give inf or NaN, as numpy does, instead of raising ZeroDivisionError.
    As @compiled or @compiled(nogil=True, ...)."""
    options = {"nogil": nogil, "error_model": error_model}
    if fn is None:
        return lambda f: compiled(f, **options)
    try:
        return njit(cache=True, **options)(fn)
    except RuntimeError:  # numba found no cache location it can write
        pass
    if not numba_config.CACHE_DIR:
        folder = _private_cache_dir()
        if folder is not None:
            numba_config.CACHE_DIR = folder
            try:
                return njit(cache=True, **options)(fn)
            except RuntimeError:
                numba_config.CACHE_DIR = ""
    return njit(**options)(fn)
