"""Per-subject reports: every trial, and over the accepted ones mean, SD, CV and the pooled estimate (like the
paper's Table I: mass, height, k_freq, k, error %), the study's test-retest reliability and a flag legend, as
CSV that is safe to open in a spreadsheet. One column name per quantity, with its unit, everywhere."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from decimal import Decimal
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.files import atomic_write
from core.study.formatting import k_freq_flagged, percent_of, show_estimate, show_spread, trial_figures
from core.study.records import FiledTrial
from core.study.sources import with_source_warnings
from core.study.session import State, analysed, as_state
from core.tables import looks_like_formula
from core.study.store import Study
from core.study.subject_stats import QUANTITIES, SubjectPooled, accepted_trials, describe, pooled_for_subject, \
    retest_reliability, shared_error_text

# one name per quantity, with its unit, the same in the trial rows and the summary
UNITS = {"k": "Nm_per_rad", "k_s": "Nm_per_rad", "b": "Nms_per_rad", "k_freq": "Nm_per_rad"}
TRIAL_COLUMNS = ["subject", "trial", "started_utc", "state", "accepted",
                 *[f"{q}{part}_{UNITS[q]}" for q in ("k", "k_s", "b")
                   for part in ("", "_se", "_ci95_low", "_ci95_high")],
                 "determined", "release_model", "release_amplitude_deg", "peak_velocity_deg_s", "zeta",
                 "omega_n_rad_s", "k_freq_Nm_per_rad", "k_freq_corrected_Nm_per_rad", "k_freq_corrected_vs_k_percent",
                 "ekf_b_Nms_per_rad", "ekf_k_s_Nm_per_rad", "ekf_b_vs_b_percent", "ekf_k_s_vs_k_s_percent",
                 "k_over_mgh", "h_m", "t_recoil_s", "residual_rms_deg", "residual_autocorrelation_1s",
                 "frames_recorded", "frames_analysed", "frames_missing", "lost_cam0", "lost_cam1",
                 "recorder_drops_cam0", "recorder_drops_cam1", "marker_source", "calibration", "calibration_loo_mm",
                 "method", "flags", "flag_details", "note"]
# decimals a column is rounded to: what the measurement resolves, not what the float holds
# (an estimate, its interval and every figure of a trial are rounded by core.study.formatting instead)
DECIMALS = {"Nm_per_rad": 1, "Nms_per_rad": 1, "t_recoil_s": 3, "calibration_loo_mm": 2, "icc": 3, "percent": 1}
FLAG_LEGEND = {
    "NE": "no estimate: the analysis gave none (the reason is in flag_details)",
    "PD": "poorly determined: the 95 % interval of b or k_s is wider than ±25 % of the value",
    "LOST": "frames are missing from a camera's recording (lost_cam*: gaps in its timestamps, whatever lost them; "
            "recorder_drops_cam*: the part the recorder dropped when writing fell behind)",
    "GAP": "more than 5 % of the frames have no 3D marker position",
    "KF": "the FFT natural-frequency cross-check (corrected for damping) differs from k by more than 10 %",
    "CUT": "the recording was cut off (AnkleCam or the computer stopped); its frames are kept",
    "SIM": "recorded on the simulated virtual lab, not on cameras",
    "W": "the analysis warned (see flag_details)",
}
MISSING_FRACTION_FLAGGED = 0.05
SUBJECT_SUMMARY_SCHEMA = "anklecam-subject-summary/1"
SPREAD_QUANTITIES = ("k", "k_s", "b", "k_freq", "k_freq_corrected", "zeta", "h_m")


@dataclass(frozen=True)
class Spread:
    """One quantity over a subject's accepted trials: n, mean, SD (None under 2) and between-trial CV in %
    (None without an SD or with a zero mean), in the quantity's unit."""

    n: int
    mean: float | None
    sd: float | None
    cv_percent: float | None


@dataclass(frozen=True)
class SubjectSummary:
    """What a subject's report says over its trials, the one summary the CSV, the PDF and the command line
    render. spreads: Spread by quantity (SPREAD_QUANTITIES) over the accepted trials; pooled: the pooled
    estimate (core.study.subject_stats.SubjectPooled) or None, pooled_note why not or
    what to know; k_freq_vs_k_n and k_freq_vs_k_mean_abs_percent: the FFT cross-check's mean absolute
    difference from k (None without any); retest: Reliability JSON by quantity over the study, retest_note
    why there is none. as_dict() is its JSON, versioned SUBJECT_SUMMARY_SCHEMA (docs/result-schema.md)."""

    subject: str
    mass_kg: float
    height_m: float
    trials: int
    accepted: int
    dates: tuple[str, ...]
    spreads: Mapping[str, Spread]
    pooled: SubjectPooled | None
    pooled_note: str
    k_freq_vs_k_n: int
    k_freq_vs_k_mean_abs_percent: float | None
    retest: Mapping[str, Mapping]
    retest_note: str

    def as_dict(self) -> dict:
        return {"schema": SUBJECT_SUMMARY_SCHEMA, "subject": self.subject, "mass_kg": self.mass_kg,
                "height_m": self.height_m, "trials": self.trials, "accepted": self.accepted,
                "dates": list(self.dates), **{q: asdict(self.spreads[q]) for q in SPREAD_QUANTITIES},
                "pooled": None if self.pooled is None else self.pooled.as_dict(), "pooled_note": self.pooled_note,
                "k_freq_corrected_vs_k_percent": {"n": self.k_freq_vs_k_n,
                                                  "mean_abs": self.k_freq_vs_k_mean_abs_percent},
                "retest": {q: dict(r) for q, r in self.retest.items()}, "retest_note": self.retest_note}


def _rounded(column: str, value):
    if not isinstance(value, float) or not math.isfinite(value):
        return value
    for key, decimals in DECIMALS.items():
        if decimals is not None and (column == key or column.endswith(key)):
            return round(value, decimals)
    return value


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
    if isinstance(value, Decimal):  # a figure as the one formatter rounded it: written as printed
        return value
    text = str(value)
    if looks_like_formula(text):  # as a spreadsheet reads it: core.tables
        return "'" + text
    return text


def frame_counts(trial: FiledTrial) -> dict:
    """A trial's frame counts, one definition for the screen, the CSV and the PDF. recorded: camera 0's frames
    in its video (the camera the analysis times the frame pairs by); lost: per camera, frames missing between
    its recorded ones (gaps in its timestamps, what the recorder dropped included); analysed: the frame pairs,
    camera 0's frames within both recordings, so never more than recorded; of them with_3d and without_3d
    (a marker not seen by both cameras, or off its rays), which add up to analysed. None: not known (no
    analysis yet)."""
    r = trial.result
    analysed = r.frames if r is not None else None
    without = r.frames_missing if r is not None else None
    with_3d = analysed - without if analysed is not None and without is not None else None
    return {"recorded": trial.frames, "lost": list((r.lost_frames or ()) if r is not None else ()),
            "analysed": analysed,
            "with_3d": with_3d, "without_3d": without}


def frame_counts_text(trial: FiledTrial) -> str:
    """frame_counts in words, the same sentence on screen and in the PDF."""
    c = frame_counts(trial)
    lost = "; ".join(f"camera {k} lost {n}" for k, n in enumerate(c["lost"]))
    text = f"Frames: camera 0 recorded {c['recorded']}" + (f" ({lost})" if lost else "")
    if c["analysed"] is not None:
        text += (f"; {c['analysed']} analysed = {c['with_3d']} with a 3D position + {c['without_3d']} without")
    return text


def flag_codes(trial: FiledTrial) -> list[str]:
    """The trial's short flag codes (FLAG_LEGEND)."""
    codes = []
    r = trial.result
    if not trial.has_estimate and analysed(trial.state):
        codes.append("NE")
    if r is not None and r.poorly_determined:
        codes.append("PD")
    if any(trial.drops) or (r is not None and any(r.lost_frames or [])) or any("lost" in w for w in trial.warnings):
        codes.append("LOST")
    frames = (r.frames if r is not None else None) or trial.frames
    if frames and ((r.frames_missing if r is not None else None) or 0) > MISSING_FRACTION_FLAGGED * frames:
        codes.append("GAP")
    # against the damping-corrected frequency: the FFT peak is the damped one, low by design (READING-NOTES)
    if k_freq_flagged(trial_figures(trial)):
        codes.append("KF")
    if as_state(trial.state) == State.INTERRUPTED:
        codes.append("CUT")
    if trial.simulated:
        codes.append("SIM")
    if trial.warnings:
        codes.append("W")
    return codes


def _flag_details(trial: FiledTrial) -> str:
    """Why a trial has no estimate, or what to doubt about the one it has (drops, end-on views, ...)."""
    r = trial.result
    parts = [r.error if r is not None else None, trial.reason, *trial.warnings]
    return "; ".join(dict.fromkeys(p for p in parts if p))


def subject_report(study: Study, subject_id: str, *, pooled: bool = True) -> tuple[list[list], SubjectSummary]:
    """(rows for the CSV, the SubjectSummary): every trial; over the accepted ones n, mean, SD, CV and the pooled
    estimate (core.study.subject_stats) with its 95 % interval; the study's test-retest reliability; the flag
    legend. pooled=False leaves the pooled fit out (it re-reads every accepted trial's record)."""
    subject = study.subject(subject_id)
    trials = with_source_warnings(study, study.trials(subject_id))  # a file changed since its result is said
    dates = sorted({t.started_utc[:10] for t in trials})
    rows = [["AnkleCam subject report"], ["subject", subject.id], ["mass_kg", subject.mass_kg],
            ["height_m", subject.height_m], ["notes", subject.notes],
            ["trial_dates", " to ".join(dict.fromkeys([dates[0], dates[-1]])) if dates else ""], [], TRIAL_COLUMNS]
    loo = {}
    for t in trials:
        r = t.result
        drops = list(t.drops) + [None, None]
        lost = list((r.lost_frames or ()) if r is not None else ()) + [None, None]
        figures = trial_figures(t)  # the one formatter: the screen, the PDF and the CLI show these same figures
        cal = t.used_calibration_id
        if cal not in loo:
            loo[cal] = study.calibration_loo_mm(cal)
        by_column = {**figures.csv_values(),
                     "subject": subject.id, "trial": t.number, "started_utc": t.started_utc, "state": t.state,
                     "accepted": {None: "", 1: "yes", 0: "no"}[t.accepted], "determined": figures.determined or "",
                     "release_model": figures.release_model,
                     "t_recoil_s": _rounded("t_recoil_s", r.t_recoil_s if r is not None else None),
                     "frames_recorded": t.frames, "frames_analysed": r.frames if r is not None else None,
                     "frames_missing": r.frames_missing if r is not None else None, "lost_cam0": lost[0],
                     "lost_cam1": lost[1],
                     "recorder_drops_cam0": drops[0], "recorder_drops_cam1": drops[1],
                     "marker_source": figures.marker_source, "calibration": cal,
                     "calibration_loo_mm": _rounded("calibration_loo_mm", loo[cal]),
                     "method": r.method if r is not None else None,
                     "flags": " ".join(flag_codes(t)), "flag_details": _flag_details(t), "note": t.note}
        rows.append([by_column[c] for c in TRIAL_COLUMNS])
    accepted = accepted_trials(study, subject_id)
    pooled_est, pooled_why = pooled_for_subject(study, subject_id) if pooled else (None, "not computed")
    rows += [[], ["over accepted trials", "n", "mean", "sd", "cv_percent", "pooled", "pooled_ci95_low",
                  "pooled_ci95_high"]]
    spreads = {}
    for key, label in (("k", "k_Nm_per_rad"), ("k_s", "k_s_Nm_per_rad"), ("b", "b_Nms_per_rad"),
                       ("k_freq", "k_freq_Nm_per_rad"), ("k_freq_corrected", "k_freq_corrected_Nm_per_rad"),
                       ("zeta", "zeta"), ("h_m", "h_m")):
        d = spreads[key] = Spread(**describe(getattr(t.result, key) for t in accepted))
        pooled_cells = (show_estimate(pooled_est.value(key), pooled_est.ci95(key)).cells()
                        if pooled_est is not None and key in QUANTITIES else (None, None, None))
        spread = show_spread(d.mean, d.sd, d.cv_percent)
        rows.append([label, d.n, spread.mean, spread.sd, spread.cv_percent] + list(pooled_cells))
    if pooled_why:
        rows.append(["pooled_note", pooled_why])
    if shared_error := shared_error_text(pooled_est):
        rows.append(["pooled_error", shared_error])
    errs = np.array([e for t in accepted if (e := percent_of(t.result.k_freq_corrected, t.result.k)) is not None],
                    float)
    rows.append(["abs_k_freq_corrected_vs_k_percent", int(errs.size),
                 _rounded("percent", float(np.mean(np.abs(errs)))) if errs.size else None])
    reliability, why = retest_reliability(study)
    rows += [[], ["test-retest over the study (first two days of each subject measured on two or more)", "icc_3_1",
                  "icc_ci95_low", "icc_ci95_high", "sem", "mdc95", "n_subjects"]]
    for key, label in (("k", "k_Nm_per_rad"), ("k_s", "k_s_Nm_per_rad"), ("b", "b_Nms_per_rad")):
        r = reliability.get(key)
        rows.append([label] + ([_rounded("icc", r["icc"]), *[_rounded("icc", v) for v in r["icc_ci95"]],
                                _rounded(label, r["sem"]), _rounded(label, r["mdc95"]), r["n_subjects"]]
                               if r else [None] * 6))
    if why:
        rows.append(["retest_note", why])
    rows += [[], ["flag", "meaning"]] + [[code, text] for code, text in FLAG_LEGEND.items()]
    summary = SubjectSummary(subject=subject.id, mass_kg=subject.mass_kg, height_m=subject.height_m,
                             trials=len(trials), accepted=len(accepted), dates=tuple(dates), spreads=spreads,
                             pooled=pooled_est, pooled_note=pooled_why or "", k_freq_vs_k_n=int(errs.size),
                             k_freq_vs_k_mean_abs_percent=float(np.mean(np.abs(errs))) if errs.size else None,
                             retest=reliability, retest_note=why or "")
    return rows, summary


@dataclass(frozen=True)
class WrittenReport:
    """A report written: its SubjectSummary and the file it went to."""

    summary: SubjectSummary
    out: str


def refuse_study_file(study: Study, path: Path) -> None:
    """A report never replaces a file of the study: its database, lock, calibrations or recordings."""
    target = path.resolve()
    root = study.folder.resolve()
    if target == root or not target.is_relative_to(root):
        return
    first = target.relative_to(root).parts[0]
    if first in ("trials", "calibrations") or first.startswith(("study.sqlite", "study.lock")):
        raise InputError(f"{path} is a file of the study itself; write the report elsewhere (for example "
                         f"{root / 'reports'} or your documents folder)")


def write_subject_report(study: Study, subject_id: str, path: str | Path) -> WrittenReport:
    """Write the subject's CSV report to path (never over a file of the study)."""
    path = Path(path)
    refuse_study_file(study, path)
    rows, summary = subject_report(study, subject_id)
    with atomic_write(path, "the report") as raw:  # an exclusive temporary, then a rename: no link written through
        fh = io.TextIOWrapper(raw, encoding="utf-8-sig", newline="")  # BOM: spreadsheets then read UTF-8
        w = csv.writer(fh)
        for row in rows:
            w.writerow([safe_cell(v) for v in row])
        fh.flush()
        fh.detach()
    return WrittenReport(summary, str(path))

