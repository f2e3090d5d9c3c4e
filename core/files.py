"""Small file-system helpers with our error messages: files read as a vault reads them (no link followed, only
regular files opened, so a FIFO never hangs us), files written through an exclusively created temporary in the
target folder and a rename (a link at any name is never written through, a failed write leaves nothing), and a
full disk named as a full disk."""

from __future__ import annotations

import errno
import os
import sqlite3
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from core.errors import DiskFullError, InputError

try:
    import resource
except ImportError:  # Windows: no file-size limits
    resource = None


def ensure_dir(path: str | Path) -> Path:
    """Create a folder (and its parents) or raise InputError saying why it cannot be."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if is_disk_full(exc, out.parent):
            raise disk_full_error(out.parent, f"the folder {out}") from exc
        raise InputError(f"cannot create the folder {out}: {exc.strerror or exc}") from exc
    return out


MAX_TEXT_FILE_BYTES = 64 * 1024 * 1024  # a calibration, rig, record or table of any real trial is far smaller

# ---- full disks --------------------------------------------------------------------------------------------

NO_ROOM_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
NEARLY_FULL_BYTES = 16 * 1024 * 1024  # an I/O error with less free than this is the full disk, not damage


def _free_bytes(folder: Path) -> int | None:
    for candidate in (Path(folder), *Path(folder).parents):
        try:
            vfs = os.statvfs(candidate)
        except (OSError, AttributeError):  # not there (yet), or no statvfs (Windows)
            continue
        return vfs.f_bavail * vfs.f_frsize
    return None


def _file_size_limited() -> bool:
    """Whether this process runs under a file-size limit (`ulimit -f`), which a write meets as a full disk."""
    if resource is None:
        return False
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    except (OSError, ValueError):
        return False
    return soft != resource.RLIM_INFINITY


def is_disk_full(exc: BaseException, folder: str | Path) -> bool:
    """Whether `exc` (or what caused it) is a write that found no room: ENOSPC, a quota, the file-size limit,
    SQLite's SQLITE_FULL, or an I/O error on a disk with (nearly) nothing free."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in NO_ROOM_ERRNOS:
            return True
        if isinstance(exc, OSError) and exc.errno == errno.EIO:
            free = _free_bytes(Path(folder))
            return free is not None and free < NEARLY_FULL_BYTES
        if isinstance(exc, sqlite3.Error):
            code = getattr(exc, "sqlite_errorcode", None)
            if code == sqlite3.SQLITE_FULL:
                return True
            if code is not None and code & 0xFF == sqlite3.SQLITE_IOERR:
                free = _free_bytes(Path(folder))
                return (free is not None and free < NEARLY_FULL_BYTES) or _file_size_limited()
        exc = exc.__cause__ or exc.__context__
    return False


def disk_full_error(folder: str | Path, what: str) -> DiskFullError:
    free = _free_bytes(Path(folder))
    room = f" ({free / 1e6:.1f} MB free)" if free is not None else ""
    limit = " or the file-size limit (ulimit -f) this command runs under" if _file_size_limited() else ""
    return DiskFullError(f"the disk holding {folder} is full{room}{limit}: {what} could not be written. Nothing "
                         "is damaged and nothing half-written was kept, so do not restore a backup: free some "
                         "space on that disk (or write elsewhere) and run the command again")


# ---- reading -----------------------------------------------------------------------------------------------

def open_regular_file(path: str | Path, what: str, *, follow_links: bool = True) -> BinaryIO:
    """`path` opened for reading in binary, refusing by name what is not a regular file: missing, a folder, a
    FIFO or a device (opened without blocking, so a FIFO with no writer never hangs us), and, unless
    follow_links, a symbolic link (a study's files are never links). Raises InputError."""
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    if not follow_links:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    if not follow_links and path.is_symlink():  # where O_NOFOLLOW is missing (Windows) and for a clear message
        raise InputError(f"{what} {path} is a symbolic link; a study's files are never links: put the file itself "
                         "there (nothing was read through the link)")
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist; check the path") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"{what} {path} is a symbolic link; a study's files are never links: put the file "
                             "itself there (nothing was read through the link)") from None
        if exc.errno == errno.EISDIR or path.is_dir():  # (Windows opens no folder: EACCES)
            raise InputError(f"{what} {path} is a folder, not a file") from None
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise InputError(f"{what} {path} is a folder, not a file")
        if not stat.S_ISREG(mode):
            kind = "a pipe (FIFO)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
            raise InputError(f"{what} {path} is {kind}, not a regular file; nothing was read from it: put the "
                             "file itself there")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes_file(path: str | Path, what: str, *, max_bytes: int = MAX_TEXT_FILE_BYTES,
                    follow_links: bool = True) -> bytes:
    """The bytes of a regular file (open_regular_file), refusing one larger than max_bytes. Raises InputError."""
    with open_regular_file(path, what, follow_links=follow_links) as fh:
        size = os.fstat(fh.fileno()).st_size
        if size > max_bytes:
            raise InputError(f"{what} {path} is {size / 1e6:.0f} MB, more than the {max_bytes / 1e6:.0f} MB such a "
                             "file can be; check that it is the right file")
        try:
            data = fh.read(max_bytes + 1)
        except OSError as exc:
            raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    if len(data) > max_bytes:  # it grew while we read it
        raise InputError(f"{what} {path} is more than the {max_bytes / 1e6:.0f} MB such a file can be")
    return data


def read_text_file(path: str | Path, what: str, *, max_bytes: int = MAX_TEXT_FILE_BYTES,
                   follow_links: bool = True) -> str:
    """The text of a UTF-8 file (a BOM is allowed), or InputError naming `what` and the problem: missing, a
    folder, a FIFO or device, a link (unless follow_links), larger than max_bytes, not text."""
    data = read_bytes_file(path, what, max_bytes=max_bytes, follow_links=follow_links)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path} is not a text file ({exc.reason})") from exc


def check_regular_file(path: str | Path, what: str, *, follow_links: bool = False) -> bool:
    """For a file that may be absent (a study's, by default): False when there is nothing at `path`, True when
    it is a regular file; InputError when it is a link (unless follow_links; a link to nothing always), a FIFO,
    a device or a folder. Nothing is opened."""
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
        if follow_links and stat.S_ISLNK(mode):
            mode = os.stat(path).st_mode
    except FileNotFoundError:
        if os.path.lexists(path):
            raise InputError(f"{what} {path} is a symbolic link to nothing; put the file itself there") from None
        return False
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    if stat.S_ISLNK(mode):
        raise InputError(f"{what} {path} is a symbolic link; a study's files are never links: put the file itself "
                         "there (nothing was read through the link)")
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a pipe (FIFO)" if stat.S_ISFIFO(mode) else
                "a socket" if stat.S_ISSOCK(mode) else "a device")
        raise InputError(f"{what} {path} is {kind}, not a regular file; nothing was read from it: put the file "
                         "itself there")
    return True


# ---- writing -----------------------------------------------------------------------------------------------

TEMPORARY_SUFFIX = ".part"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_write(path: str | Path, what: str):
    """Write `path` whole or not at all: yields a binary file object on a temporary created exclusively in the
    target folder (a random name, O_CREAT | O_EXCL, so no link there is ever written through), synced and then
    renamed over `path` (a link at `path` itself is replaced, never followed). Whatever fails, the temporary
    is removed. A full disk raises DiskFullError, other failures InputError, both naming `what`."""
    path = Path(path)
    folder = path.parent
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX, dir=folder)
    except OSError as exc:
        if is_disk_full(exc, folder):
            raise disk_full_error(folder, what) from exc
        raise InputError(f"cannot write {what} {path}: {exc.strerror or exc}") from exc
    tmp = Path(tmp_name)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())  # as a plain open() would make it, not mkstemp's 0600
        with os.fdopen(fd, "wb") as fh:
            fd = None
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if fd is not None:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        if isinstance(exc, InputError) or not isinstance(exc, Exception):
            raise
        if is_disk_full(exc, folder):
            raise disk_full_error(folder, what) from exc
        if isinstance(exc, OSError):
            raise InputError(f"cannot write {what} {path}: {exc.strerror or exc}") from exc
        raise


def write_text_atomic(path: str | Path, text: str, what: str, *, encoding: str = "utf-8") -> Path:
    """`text` written to `path` whole or not at all (atomic_write)."""
    with atomic_write(path, what) as fh:
        fh.write(text.encode(encoding))
    return Path(path)
