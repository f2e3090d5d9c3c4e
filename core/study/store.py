"""A study is a folder: an SQLite database (subjects, calibrations, trials, results) and one folder per trial
with the raw recording (both videos, their timestamps), so any trial can be re-analysed later.

    STUDY/study.sqlite            WAL mode; schema version in meta; migrations applied on open
    STUDY/study.lock              held while the study is open: a second app instance is refused
    STUDY/calibrations/cal-0001.json
    STUDY/trials/<subject>/trial-001/cam0.avi, cam0.avi.timestamps.csv, cam1.avi, ..., result/

A trial row is written before its first frame (state 'recording'); one still 'recording' when the study is
next opened was cut off (a crash or power loss) and becomes 'interrupted', its frames kept and analysable.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import re
import sqlite3
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

from core.geometry.calibration_io import Calibration, load_calibration_json, save_calibration, utc_now
from core.errors import InputError, SessionError
from core.files import disk_full_error, is_disk_full
from core.jsonutil import jsonable, parse_json
from core.analysis.terms import MASS_RANGE_KG
from core.study.session import STORED_STATES, State
from core.study.records import FiledTrial, PastResult, filed_result, holds as _holds, interval

DB_NAME = "study.sqlite"
LOCK_NAME = "study.lock"
SCHEMA_VERSION = 3
HEIGHT_RANGE_M = (0.8, 2.3)
SUBJECT_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\- ]{0,39}$")
TRIAL_STATES = tuple(s.value for s in STORED_STATES)  # the trial state machine's own (core.study.session)
# the reason of an imported trial until its result is filed: one still saying so when the study is next opened
# was stopped half-way (killed, a full disk) and is no recording; it is taken out again
IMPORT_INCOMPLETE = "import incomplete: the videos were being copied into the study or analysed"

MIGRATIONS = {
    1: """
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    CREATE TABLE subjects (
        id TEXT PRIMARY KEY, mass_kg REAL NOT NULL, height_m REAL NOT NULL, notes TEXT NOT NULL DEFAULT '',
        created_utc TEXT NOT NULL);
    CREATE TABLE calibrations (
        id INTEGER PRIMARY KEY, created_utc TEXT NOT NULL, source TEXT NOT NULL, loo_mean_mm REAL,
        path TEXT NOT NULL);
    CREATE TABLE trials (
        id INTEGER PRIMARY KEY, subject_id TEXT NOT NULL REFERENCES subjects(id), number INTEGER NOT NULL,
        state TEXT NOT NULL, folder TEXT NOT NULL, calibration_id INTEGER REFERENCES calibrations(id),
        started_utc TEXT NOT NULL, frames INTEGER NOT NULL DEFAULT 0, drops TEXT NOT NULL DEFAULT '[]',
        simulated INTEGER NOT NULL DEFAULT 0, accepted INTEGER, note TEXT NOT NULL DEFAULT '',
        reason TEXT NOT NULL DEFAULT '', UNIQUE (subject_id, number));
    CREATE TABLE results (
        id INTEGER PRIMARY KEY, trial_id INTEGER NOT NULL REFERENCES trials(id), created_utc TEXT NOT NULL,
        calibration_id INTEGER REFERENCES calibrations(id), method TEXT NOT NULL, current INTEGER NOT NULL,
        k REAL, k_se REAL, k_s REAL, k_s_se REAL, b REAL, b_se REAL, h_m REAL, zeta REAL, omega_n REAL,
        k_freq REAL, k_over_mgh REAL, t_recoil_s REAL, frames INTEGER, frames_missing INTEGER,
        error TEXT, summary TEXT NOT NULL);
    """,
    # one state machine: the study's trial states are the session's (recorded -> analysing, analysed -> done)
    2: """
    UPDATE trials SET state='analysing' WHERE state='recorded';
    UPDATE trials SET state='done' WHERE state='analysed';
    INSERT OR REPLACE INTO meta (key, value) VALUES ('format', 'anklecam-study');
    """,
    # the subject's pooled estimate, fitted when a trial is accepted, rejected or analysed again and kept here,
    # keyed by the results it used and the code that fitted it (core.study.subject_stats.pooled_key)
    3: """
    CREATE TABLE IF NOT EXISTS pooled_cache (
        subject_id TEXT PRIMARY KEY REFERENCES subjects(id), key TEXT NOT NULL, estimate TEXT, note TEXT NOT NULL,
        created_utc TEXT NOT NULL);
    """,
}
READABLE_SCHEMAS = (2, 3)  # read-only: schema 2 is 3 without the pooled cache (its pooled estimate is fitted)


# What each column read back must hold (SQLite stores whatever it is given, so an edited or damaged row can hold
# bytes where a name belongs, text where a number does): (kind, may be NULL)
_SUBJECT_COLUMNS = {"id": ("text", False), "mass_kg": ("number", False), "height_m": ("number", False),
                    "notes": ("text", False)}
_TRIAL_COLUMNS = {"subject_id": ("text", False), "number": ("whole", False), "state": ("text", False),
                  "folder": ("text", False), "calibration_id": ("whole", True), "started_utc": ("text", False),
                  "frames": ("whole", False), "drops": ("text", False), "simulated": ("whole", False),
                  "accepted": ("whole", True), "note": ("text", False), "reason": ("text", False)}
_RESULT_COLUMNS = {**{c: ("number", True) for c in ("k", "k_se", "k_s", "k_s_se", "b", "b_se", "h_m", "zeta",
                                                      "omega_n", "k_freq", "k_over_mgh", "t_recoil_s")},
                   "frames_missing": ("whole", True), "result_frames": ("whole", True), "error": ("text", True),
                   "method": ("text", True),
                   "result_cal": ("whole", True), "result_summary": ("text", True)}
_KIND_TEXT = {"text": "text", "number": "a finite number", "whole": "a whole number"}


def _checked_row(row, columns: dict, what: str) -> dict:
    """The row as a dict, each column of `columns` holding its kind; else InputError naming the first that does
    not (the database was edited or damaged)."""
    out = dict(row)
    for column, (kind, nullable) in columns.items():
        value = out.get(column)
        if value is None and nullable:
            continue
        if not _holds(value, kind):
            shown = repr(value)
            raise InputError(f"{what}'s stored {column} reads {shown[:40]}{'...' if len(shown) > 40 else ''}, not "
                             f"{_KIND_TEXT[kind]}: the database was edited or damaged; restore it from a backup")
    return out


def _summary(text, what: str) -> dict:
    """A result's stored JSON summary as a dict (empty when there is none)."""
    if text is None:
        return {}
    summary = None
    if isinstance(text, str):  # not bytes or a number where JSON text belongs
        try:
            summary = parse_json(text, what)
        except InputError:
            pass
    if not isinstance(summary, dict):
        raise InputError(f"{what} is not a stored result summary: the database was edited or damaged; restore it "
                         "from a backup")
    return summary


@dataclass(frozen=True)
class TrialCounts:
    """A subject's trials: recorded (every state) and accepted at review."""

    trials: int
    accepted: int


@dataclass(frozen=True)
class Subject:
    id: str
    mass_kg: float
    height_m: float
    notes: str = ""


def _drops(text) -> list:
    """A trial's stored drop counts, refusing what a damaged row holds instead."""
    try:
        drops = json.loads(text)
    except (TypeError, ValueError):
        drops = None
    if not (isinstance(drops, list) and all(isinstance(d, int) and d >= 0 for d in drops)):
        raise InputError(f"a trial's stored drop counts read {text!r}: the database is damaged; restore it from a "
                         "backup")
    return drops


# names Windows keeps for devices, with any extension: a folder so named cannot be made or opened there
WINDOWS_RESERVED = frozenset(["CON", "PRN", "AUX", "NUL", *(f"{d}{n}" for d in ("COM", "LPT") for n in "123456789")])


def subject_id_problem(subject_id) -> str:
    """What is wrong with a new subject ID as a folder name on any disk ('' when nothing): the characters
    (fullmatch: no trailing newline), a trailing dot or space (Windows drops them), a device name of Windows."""
    rule = ("1-40 letters, digits, space, '_', '-' or '.', starting with a letter or digit (use a pseudonymous "
            "code such as S01, not a name)")
    if not isinstance(subject_id, str) or not SUBJECT_ID_RE.fullmatch(subject_id):
        foreign = [ch for ch in subject_id or "" if not SUBJECT_ID_RE.fullmatch("A" + ch)] \
            if isinstance(subject_id, str) else []
        return (f"it holds {foreign[0]!r}, which an ID may not; " if foreign else "") + rule
    if subject_id.endswith((".", " ")):
        return "it ends with a dot or a space, which Windows drops from a folder name: leave them out"
    if subject_id.split(".")[0].rstrip(" ").upper() in WINDOWS_RESERVED:
        return (f"{subject_id.split('.')[0]} is a device name on Windows (CON, PRN, AUX, NUL, COM1-9, LPT1-9), "
                "which no folder may have: choose another ID")
    return ""


def validate_subject(subject_id: str, mass_kg: float, height_m: float) -> None:
    problem = subject_id_problem(subject_id)
    if problem:
        shown = repr(subject_id) if isinstance(subject_id, str) else "given"
        raise InputError(f"subject ID {shown[:60]}: {problem}")
    lo, hi = MASS_RANGE_KG
    if not (isinstance(mass_kg, (int, float)) and lo <= float(mass_kg) <= hi):
        raise InputError(f"mass {mass_kg} kg is outside {lo:g}-{hi:g} kg; enter the subject's mass in kg")
    lo, hi = HEIGHT_RANGE_M
    if not (isinstance(height_m, (int, float)) and lo <= float(height_m) <= hi):
        raise InputError(f"height {height_m} m is outside {lo:g}-{hi:g} m; enter the subject's height in metres")


def _not_writable(folder: Path, what: str) -> InputError:
    return InputError(f"{what}: the study folder {folder} is read-only for you (its permissions, or a read-only "
                      "disk). Nothing is damaged, so do not restore a backup: give your user write access to the "
                      "folder, or copy the study to a writable disk; a report can be made from it as it is "
                      "(anklecam report reads without writing)")


_HELD_LOCKS: "weakref.WeakSet[_Lock]" = weakref.WeakSet()


def _drop_inherited_locks() -> None:
    """In a child just forked (a pool worker, a helper process): close its copy of every study lock, so that the
    lock is held by the process that took it alone, and a parent killed with -9 leaves no lock behind however
    long its children live on."""
    for lock in list(_HELD_LOCKS):
        lock.forget()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_drop_inherited_locks)


def _processes_holding(path: Path) -> list[int]:
    """The processes (of this user, where /proc tells) that have `path` open: who holds a lock. [] elsewhere."""
    try:
        target = os.stat(path)
        pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return []
    holders = []
    for pid in pids:
        if pid == os.getpid():
            continue
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:  # gone, or not ours
            continue
        for fd in fds:
            try:
                st = os.stat(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if (st.st_ino, st.st_dev) == (target.st_ino, target.st_dev):
                holders.append(pid)
                break
    return holders


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's: it exists
        return True
    return True


class _Lock:
    """An exclusive lock on the study folder for this process's lifetime with it open. Held by this process
    only: a forked child closes its copy at once (_drop_inherited_locks)."""

    def __init__(self, path: Path):
        self.path = path
        self._fd = None

    def acquire(self) -> None:
        if self.path.is_symlink():
            raise InputError(f"the study lock {self.path} is a symbolic link; a study's files are never links: "
                             "remove the link (AnkleCam makes a new lock)")
        try:  # O_NOFOLLOW: a link put there between the check and the open is refused too
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                raise _not_writable(self.path.parent, f"cannot make the study lock {self.path} "
                                                      f"({exc.strerror})") from exc
            if is_disk_full(exc, self.path.parent):
                raise disk_full_error(self.path.parent, "the study lock") from exc
            raise InputError(f"cannot open the study lock {self.path}: {exc.strerror or exc}") from exc
        try:
            if os.name == "nt":
                import msvcrt
                msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            else:
                import fcntl
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = self._recorded_holder(fd)
            os.close(fd)
            raise self._held_error(holder) from None
        self._fd = fd
        _HELD_LOCKS.add(self)
        try:  # who holds it, for the message a second opener gets (the lock itself is the flock)
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, f"pid {os.getpid()}\n".encode())
        except OSError:  # a full disk: the lock holds all the same
            pass

    @staticmethod
    def _recorded_holder(fd: int) -> int | None:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            text = os.read(fd, 64).decode("ascii", "replace")
        except OSError:  # (Windows: the holder's locked byte cannot be read)
            return None
        match = re.fullmatch(r"pid (\d{1,9})\n?", text)
        return int(match.group(1)) if match else None

    def _held_error(self, holder: int | None) -> SessionError:
        folder = self.path.parent
        if holder is None or _alive(holder):
            which = f" (process {holder})" if holder is not None else ""
            return SessionError(f"the study {folder} is open in another AnkleCam window or process{which}; close it "
                                "there first")
        others = _processes_holding(self.path)
        who = (f"processes {', '.join(map(str, others))}" if len(others) > 1 else
               f"process {others[0]}" if others else "another process")
        return SessionError(f"the study {folder} was opened by AnkleCam process {holder}, which is gone (it was "
                            f"killed or crashed), and its lock is still held by {who} it left behind; nothing "
                            f"of the study is damaged: end {'them' if len(others) > 1 else 'it'}"
                            + (f" (kill {' '.join(map(str, others))})" if others else "")
                            + " and open the study again")

    def release(self) -> None:
        if self._fd is not None:
            _HELD_LOCKS.discard(self)
            os.close(self._fd)
            self._fd = None

    def forget(self) -> None:
        """In a forked child: close the inherited copy (the parent's lock stays held, by the parent)."""
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None


class _StudyConnection(sqlite3.Connection):
    """The study's database connection: a write that finds the disk full says so (DiskFullError), instead of
    SQLite's "disk I/O error", which reads as damage."""

    folder: Path = Path(".")

    def execute(self, sql, parameters=()):
        try:
            return super().execute(sql, parameters)
        except sqlite3.Error as exc:
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the study's database") from exc
            raise


def _connect(path, folder: Path, **kwargs) -> _StudyConnection:
    db = sqlite3.connect(path, factory=_StudyConnection, **kwargs)
    db.folder = folder
    db.row_factory = sqlite3.Row
    return db


_NEW_DATABASE_PREFIX = f".{DB_NAME}."
_NEW_DATABASE_SUFFIX = ".new"


def _never_held_data(folder: Path, db_path: Path) -> bool:
    """Whether the study database is a leftover of a creation that was stopped (by an older AnkleCam, which
    created it in place): empty, or an SQLite file without a single table, with no write-ahead log holding
    anything and no trial or calibration in the folder. Such a file never held data."""
    wal = db_path.with_name(db_path.name + "-wal")
    try:
        if wal.exists() and wal.stat().st_size > 0:
            return False
        if any(any((folder / sub).iterdir()) for sub in ("trials", "calibrations") if (folder / sub).is_dir()):
            return False
        if db_path.stat().st_size == 0:
            return True
    except OSError:
        return False
    try:
        uri = "file:" + db_path.resolve().as_posix().replace("?", "%3f").replace("#", "%23") + "?mode=ro"
        db = sqlite3.connect(uri, uri=True)
        try:
            return db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0] == 0
        finally:
            db.close()
    except sqlite3.Error:
        return False


class Study:
    """An open study. Use as a context manager, or call close()."""

    def __init__(self, folder: str | Path, *, create: bool = True, read_only: bool = False):
        """read_only: only read (reports): no lock, no migration, no recovery, and a study on a read-only
        disk or folder (an archive) opens too; its trials are read once, so a report is one snapshot of them
        (each of its parts read them again: a fifth of a printed report's wait)."""
        self.folder = Path(folder)
        self.read_only = read_only
        self._trials_read: dict = {}  # read_only: subject (or None) -> the trials as read
        create = create and not read_only
        if not self.folder.exists():
            if not create:
                raise InputError(f"study folder {self.folder} does not exist")
            try:  # exist_ok: a second command creating the same study meanwhile
                self.folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                if is_disk_full(exc, self.folder.parent):
                    raise disk_full_error(self.folder.parent, f"the study folder {self.folder}") from exc
                raise InputError(f"cannot create the study folder {self.folder}: {exc.strerror or exc}") from exc
        elif not self.folder.is_dir():
            raise InputError(f"{self.folder} is a file, not a study folder")
        db_path = self.folder / DB_NAME
        if db_path.is_symlink():
            raise InputError(f"{db_path} is a symbolic link; a study's files are never links: put the database "
                             "itself in the study folder")
        new = not db_path.exists()
        if not create and new:
            raise InputError(f"{self.folder} is not an AnkleCam study (no {DB_NAME})")
        if read_only:
            self._refuse_empty(db_path)
            self._lock = None
            self._open_read_only(db_path)
            return
        if not new and not os.access(db_path, os.R_OK | os.W_OK):
            raise _not_writable(self.folder, f"the database {db_path} cannot be written")
        self._lock = _Lock(self.folder / LOCK_NAME)
        self._lock.acquire()
        try:  # under the lock: what the folder holds now, not before another command finished creating it
            new = not db_path.exists()
            if not new and create and _never_held_data(self.folder, db_path):
                new = True  # a creation stopped half-way by an older AnkleCam: built again, nothing is lost
            if not new:
                self._refuse_empty(db_path)
            elif not create:
                raise InputError(f"{self.folder} is not an AnkleCam study (no {DB_NAME})")
            else:
                self._create_database(db_path)
        except BaseException:
            self._lock.release()
            raise
        self.db = None
        try:
            self.db = _connect(db_path, self.folder, timeout=5.0, isolation_level=None)
            if self._version() == 0:
                raise InputError(f"{db_path} is an SQLite database but not an AnkleCam study (it has no study "
                                 "schema); it was left as it is. Open the right folder, or choose a new one")
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA foreign_keys=ON")
            self._migrate()
            self.recovered = self._recover_interrupted()
        except InputError:
            self.close()
            raise
        except sqlite3.DatabaseError as exc:
            self.close()
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the study's database") from exc
            if isinstance(exc, sqlite3.OperationalError) and ("readonly" in str(exc) or "unable to open" in str(exc)):
                raise _not_writable(self.folder, f"the database {db_path} cannot be written ({exc})") from exc
            raise InputError(f"{db_path} is not a readable study database ({exc}); restore it from a backup or "
                             "start a new study folder") from exc

    def _refuse_empty(self, db_path: Path) -> None:
        if db_path.stat().st_size == 0 and _never_held_data(self.folder, db_path):
            raise InputError(f"{db_path} is empty (0 bytes) and nothing else is in the study folder: a command was "
                             "stopped while it created the study, and no data were ever in it. Nothing is lost: "
                             "open the study once to write in it (AnkleCam builds it again), or choose another "
                             "folder")
        if db_path.stat().st_size == 0:
            raise InputError(f"{db_path} is empty (0 bytes): it holds no study. Restore it from a backup; to start a "
                             "new study, choose a new folder")

    def _create_database(self, db_path: Path) -> None:
        """A new study database, built whole under a temporary name in the folder and then renamed into place:
        a command stopped while it creates the study leaves no half-made database (only a temporary, removed
        by the next one)."""
        for stale in self.folder.glob(f"{_NEW_DATABASE_PREFIX}*{_NEW_DATABASE_SUFFIX}*"):
            stale.unlink(missing_ok=True)  # left by a creation that was stopped (we hold the lock)
        for side in ("-wal", "-shm", "-journal"):  # of an empty leftover that never held data
            db_path.with_name(db_path.name + side).unlink(missing_ok=True)
        try:
            fd, name = tempfile.mkstemp(prefix=_NEW_DATABASE_PREFIX, suffix=_NEW_DATABASE_SUFFIX, dir=self.folder)
            os.close(fd)
        except OSError as exc:
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the new study's database") from exc
            raise InputError(f"cannot create the study database in {self.folder}: {exc.strerror or exc}") from exc
        tmp = Path(name)
        try:
            self.db = _connect(tmp, self.folder, isolation_level=None)
            try:
                self._migrate()
            finally:
                self.db.close()
                self.db = None
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, db_path)
        except sqlite3.Error as exc:
            tmp.unlink(missing_ok=True)
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the new study's database") from exc
            raise InputError(f"cannot create the study database in {self.folder}: {exc}") from exc
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the new study's database") from exc
            raise InputError(f"cannot create the study database in {self.folder}: {exc.strerror or exc}") from exc
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def _open_read_only(self, db_path: Path) -> None:
        if not os.access(db_path, os.R_OK):
            raise InputError(f"the study database {db_path} cannot be read (permission denied); ask for read "
                             "access to the study folder")
        uri = "file:" + db_path.resolve().as_posix().replace("?", "%3f").replace("#", "%23")
        self.db = None
        try:  # immutable: on a read-only disk the WAL's shared-memory file cannot be made, and nothing writes
            mode = "?mode=ro" if os.access(self.folder, os.W_OK) else "?mode=ro&immutable=1"
            self.db = _connect(uri + mode, self.folder, uri=True, timeout=5.0)
            version = self._version()
            if version == 0:
                raise InputError(f"{db_path} is an SQLite database but not an AnkleCam study (it has no study "
                                 "schema); it was left as it is. Open the right folder")
            if version not in READABLE_SCHEMAS:
                raise InputError(f"the study is in schema {version} and this AnkleCam reads schema "
                                 f"{SCHEMA_VERSION}; open it once where it can be written (the app upgrades it), or "
                                 "use the AnkleCam that wrote it")
        except sqlite3.DatabaseError as exc:
            if self.db is not None:
                self.db.close()
            if is_disk_full(exc, self.folder):
                raise disk_full_error(self.folder, "the study's shared-memory index (which even reading needs)") \
                    from exc
            raise InputError(f"{db_path} is not a readable study database ({exc}); restore it from a backup "
                             "(copy it from the archive again)") from exc
        except InputError:
            self.db.close()
            raise
        self.recovered = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if getattr(self, "db", None) is not None:
            self.db.close()
            self.db = None
        if self._lock is not None:
            self._lock.release()

    # ---- schema ------------------------------------------------------------------------------------------
    def _rollback(self) -> None:
        """Undo the transaction in hand, if SQLite has not already (it rolls back by itself on a full disk, and a
        second ROLLBACK would hide why)."""
        if self.db.in_transaction:
            self.db.execute("ROLLBACK")

    def _version(self) -> int:
        has_meta = self.db.execute("SELECT name FROM sqlite_master WHERE type='table' AND name='meta'").fetchone()
        if not has_meta:
            return 0
        row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            return 0
        value = row["value"]
        if not (isinstance(value, (str, int)) and not isinstance(value, bool) and str(value).isascii()
                and str(value).isdigit() and 0 < int(value) < 10_000):
            raise InputError(f"the study's schema version reads {str(value)[:40]!r}, not a number: the database is "
                             "damaged; restore it from a backup")
        return int(value)

    def _migrate(self) -> None:
        version = self._version()
        if version > SCHEMA_VERSION:
            raise InputError(f"the study was written by a newer AnkleCam (schema {version}, this one knows "
                             f"{SCHEMA_VERSION}); update AnkleCam")
        for v in range(version + 1, SCHEMA_VERSION + 1):
            self.db.execute("BEGIN IMMEDIATE")
            try:
                for statement in MIGRATIONS[v].split(";"):
                    if statement.strip():
                        self.db.execute(statement)
                self.db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('schema_version', ?)", (str(v),))
                self.db.execute("COMMIT")
            except sqlite3.DatabaseError:
                self._rollback()
                raise

    def _recover_interrupted(self) -> list[int]:
        self._remove_incomplete_imports()
        rows = self.db.execute("SELECT id FROM trials WHERE state='recording'").fetchall()
        ids = [r["id"] for r in rows]
        if ids:
            self.db.execute("UPDATE trials SET state='interrupted', reason='the recording was cut off (the app "
                            "or the computer stopped); its frames were kept' WHERE state='recording'")
        # an analysis cut off by the same stop: the recording is whole and can be analysed again
        self.db.execute("UPDATE trials SET state='failed', reason='the analysis was cut off (the app or the "
                        "computer stopped); the recording is complete: analyse it again' WHERE state='analysing' "
                        "AND id NOT IN (SELECT trial_id FROM results WHERE current = 1)")
        return ids

    def _remove_incomplete_imports(self) -> None:
        """Imports stopped before their result was filed: a partial copy is not a recording (the videos it came
        from are where they were), so row, results and copies go."""
        rows = self.db.execute("SELECT id FROM trials WHERE reason=? AND state IN ('recording', 'analysing')",
                               (IMPORT_INCOMPLETE,)).fetchall()
        for row in rows:
            try:
                self.discard_import(int(row["id"]))
            except InputError:  # a damaged row: left for the listing to name
                continue

    # ---- paths -------------------------------------------------------------------------------------------
    def inside(self, relative: str, what: str) -> Path:
        """A path read from the database, checked: relative, inside the study folder, and reached through no
        symbolic link. Raises InputError naming it otherwise (the database was edited or damaged)."""
        rel = Path(str(relative))
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise InputError(f"the study's {what} path {str(relative)!r} leads outside the study {self.folder}; "
                             "the database was edited or damaged: restore it from a backup")
        path = self.folder
        for part in rel.parts:
            path = path / part
            if path.is_symlink():
                raise InputError(f"the study's {what} {path} is a symbolic link; a study's files are never links: "
                                 "replace the link by the folder or file itself")
        return path

    def _checked_subject(self, subject_id) -> str:
        if not isinstance(subject_id, str) or not SUBJECT_ID_RE.fullmatch(subject_id):
            raise InputError(f"the study holds a subject ID {subject_id!r} that is not a valid ID (it could lead "
                             "outside the study); the database was edited or damaged: restore it from a backup")
        return subject_id

    # ---- subjects ----------------------------------------------------------------------------------------
    def add_subject(self, subject_id: str, mass_kg: float, height_m: float, notes: str = "") -> Subject:
        validate_subject(subject_id, mass_kg, height_m)
        # on a case-insensitive disk (Windows, macOS) S01 and s01 would share one trial folder
        same = self.db.execute("SELECT id FROM subjects WHERE lower(id) = lower(?)", (subject_id,)).fetchone()
        if same is not None and same["id"] != subject_id:
            raise InputError(f"subject {subject_id!r} differs from the study's subject {same['id']!r} only in "
                             "upper and lower case, and their folders would be one on many disks; use "
                             f"{same['id']!r}, or choose another ID")
        try:
            self.db.execute("INSERT INTO subjects (id, mass_kg, height_m, notes, created_utc) VALUES (?,?,?,?,?)",
                            (subject_id, float(mass_kg), float(height_m), notes or "", utc_now()))
        except sqlite3.IntegrityError:
            raise InputError(f"subject {subject_id!r} already exists in this study; choose another ID") from None
        return Subject(subject_id, float(mass_kg), float(height_m), notes or "")

    def update_subject(self, subject_id: str, mass_kg: float, height_m: float, notes: str = "") -> Subject:
        validate_subject(subject_id, mass_kg, height_m)
        cur = self.db.execute("UPDATE subjects SET mass_kg=?, height_m=?, notes=? WHERE id=?",
                              (float(mass_kg), float(height_m), notes or "", subject_id))
        if cur.rowcount == 0:
            raise InputError(f"no subject {subject_id!r} in this study")
        return Subject(subject_id, float(mass_kg), float(height_m), notes or "")

    def subject(self, subject_id: str) -> Subject:
        row = self.db.execute("SELECT * FROM subjects WHERE id=?", (subject_id,)).fetchone()
        if row is None:
            raise InputError(f"no subject {subject_id!r} in the study {self.folder}")
        return self._subject_from(row)

    def subjects(self) -> list[Subject]:
        return [self._subject_from(r) for r in self.db.execute("SELECT * FROM subjects ORDER BY id")]

    def trial_counts(self) -> dict[str, TrialCounts]:
        """{subject ID: its trials recorded and accepted}, for every subject (0 and 0 for one without trials)."""
        rows = self.db.execute("SELECT s.id, COUNT(t.id), COALESCE(SUM(t.accepted = 1), 0) FROM subjects s "
                               "LEFT JOIN trials t ON t.subject_id = s.id GROUP BY s.id ORDER BY s.id")
        return {self._checked_subject(sid): TrialCounts(trials=int(n), accepted=int(a)) for sid, n, a in rows}

    def _subject_from(self, row) -> Subject:
        self._checked_subject(row["id"])
        r = _checked_row(row, _SUBJECT_COLUMNS, f"subject {row['id']}")
        return Subject(r["id"], float(r["mass_kg"]), float(r["height_m"]), r["notes"])

    # ---- calibrations ------------------------------------------------------------------------------------
    def add_calibration(self, cal: Calibration) -> int:
        folder = self.inside("calibrations", "calibrations folder")
        folder.mkdir(exist_ok=True)
        self.db.execute("BEGIN IMMEDIATE")
        try:
            cur = self.db.execute("INSERT INTO calibrations (created_utc, source, loo_mean_mm, path) VALUES "
                                  "(?,?,?,'')", (cal.created_utc, cal.source, (cal.loo or {}).get("mean")))
            cal_id = int(cur.lastrowid)
            rel = f"calibrations/cal-{cal_id:04d}.json"
            save_calibration(cal, self.inside(rel, "calibration file"))
            self.db.execute("UPDATE calibrations SET path=? WHERE id=?", (rel, cal_id))
            self.db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise
        return cal_id

    def remove_unused_calibration(self, cal_id: int) -> None:
        """Take a calibration out again (row and file) if no trial or result refers to it: the one a refused
        import filed."""
        used = self.db.execute("SELECT (SELECT count(*) FROM trials WHERE calibration_id=?) + (SELECT count(*) "
                               "FROM results WHERE calibration_id=?)", (cal_id, cal_id)).fetchone()[0]
        row = self.db.execute("SELECT path FROM calibrations WHERE id=?", (cal_id,)).fetchone()
        if used or row is None:
            return
        self.db.execute("DELETE FROM calibrations WHERE id=?", (cal_id,))
        if row["path"]:
            try:
                self.inside(row["path"], f"calibration {cal_id}").unlink(missing_ok=True)
            except (InputError, OSError):  # a damaged path is never followed; the row is gone either way
                pass

    def calibration(self, cal_id: int) -> Calibration:
        return load_calibration_json(self.calibration_file(cal_id), follow_links=False)

    def calibration_file(self, cal_id: int) -> Path:
        """Where calibration cal_id's JSON is kept (checked to be inside the study)."""
        row = self.db.execute("SELECT path FROM calibrations WHERE id=?", (cal_id,)).fetchone()
        if row is None:
            raise InputError(f"no calibration {cal_id} in this study")
        return self.inside(row["path"], f"calibration {cal_id}")

    def calibration_loo_mm(self, cal_id: int | None) -> float | None:
        """The calibration's leave-one-out mean 3D error (mm) as filed, None when unknown."""
        if cal_id is None:
            return None
        row = self.db.execute("SELECT loo_mean_mm FROM calibrations WHERE id=?", (cal_id,)).fetchone()
        value = None if row is None else row["loo_mean_mm"]
        return float(value) if value is not None and _holds(value, "number") else None

    def latest_calibration(self) -> tuple[int, Calibration] | None:
        row = self.db.execute("SELECT id FROM calibrations ORDER BY id DESC LIMIT 1").fetchone()
        return (row["id"], self.calibration(row["id"])) if row else None

    # ---- trials ------------------------------------------------------------------------------------------
    def next_trial_number(self, subject_id: str) -> int:
        row = self.db.execute("SELECT MAX(number) AS n FROM trials WHERE subject_id=?", (subject_id,)).fetchone()
        if row["n"] is not None and not _holds(row["n"], "whole"):
            raise InputError(f"a trial of {subject_id} is stored with the number {str(row['n'])[:40]!r}: the "
                             "database was edited or damaged; restore it from a backup")
        return int(row["n"] or 0) + 1

    def new_trial(self, subject_id: str, *, calibration_id: int | None, simulated: bool = False,
                  importing: bool = False, days_later: int = 0) -> FiledTrial:
        """A new trial row and folder, state 'recording'. importing: videos recorded elsewhere are to be copied
        in; until its result is filed the trial says IMPORT_INCOMPLETE (and is removed if it never is).
        days_later: a simulated trial stamped that many days after now (the virtual lab's next session day);
        a real trial is always stamped now."""
        if days_later and not simulated:
            raise InputError("only a simulated trial can be stamped on another day than today")
        started = utc_now() if not days_later else (_dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
                                                    + _dt.timedelta(days=int(days_later))).isoformat()
        self.subject(subject_id)
        self._checked_subject(subject_id)
        number = self.next_trial_number(subject_id)
        try:
            parent = self.inside(f"trials/{subject_id}", "subject folder")
            parent.mkdir(parents=True, exist_ok=True)
            self.inside(f"trials/{subject_id}", "subject folder")  # not a link made meanwhile either
            while True:  # a folder left by a trial the database no longer lists (a restored backup) is kept
                rel = f"trials/{subject_id}/trial-{number:03d}"
                folder = self.folder / rel
                try:
                    folder.mkdir()
                    break
                except FileExistsError:
                    number += 1
        except OSError as exc:
            raise InputError(f"cannot create the trial folder in {self.folder / 'trials' / subject_id}: "
                             f"{exc.strerror or exc}") from exc
        try:
            cur = self.db.execute("INSERT INTO trials (subject_id, number, state, folder, calibration_id, "
                                  "started_utc, simulated, reason) VALUES (?,?,?,?,?,?,?,?)",
                                  (subject_id, number, "recording", rel, calibration_id, started, int(simulated),
                                   IMPORT_INCOMPLETE if importing else ""))
        except BaseException:
            folder.rmdir()  # empty still: no row, no folder
            raise
        return self.trial(int(cur.lastrowid))

    def trial(self, trial_id: int) -> FiledTrial:
        """The trial with its current result (None when it has none)."""
        rows = self._trial_rows("WHERE t.id=?", (trial_id,))
        if not rows:
            raise InputError(f"no trial {trial_id} in this study")
        return rows[0]

    def _trial_from(self, row, columns: dict = _TRIAL_COLUMNS) -> FiledTrial:
        """A trial row read back, checked: its columns' kinds, its subject ID, its state, its folder inside
        the study, its drop counts; and its current result's columns and summary when the row has them."""
        out = _checked_row(row, columns, f"trial {row['id']}")
        self._checked_subject(out["subject_id"])
        if out["state"] not in TRIAL_STATES:
            raise InputError(f"trial {row['id']} is stored in the state {out['state'][:40]!r}, which AnkleCam does not "
                             "have: the database was edited or damaged; restore it from a backup")
        if out["accepted"] not in (None, 0, 1):
            raise InputError(f"trial {row['id']} is stored as accepted = {out['accepted']!r}, neither yes nor no: "
                             "the database is damaged; restore it from a backup")
        path = str(self.inside(out["folder"], f"trial {row['id']} folder"))
        result = None
        if out.get("result_id") is not None:
            summary = _summary(out["result_summary"], f"trial {row['id']}'s result")
            result = filed_result({**out, "id": out["result_id"], "calibration_id": out["result_cal"],
                                   "frames": out["result_frames"]}, summary)
        return FiledTrial(id=out["id"], subject_id=out["subject_id"], number=out["number"], state=out["state"],
                          folder=out["folder"], path=path, calibration_id=out["calibration_id"],
                          started_utc=out["started_utc"], frames=out["frames"], drops=tuple(_drops(out["drops"])),
                          simulated=out["simulated"], accepted=out["accepted"], note=out["note"],
                          reason=out["reason"], result=result)

    def set_trial_state(self, trial_id: int, state: State | str, *, frames: int | None = None, drops=None,
                        reason: str | None = None) -> None:
        state = state.value if isinstance(state, State) else state
        if state not in TRIAL_STATES:
            raise InputError(f"unknown trial state {state!r}")
        sets, args = ["state=?"], [state]
        if frames is not None:
            sets.append("frames=?")
            args.append(int(frames))
        if drops is not None:
            sets.append("drops=?")
            args.append(json.dumps(list(drops)))
        if reason is not None:
            sets.append("reason=?")
            args.append(reason)
        self.db.execute(f"UPDATE trials SET {', '.join(sets)} WHERE id=?", (*args, trial_id))

    def discard_import(self, trial_id: int) -> None:
        """Undo the filing of a recording imported from elsewhere that could not be analysed: its row, results
        and the copies in its folder go (the videos it was copied from are untouched). Recordings made by the
        app are never discarded."""
        trial = self.trial(trial_id)
        if trial.reason != IMPORT_INCOMPLETE:
            raise SessionError(f"trial {trial.number} of {trial.subject_id} is not an import in progress; "
                               "a filed recording is never discarded")
        folder = Path(trial.path)
        self.db.execute("BEGIN IMMEDIATE")
        try:
            self.db.execute("DELETE FROM results WHERE trial_id=?", (trial_id,))
            self.db.execute("DELETE FROM trials WHERE id=?", (trial_id,))
            self.db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise
        import shutil

        shutil.rmtree(folder, ignore_errors=True)

    def review_trial(self, trial_id: int, *, accepted: bool | None, note: str = "") -> None:
        self.db.execute("UPDATE trials SET accepted=?, note=? WHERE id=?",
                        (None if accepted is None else int(accepted), note or "", trial_id))

    def add_result(self, trial_id: int, summary: dict, *, calibration_id: int | None, method: str = "best",
                   state: State | None = None) -> int:
        """Store an analysis; earlier results of the trial are kept but no longer current. The trial becomes
        `state` (default: done with an estimate, failed without)."""
        if state is None:
            state = State.DONE if summary.get("k") is not None else State.FAILED
        keys = ("k", "k_se", "k_s", "k_s_se", "b", "b_se", "h_m", "zeta", "omega_n", "k_freq", "k_over_mgh",
                "t_recoil_s", "frames", "frames_missing")
        values = [summary.get(k) for k in keys]
        values = [None if (isinstance(v, float) and v != v) else v for v in values]  # NaN -> NULL
        self.db.execute("BEGIN IMMEDIATE")
        try:
            self.db.execute("UPDATE results SET current=0 WHERE trial_id=?", (trial_id,))
            cur = self.db.execute(
                f"INSERT INTO results (trial_id, created_utc, calibration_id, method, current, {', '.join(keys)}, "
                f"error, summary) VALUES (?,?,?,?,1,{','.join('?' * len(keys))},?,?)",
                (trial_id, utc_now(), calibration_id, method, *values, summary.get("error"),
                 json.dumps(jsonable(summary))))
            self.db.execute("UPDATE trials SET state=?, reason=CASE WHEN reason=? THEN '' ELSE reason END "
                            "WHERE id=?", (State(state).value, IMPORT_INCOMPLETE, trial_id))
            self.db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise
        return int(cur.lastrowid)

    def trials(self, subject_id: str | None = None) -> list[FiledTrial]:
        """Trials with their current result (None when not analysed), by subject and number."""
        if self.read_only and subject_id in self._trials_read:
            return list(self._trials_read[subject_id])
        trials = self._trial_rows("", ()) if subject_id is None else \
            self._trial_rows("WHERE t.subject_id=?", (subject_id,))
        if self.read_only:
            self._trials_read[subject_id] = tuple(trials)
        return trials

    def _trial_rows(self, where: str, args: tuple) -> list[FiledTrial]:
        sql = ("SELECT t.*, r.k, r.k_se, r.k_s, r.k_s_se, r.b, r.b_se, r.h_m, r.zeta, r.omega_n, r.k_freq, "
               "r.k_over_mgh, r.t_recoil_s, r.frames AS result_frames, r.frames_missing, r.error, r.method, "
               "r.calibration_id AS result_cal, "
               "r.id AS result_id, r.summary AS result_summary FROM trials t LEFT JOIN results r ON r.trial_id = t.id AND r.current = 1")
        sql += f" {where} ORDER BY t.subject_id, t.number"
        return [self._trial_from(row, {**_TRIAL_COLUMNS, **_RESULT_COLUMNS}) for row in self.db.execute(sql, args)]

    def cached_pooled(self, subject_id: str, key: str) -> tuple[dict | None, str] | None:
        """The subject's pooled estimate (estimate or None, note) as kept for `key`, or None when none is kept
        for it (another set of results, another code, a study without the cache, or a damaged entry)."""
        try:
            row = self.db.execute("SELECT key, estimate, note FROM pooled_cache WHERE subject_id=?",
                                  (subject_id,)).fetchone()
        except sqlite3.OperationalError:  # a read-only study of schema 2 has no cache
            return None
        if row is None or row["key"] != key or not isinstance(row["note"], str):
            return None
        if row["estimate"] is None:
            return None, row["note"]
        try:
            estimate = _summary(row["estimate"], f"subject {subject_id}'s pooled estimate")
        except InputError:
            return None
        numbers = ("k", "k_s", "b")
        if not all(_holds(estimate.get(q), "number") for q in numbers) or not all(
                interval(estimate.get(f"{q}_ci95")) for q in numbers):
            return None
        return estimate, row["note"]

    def cache_pooled(self, subject_id: str, key: str, estimate: dict | None, note: str) -> None:
        """Keep the subject's pooled estimate for `key` (nothing on a read-only study)."""
        if self.read_only:
            return
        self.db.execute("INSERT OR REPLACE INTO pooled_cache (subject_id, key, estimate, note, created_utc) "
                        "VALUES (?,?,?,?,?)", (subject_id, key, None if estimate is None else
                                               json.dumps(jsonable(estimate)), note or "", utc_now()))

    def latest_sway_direction(self) -> list[float] | None:
        """The plane and sign of sway (2,) world XY of the study's last trial with an estimate, or None."""
        row = self.db.execute("SELECT r.summary FROM results r WHERE r.current = 1 AND r.k IS NOT NULL "
                              "ORDER BY r.id DESC LIMIT 1").fetchone()
        if row is None:
            return None
        try:
            direction = _summary(row["summary"], "the last result").get("sway_direction_xy")
        except InputError:  # a damaged summary holds no direction; the live view finds the plane itself
            return None
        if not (isinstance(direction, list) and len(direction) == 2
                and all(isinstance(v, (int, float)) for v in direction)):
            return None
        return [float(v) for v in direction]

    def results_history(self, trial_id: int) -> list[PastResult]:
        """Every result of the trial, oldest first, each checked as the trial's current one is."""
        sql = ("SELECT id, created_utc, current, method, calibration_id AS result_cal, k, k_se, k_s, k_s_se, b, b_se, "
               "h_m, zeta, omega_n, k_freq, k_over_mgh, t_recoil_s, frames AS result_frames, frames_missing, error, "
               "summary AS result_summary FROM results WHERE trial_id=? ORDER BY id")
        past = []
        for row in self.db.execute(sql, (trial_id,)):
            what = f"trial {trial_id}'s result {row['id']}"
            out = _checked_row(row, {**_RESULT_COLUMNS, "created_utc": ("text", False), "current": ("whole", False)},
                               what)
            result = filed_result({**out, "calibration_id": out["result_cal"], "frames": out["result_frames"]},
                                  _summary(out["result_summary"], what))
            past.append(PastResult(result, out["created_utc"], out["current"] == 1))
        return past

