"""A folder of this user's own in the temporary folder, for a library's cache where its usual place cannot be
written (a read-only install, an unwritable HOME). Standard library only: the command line uses it at start-up."""

from __future__ import annotations

import os
import stat
import tempfile


def private_temp_folder(name: str) -> str | None:
    """TMP/<name>-<uid>, made with mode 0700, and refused (None) when it is a link, someone else's or writable
    by others (a cache may hold code, so nobody else's may be loaded)."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = os.path.join(tempfile.gettempdir(), f"{name}-{uid}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        info = os.lstat(path)
    except OSError:
        return None
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode) or \
            (hasattr(os, "getuid") and info.st_uid != uid) or info.st_mode & 0o022:
        return None
    return path if os.access(path, os.W_OK) else None
