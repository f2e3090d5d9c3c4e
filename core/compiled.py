"""numba kernels with an on-disk cache that only this user can write: the EKF's inner loops, the release
model's inner solve and the marker centroid are compiled once (at install, `make`), then loaded by every
process that needs them."""

from __future__ import annotations

from numba import config as numba_config
from numba import njit

from core.private_folder import private_temp_folder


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
        folder = private_temp_folder("anklecam-numba")
        if folder is not None:
            numba_config.CACHE_DIR = folder
            try:
                return njit(cache=True, **options)(fn)
            except RuntimeError:
                numba_config.CACHE_DIR = ""
    return njit(**options)(fn)
