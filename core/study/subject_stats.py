"""What a subject's trials say together, and how repeatable the measure is over a study.

- describe: n, mean, SD and between-trial CV of one quantity over a subject's accepted trials;
- pooled_for_subject: b and k_s shared by all of them (core.analysis.pooled), each trial's fitted samples read
  back from its result folder's frames.csv (untrusted: inside the study, no links, bounded, parsed with our
  table reader);
- retest_reliability: ICC(3,1) with its 95 % interval, SEM and MDC95 over the subjects measured on two or more days.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.special  # fdtri is the F quantile; scipy.stats costs a command 0.4 s to import

from core.analysis import pooled as pooled_module, release as release_module
from core.analysis.pooled import MIN_TRIALS, PooledEstimate, TrialRecord, pooled_fit
from core.analysis.pendulum import G_M_S2
from core.analysis.release import max_reaction_nm
from core.errors import AnkleCamError, EstimationError, InputError
from core.study.records import FiledTrial
from core.study.store import Study
from core.tables import parse_float, read_csv_rows

QUANTITIES = ("k", "k_s", "b")
MAX_FRAMES_CSV_BYTES = 32 * 1024 * 1024  # an hour at 30 frames/s is ~ 20 MB


def accepted_trials(study: Study, subject_id: str) -> list[FiledTrial]:
    """The subject's accepted trials with an estimate (so each has a result)."""
    return [t for t in study.trials(subject_id) if t.accepted == 1 and t.has_estimate]


def describe(values) -> dict:
    """{n, mean, sd, cv_percent} of the finite values (sd needs 2, cv a non-zero mean; else None)."""
    vals = np.array([v for v in values if v is not None and math.isfinite(v)], float)
    mean = float(vals.mean()) if vals.size else None
    sd = float(vals.std(ddof=1)) if vals.size > 1 else None
    cv = 100.0 * sd / abs(mean) if sd is not None and mean else None
    return {"n": int(vals.size), "mean": mean, "sd": sd, "cv_percent": cv}


@dataclass(frozen=True)
class FittedRecord:
    """A trial's frames.csv read back: t_s (N,) s, theta_rad and theta_model_rad (N,) rad (NaN = none),
    in_release_fit (N,) bool: the samples the reported b and k_s came from."""

    t_s: np.ndarray
    theta_rad: np.ndarray
    theta_model_rad: np.ndarray
    in_release_fit: np.ndarray


def fitted_record_path(study: Study, trial: FiledTrial) -> Path:
    """The trial's current result's frames.csv, checked to be inside the study and reached through no link.
    InputError when the result names no folder (analysed by an older AnkleCam: analyse it again)."""
    if trial.result is None or not trial.result.result_dir:
        raise InputError(f"trial {trial.number} of {trial.subject_id} has no per-frame record filed with "
                         "its result (it was analysed by an older AnkleCam); analyse it again")
    return study.inside(f"{trial.folder}/{trial.result.result_dir}/frames.csv", f"trial {trial.number} result")


def read_fitted_record(study: Study, trial: FiledTrial) -> FittedRecord:
    """The trial's current result's per-frame record. InputError when the result names no folder (analysed by
    an older AnkleCam: analyse it again), the file is missing, outside the study, a link, too big or damaged."""
    return read_fitted_record_file(fitted_record_path(study, trial))


def read_fitted_record_file(path: Path) -> FittedRecord:
    """A result folder's frames.csv read back (untrusted: a link, a FIFO or a device there is refused, never
    read through or waited on; bounded; parsed with our table reader). InputError when damaged."""
    rows, _ = read_csv_rows(path, ["t_s", "theta_rad", "theta_model_rad", "in_release_fit"], follow_links=False,
                            max_bytes=MAX_FRAMES_CSV_BYTES, what="the trial's frames.csv")
    t = np.array([parse_float(r["t_s"], path, r, "t_s") for r in rows])
    theta = np.array([parse_float(r["theta_rad"], path, r, "theta_rad", allow_missing=True) for r in rows])
    model = np.array([parse_float(r["theta_model_rad"], path, r, "theta_model_rad", allow_missing=True)
                      for r in rows])
    flags = [r["in_release_fit"] for r in rows]
    if any(f not in ("0", "1") for f in flags):
        raise InputError(f"{path}: 'in_release_fit' holds something other than 0 and 1; the file was edited or "
                         "damaged: analyse the trial again")
    if not np.all(np.diff(t) > 0):
        raise InputError(f"{path}: the times t_s do not increase; the file was edited or damaged: analyse the "
                         "trial again")
    return FittedRecord(t_s=t, theta_rad=theta, theta_model_rad=model, in_release_fit=np.array(flags) == "1")


def _trial_record(study: Study, trial: FiledTrial, mass_kg: float) -> TrialRecord:
    rec = read_fitted_record(study, trial)
    use = rec.in_release_fit & np.isfinite(rec.theta_rad)
    r = trial.result
    needed = (r.inertia_kgm2, r.t_release_s, r.b_se, r.k_s_se)
    if use.sum() < 20 or r.release_model is None or any(v is None for v in needed):
        raise InputError(f"trial {trial.number} of {trial.subject_id} has no release-model fit filed; "
                         "analyse it again")
    return TrialRecord(t_s=rec.t_s[use] - r.t_release_s, theta_rad=rec.theta_rad[use],
                       inertia_kgm2=r.inertia_kgm2, model=r.release_model, b=r.b,
                       b_se=r.b_se, k_s=r.k_s, k_s_se=r.k_s_se,
                       max_reaction_nm=max_reaction_nm(mass_kg), hold_s=r.reaction_hold_s or 0.1,
                       fade_s=r.reaction_fade_s or 0.2,
                       label=f"trial {trial.number}")


@dataclass(frozen=True)
class SubjectRecords:
    """What the pooled fit of a subject needs, read from the study: records of the accepted trials that have
    one, why the others are left out, the trials' mean m g h (N m/rad) and how many were accepted."""

    records: tuple
    left_out: tuple
    mgh_Nm_per_rad: float
    accepted: int


def subject_records(study: Study, subject_id: str) -> SubjectRecords:
    """Reads the study (on the thread that owns its connection); the fit itself can run elsewhere."""
    trials = accepted_trials(study, subject_id)
    subject = study.subject(subject_id)
    records, left_out = [], []
    for t in trials:
        try:
            records.append(_trial_record(study, t, subject.mass_kg))
        except InputError as exc:
            left_out.append(str(exc))
    heights = [t.result.h_m for t in trials if t.result.h_m is not None]
    mgh = float(np.mean([subject.mass_kg * G_M_S2 * h for h in heights])) if heights else float("nan")
    return SubjectRecords(tuple(records), tuple(left_out), mgh, len(trials))


def pooled_estimate(data: SubjectRecords) -> tuple[dict | None, str]:
    """(the pooled b, k_s and k = k_s + mean m g h with 95 % intervals, or None; why not, or notes on the
    trials left out). k's interval is k_s's moved by the trials' mean m g h."""
    if len(data.records) < MIN_TRIALS:
        why = (f"a pooled estimate needs {MIN_TRIALS} or more accepted trials with a stored record; "
               f"{len(data.records)} of {data.accepted} accepted have one")
        return None, "; ".join([why, *data.left_out])
    try:
        pooled: PooledEstimate = pooled_fit(list(data.records))
    except (EstimationError, np.linalg.LinAlgError, ValueError) as exc:
        return None, f"the pooled fit failed: {exc}"
    if not pooled.converged:
        return None, "the pooled fit did not converge"
    mgh = data.mgh_Nm_per_rad
    out = pooled.as_dict()
    out.update({"k": pooled.k_s + mgh, "k_se": pooled.se["k_s"], "k_ci95": [v + mgh for v in pooled.ci95["k_s"]],
                "mgh_Nm_per_rad": mgh})
    return out, "; ".join(data.left_out)


def shared_error_text(pooled: dict | None) -> str:
    """What the pooled fit found of the marker error the trials share: '' when it took it as white."""
    slow = (pooled or {}).get("slow_error")
    if not slow:
        return ""
    return (f"marker error {100 * slow['slow_fraction']:.0f} % correlated over {slow['time_constant_s']:.2f} s, "
            "shared by the trials and modelled")


def _code_version() -> str:
    """The pooled fit's code, as what a kept pooled estimate was fitted by: its modules' source."""
    digest = hashlib.sha256()
    for module in (pooled_module, release_module, sys.modules[__name__]):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:16]


POOLED_CODE_VERSION = _code_version()


def _record_identity(study: Study, trial: FiledTrial) -> list | None:
    """The trial's frames.csv as a file (size, modification time, inode), not followed if a link: an edited or
    replaced record is another input to the pooled fit."""
    if trial.result is None or not trial.result.result_dir:
        return None
    try:
        path = fitted_record_path(study, trial)
        st = os.lstat(path)
    except (InputError, OSError):
        return None
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def pooled_key(study: Study, subject_id: str) -> str:
    """What a subject's pooled estimate depends on: the current results of the accepted trials and their
    records (frames.csv as files), the subject's mass, and the code (POOLED_CODE_VERSION). A kept estimate is used only under the same key."""
    used = [(t.id, t.result.id, _record_identity(study, t)) for t in accepted_trials(study, subject_id)]
    mass = study.subject(subject_id).mass_kg
    return hashlib.sha256(json.dumps([used, mass, POOLED_CODE_VERSION]).encode()).hexdigest()


def pooled_for_subject(study: Study, subject_id: str) -> tuple[dict | None, str]:
    """pooled_estimate of the subject's accepted trials: the one kept with the study for the same results and
    code (fitted when a trial was accepted, rejected or analysed again), else fitted now and kept."""
    key = pooled_key(study, subject_id)
    kept = study.cached_pooled(subject_id, key)
    if kept is not None:
        return kept
    estimate, note = pooled_estimate(subject_records(study, subject_id))
    study.cache_pooled(subject_id, key, estimate, note)
    return estimate, note


@dataclass(frozen=True)
class Reliability:
    """Test-retest of one quantity: ICC(3,1) (two-way mixed, consistency, single measure: Shrout & Fleiss
    1979, McGraw & Wong's ICC(C,1)) with its exact F-based 95 % interval; SEM = sqrt(MS_error) in the
    quantity's units (Weir 2005); MDC95 = 1.96 sqrt(2) SEM, the smallest change in one subject that is more
    than measurement error; n_subjects x n_sessions day means."""

    icc: float
    icc_ci95: tuple[float, float]
    sem: float
    mdc95: float
    n_subjects: int
    n_sessions: int

    def as_dict(self) -> dict:
        return {"icc": self.icc, "icc_ci95": list(self.icc_ci95), "sem": self.sem, "mdc95": self.mdc95,
                "n_subjects": self.n_subjects, "n_sessions": self.n_sessions}


def icc_3_1(scores: np.ndarray) -> Reliability:
    """scores: (n subjects, k sessions), no NaN; n >= 2 and k >= 2."""
    y = np.asarray(scores, float)
    n, k = y.shape
    if n < 2 or k < 2 or not np.all(np.isfinite(y)):
        raise EstimationError("test-retest needs two or more subjects, each measured in two or more sessions")
    grand = y.mean()
    ss_rows = k * float(np.sum((y.mean(axis=1) - grand) ** 2))
    ss_cols = n * float(np.sum((y.mean(axis=0) - grand) ** 2))
    ss_err = float(np.sum((y - grand) ** 2)) - ss_rows - ss_cols
    df_rows, df_err = n - 1, (n - 1) * (k - 1)
    ms_rows, ms_err = ss_rows / df_rows, max(ss_err / df_err, 0.0)
    icc = (ms_rows - ms_err) / (ms_rows + (k - 1) * ms_err) if ms_rows + (k - 1) * ms_err > 0 else float("nan")
    if ms_err > 0:
        f0 = ms_rows / ms_err
        f_lo = f0 / scipy.special.fdtri(df_rows, df_err, 0.975)
        f_hi = f0 * scipy.special.fdtri(df_err, df_rows, 0.975)
        ci = ((f_lo - 1) / (f_lo + k - 1), (f_hi - 1) / (f_hi + k - 1))
    else:
        ci = (1.0, 1.0)
    sem = math.sqrt(ms_err)
    return Reliability(icc=float(icc), icc_ci95=(float(ci[0]), float(ci[1])), sem=sem,
                       mdc95=1.959963984540054 * math.sqrt(2.0) * sem, n_subjects=n, n_sessions=k)


def session_means(study: Study) -> dict:
    """{subject: {day 'YYYY-MM-DD': {quantity: mean over that day's accepted trials}}}."""
    out: dict = {}
    for subject in study.subjects():
        days: dict = {}
        for t in accepted_trials(study, subject.id):
            days.setdefault(t.started_utc[:10], []).append(t)
        out[subject.id] = {day: {q: float(np.mean([getattr(t.result, q) for t in ts])) for q in QUANTITIES}
                           for day, ts in sorted(days.items())}
    return out


def retest_reliability(study: Study) -> tuple[dict, str]:
    """({quantity: Reliability.as_dict()} over the first two session days of every subject measured on two or
    more, or {} and why not)."""
    means = session_means(study)
    retested = {s: days for s, days in means.items() if len(days) >= 2}
    if len(retested) < 2:
        return {}, (f"test-retest needs two or more subjects measured on two or more days; {len(retested)} "
                    f"{'is' if len(retested) == 1 else 'are'}")
    out = {}
    for q in QUANTITIES:
        scores = np.array([[days[d][q] for d in sorted(days)[:2]] for days in retested.values()])
        try:
            out[q] = icc_3_1(scores).as_dict()
        except AnkleCamError as exc:
            return {}, str(exc)
    return out, ""

