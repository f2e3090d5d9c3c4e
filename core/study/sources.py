"""What a trial's result came from, kept with it: the SHA-256 of each file the analysis read (both videos, their
timestamp files, the marker logs it used, the calibration file), so that a file edited or replaced later (a DLT
coefficient scaled, timestamps stretched, the two videos swapped) is noticed by the report and by `reanalyze`
instead of being taken as what was measured."""

from __future__ import annotations

import hashlib
import os
import re
import stat
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from core.errors import InputError

if TYPE_CHECKING:
    from core.study.records import FiledTrial

CALIBRATION_KEY = "calibration"  # the calibration file's checksum, beside the trial folder's file names
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
_NAME_RE = re.compile(r"^cam\d{1,2}\.[A-Za-z0-9]{1,8}(\.timestamps\.csv|\.markers\.csv)?$")
CHUNK = 1 << 20


def file_sha256(path: str | Path) -> str | None:
    """The file's SHA-256 (hex), or None when it is not there or not a regular file (read without following a
    link, and without waiting on a FIFO)."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        digest = hashlib.sha256()
        while chunk := os.read(fd, CHUNK):
            digest.update(chunk)
        return digest.hexdigest()
    except OSError:
        return None
    finally:
        os.close(fd)


def input_files(videos) -> list[Path]:
    """Each video and the files beside it that the analysis may read (timestamps, live marker log)."""
    out = []
    for video in videos:
        video = Path(video)
        out += [video, Path(f"{video}.timestamps.csv"), Path(f"{video}.markers.csv")]
    return out


def checksums(videos, calibration_file: str | Path | None) -> dict:
    """{file name in the trial folder: sha256} for the files there now, and CALIBRATION_KEY: the calibration
    file's (when given and there)."""
    out = {p.name: h for p in input_files(videos) if (h := file_sha256(p)) is not None}
    if calibration_file is not None and (h := file_sha256(calibration_file)) is not None:
        out[CALIBRATION_KEY] = h
    return out


def stored_checksums(summary_sources) -> dict:
    """A result's kept checksums read back (untrusted): only well-formed names and digests."""
    if not isinstance(summary_sources, dict):
        return {}
    return {k: v for k, v in summary_sources.items() if isinstance(k, str) and isinstance(v, str)
            and (k == CALIBRATION_KEY or _NAME_RE.match(k)) and _SHA256_RE.match(v)}


def changed_files(kept: dict, folder: str | Path, calibration_file: str | Path | None) -> list[str]:
    """The names of kept whose file now differs or is gone ("calibration file" for the calibration; its check
    is left out when calibration_file is None)."""
    changed = []
    for name, digest in kept.items():
        if name == CALIBRATION_KEY:
            if calibration_file is not None and file_sha256(calibration_file) != digest:
                changed.append("the calibration file")
        elif file_sha256(Path(folder) / name) != digest:
            changed.append(name)
    return changed


def changed_text(changed: list[str]) -> str:
    return (f"{', '.join(changed)} changed since this result was computed (checksum differs): the file was edited "
            "or replaced, so the result may not be what was measured; restore them from a backup")


def changed_sources(study, trial: FiledTrial, *, check_calibration: bool = True) -> list[str]:
    """What of the files a trial's current result came from (trial: as Study.trials returns it) differs now;
    check_calibration=False leaves the calibration file out (a re-analysis with another calibration)."""
    result = trial.result
    kept = result.sources if result is not None else {}
    if not kept:
        return []  # a result filed before checksums were kept, or none
    cal_file = None
    if check_calibration and result.calibration_id is not None:
        try:
            cal_file = study.calibration_file(result.calibration_id)
        except InputError:  # the calibration's row or path is damaged: said where it is read
            cal_file = None
    return changed_files(kept, trial.path, cal_file)


def with_source_warnings(study, trials: list[FiledTrial]) -> list[FiledTrial]:
    """The trials, each whose files changed since its result with that said among its warnings (the report's
    W flag and its details)."""
    out = []
    for t in trials:
        changed = changed_sources(study, t)
        out.append(replace(t, result=replace(t.result, warnings=(*t.result.warnings, changed_text(changed))))
                   if changed else t)
    return out
