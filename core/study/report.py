"""Per-subject reports: every trial, and mean and SD over the accepted ones (like the paper's Table I: mass,
height, k_freq, k_EKF, error %), as CSV that is safe to open in a spreadsheet."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.study.store import Study

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r", "\uff1d", "\uff0b", "\uff0d", "\uff20")  # and full-width =+-@

TRIAL_COLUMNS = ["subject", "trial", "started_utc", "state", "accepted", "k_Nm_per_rad", "k_se", "k_ci95_low",
                 "k_ci95_high", "k_s_Nm_per_rad", "k_s_se", "k_s_ci95_low", "k_s_ci95_high", "b_Nms_per_rad", "b_se",
                 "b_ci95_low", "b_ci95_high", "determined", "release_model", "release_amplitude_deg",
                 "peak_velocity_deg_s", "zeta", "omega_n_rad_s", "k_freq_Nm_per_rad",
                 "k_freq_vs_k_error_percent", "k_over_mgh", "h_m", "t_recoil_s", "frames", "frames_missing",
                 "drops_cam0", "drops_cam1", "calibration", "method", "flags", "note"]


def safe_cell(value):
    """Numbers stay numbers; text that a spreadsheet would run as a formula gets a leading apostrophe."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return "" if not math.isfinite(value) else float(value)
    text = str(value)
    # spreadsheets skip leading blanks and control characters before they look for a formula
    if text.startswith(FORMULA_STARTS) or text.lstrip("".join(map(chr, range(33))) + "\u3000").startswith(
            FORMULA_STARTS):
        return "'" + text
    return text


def _error_percent(k_freq, k):
    if k_freq is None or k is None or not math.isfinite(k_freq) or not k:
        return None
    return 100.0 * (k_freq - k) / k


def _flags(trial: dict) -> str:
    """Why a trial has no estimate, or what to doubt about the one it has (drops, end-on views, ...)."""
    parts = [trial.get("error"), trial.get("reason")] + list(trial.get("warnings") or [])
    return "; ".join(dict.fromkeys(p for p in parts if p))


def subject_report(study: Study, subject_id: str) -> tuple[list[list], dict]:
    """(rows for the CSV, summary dict with mean/SD over accepted trials)."""
    subject = study.subject(subject_id)
    trials = study.trials(subject_id)
    rows = [["AnkleCam subject report"], ["subject", subject.id], ["mass_kg", subject.mass_kg],
            ["height_m", subject.height_m], ["notes", subject.notes], [], TRIAL_COLUMNS]
    for t in trials:
        drops = t["drops"] + [None, None]
        # an interval open upwards (the data set no upper bound) says so instead of leaving a blank
        ci = {key: [v if v is None or math.isfinite(v) else "no upper bound" for v in (t.get(f"{key}_ci95") or
                                                                                   [None, None])]
              for key in ("k", "k_s", "b")}
        determined = "" if t["k"] is None else (
            "poorly: " + " and ".join(t["poorly_determined"]) if t.get("poorly_determined") else "well")
        rows.append([subject.id, t["number"], t["started_utc"], t["state"],
                     {None: "", 1: "yes", 0: "no"}[t["accepted"]], t["k"], t["k_se"], *ci["k"], t["k_s"],
                     t["k_s_se"], *ci["k_s"], t["b"], t["b_se"], *ci["b"], determined, t.get("release_model"),
                     t.get("release_amplitude_deg"), t.get("peak_velocity_deg_s"),
                     t["zeta"], t["omega_n"], t["k_freq"], _error_percent(t["k_freq"], t["k"]),
                     t["k_over_mgh"], t["h_m"], t["t_recoil_s"], t["frames"], t["frames_missing"], drops[0],
                     drops[1], t["calibration_id"], t["method"], _flags(t), t["note"]])
    accepted = [t for t in trials if t["accepted"] == 1 and t["k"] is not None]
    summary = {"subject": subject.id, "mass_kg": subject.mass_kg, "height_m": subject.height_m,
               "trials": len(trials), "accepted": len(accepted)}
    rows.append([])
    rows.append(["over accepted trials", "n", "mean", "sd", "cv_percent"])
    for key, label in (("k", "k_EKF_Nm_per_rad"), ("k_s", "k_s_Nm_per_rad"), ("b", "b_Nms_per_rad"),
                       ("k_freq", "k_freq_Nm_per_rad"), ("zeta", "zeta"), ("h_m", "h_m")):
        vals = np.array([t[key] for t in accepted if t[key] is not None and math.isfinite(t[key])], float)
        mean = float(vals.mean()) if vals.size else None
        sd = float(vals.std(ddof=1)) if vals.size > 1 else None
        cv = 100.0 * sd / abs(mean) if sd is not None and mean else None
        summary[key] = {"n": int(vals.size), "mean": mean, "sd": sd, "cv_percent": cv}
        rows.append([label, int(vals.size), mean, sd, cv])
    errs = np.array([e for t in accepted if (e := _error_percent(t["k_freq"], t["k"])) is not None], float)
    summary["k_freq_vs_k_error_percent"] = {"n": int(errs.size), "mean": float(np.mean(np.abs(errs))) if errs.size
                                            else None}
    rows.append(["abs_error_k_freq_vs_k_percent", int(errs.size),
                 float(np.mean(np.abs(errs))) if errs.size else None, None])
    return rows, summary


def _refuse_study_file(study: Study, path: Path) -> None:
    """A report never replaces a file of the study: its database, lock, calibrations or recordings."""
    target = path.resolve()
    root = study.folder.resolve()
    if target == root or not target.is_relative_to(root):
        return
    first = target.relative_to(root).parts[0]
    if first in ("trials", "calibrations") or first.startswith(("study.sqlite", "study.lock")):
        raise InputError(f"{path} is a file of the study itself; write the report elsewhere (for example "
                         f"{root / 'reports'} or your documents folder)")


def write_subject_report(study: Study, subject_id: str, path: str | Path) -> dict:
    path = Path(path)
    _refuse_study_file(study, path)
    rows, summary = subject_report(study, subject_id)
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "w", newline="", encoding="utf-8-sig") as fh:  # BOM: spreadsheets then read UTF-8
            w = csv.writer(fh)
            for row in rows:
                w.writerow([safe_cell(v) for v in row])
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write the report {path}: {exc.strerror or exc}") from exc
    summary["out"] = str(path)
    return summary

