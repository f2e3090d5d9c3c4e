"""What a subject's trials say together, and how repeatable the measure is over a study.

- describe: n, mean, SD and between-trial CV of one quantity over a subject's accepted trials;
- pooled_for_subject: b and k_s shared by all of them (core.analysis.pooled), each trial's fitted samples read
  back from its result folder's frames.csv (untrusted: inside the study, no links, bounded, parsed with our
  table reader);
- retest_reliability: ICC(3,1) with its 95 % interval, SEM and MDC95 over the subjects measured on two or more days.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from core.analysis.pendulum import G_M_S2
from core.analysis.terms import MIN_TRIALS, max_reaction_nm
from core.errors import AnkleCamError, EstimationError, InputError
from core.study.records import FiledTrial, holds, interval
from core.study.store import Study
from core.tables import parse_float, read_csv_rows

if TYPE_CHECKING:
    from core.analysis.pooled import PooledEstimate, TrialRecord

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
    from core.analysis.pooled import TrialRecord  # the pooled fit's scipy and kernels only when a fit is due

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


@dataclass(frozen=True)
class SharedSlowError:
    """The marker error the pooled trials share, when it is not white: its slowly varying part's share of the
    variance (0-1) and time constant (s)."""

    slow_fraction: float
    time_constant_s: float


@dataclass(frozen=True)
class SubjectPooled:
    """A subject's pooled estimate over its accepted trials (core.analysis.pooled: b and k_s shared by every
    trial, each trial's release and reaction its own). b, b_se in N m s/rad; k_s, k, their SEs and
    mgh_Nm_per_rad in N m/rad; k = k_s + the trials' mean m g h, its interval k_s's moved by it. Each *_ci95 is
    a 95 % interval (low, high), high inf where it is open. heterogeneity: by b and k_s, how much more the
    trials differ than their own errors allow (1 = not at all), which widened the interval. n_trials: the
    trials pooled. as_dict() is its JSON (kept in the study, printed by --json); from_dict reads it back."""

    b: float
    b_se: float
    b_ci95: tuple[float, float]
    k_s: float
    k_s_se: float
    k_s_ci95: tuple[float, float]
    k: float
    k_se: float
    k_ci95: tuple[float, float]
    mgh_Nm_per_rad: float
    n_trials: int
    heterogeneity_b: float
    heterogeneity_k_s: float
    slow_error: SharedSlowError | None

    def value(self, name: str) -> float:
        """The estimate of k, k_s or b."""
        return {"k": self.k, "k_s": self.k_s, "b": self.b}[name]

    def ci95(self, name: str) -> tuple[float, float]:
        """The 95 % interval of k, k_s or b."""
        return {"k": self.k_ci95, "k_s": self.k_s_ci95, "b": self.b_ci95}[name]

    def as_dict(self) -> dict:
        out = {}
        for name in QUANTITIES:
            low, high = self.ci95(name)
            out.update({name: self.value(name), f"{name}_se": getattr(self, f"{name}_se"),
                        f"{name}_ci95": [low, None if math.isinf(high) else high]})
        return {**out, "mgh_Nm_per_rad": self.mgh_Nm_per_rad, "n_trials": self.n_trials,
                "heterogeneity": {"b": self.heterogeneity_b, "k_s": self.heterogeneity_k_s},
                "slow_error": None if self.slow_error is None else
                {"slow_fraction": self.slow_error.slow_fraction, "time_constant_s": self.slow_error.time_constant_s}}

    @classmethod
    def from_dict(cls, d) -> "SubjectPooled":
        """as_dict's JSON read back (from the study: untrusted). Raises InputError naming what is wrong."""
        def damaged(what: str) -> InputError:
            return InputError(f"the kept pooled estimate's {what}: the study's database was edited or damaged; accept "
                              "or reject a trial of the subject to fit it again")

        def number(v, what: str, *, low: float = -math.inf) -> float:
            if not holds(v, "number") or v < low:
                raise damaged(f"{what} is not a number")
            return float(v)

        if not isinstance(d, dict):
            raise damaged("record is not a pooled estimate")
        fields = {}
        for name in QUANTITIES:
            fields[name] = number(d.get(name), name)
            fields[f"{name}_se"] = number(d.get(f"{name}_se"), f"{name} SE", low=0.0)
            fields[f"{name}_ci95"] = interval(d.get(f"{name}_ci95"))
            if fields[f"{name}_ci95"] is None:
                raise damaged(f"{name} interval is not two numbers")
        n_trials = d.get("n_trials")
        if not holds(n_trials, "whole") or n_trials < MIN_TRIALS:
            raise damaged(f"trial count is not a whole number of {MIN_TRIALS} or more")
        spread = d.get("heterogeneity") if isinstance(d.get("heterogeneity"), dict) else {}
        slow = d.get("slow_error")
        if slow is not None:
            if not isinstance(slow, dict):
                raise damaged("shared marker error is not one")
            slow = SharedSlowError(number(slow.get("slow_fraction"), "share of slow marker error", low=0.0),
                                   number(slow.get("time_constant_s"), "slow marker error's time constant", low=0.0))
        return cls(**fields, mgh_Nm_per_rad=number(d.get("mgh_Nm_per_rad"), "m g h", low=0.0), n_trials=int(n_trials),
                   heterogeneity_b=number(spread.get("b", 1.0), "heterogeneity of b", low=0.0),
                   heterogeneity_k_s=number(spread.get("k_s", 1.0), "heterogeneity of k_s", low=0.0),
                   slow_error=slow)


def pooled_estimate(data: SubjectRecords) -> tuple[SubjectPooled | None, str]:
    """(the pooled b, k_s and k = k_s + mean m g h with 95 % intervals, or None; why not, or notes on the
    trials left out). k's interval is k_s's moved by the trials' mean m g h."""
    if len(data.records) < MIN_TRIALS:
        why = (f"a pooled estimate needs {MIN_TRIALS} or more accepted trials with a stored record; "
               f"{len(data.records)} of {data.accepted} accepted have one")
        return None, "; ".join([why, *data.left_out])
    from core.analysis.pooled import pooled_fit

    try:
        pooled: PooledEstimate = pooled_fit(list(data.records))
    except (EstimationError, np.linalg.LinAlgError, ValueError) as exc:
        return None, f"the pooled fit failed: {exc}"
    if not pooled.converged:
        return None, "the pooled fit did not converge"
    mgh = data.mgh_Nm_per_rad
    slow = pooled.slow_error
    k_s_low, k_s_high = (float(v) for v in pooled.ci95["k_s"])
    estimate = SubjectPooled(
        b=float(pooled.b), b_se=float(pooled.se["b"]), b_ci95=tuple(float(v) for v in pooled.ci95["b"]),
        k_s=float(pooled.k_s), k_s_se=float(pooled.se["k_s"]), k_s_ci95=(k_s_low, k_s_high),
        k=float(pooled.k_s + mgh), k_se=float(pooled.se["k_s"]), k_ci95=(k_s_low + mgh, k_s_high + mgh),
        mgh_Nm_per_rad=float(mgh), n_trials=int(pooled.n_trials),
        heterogeneity_b=float(pooled.heterogeneity.get("b", 1.0)),
        heterogeneity_k_s=float(pooled.heterogeneity.get("k_s", 1.0)),
        slow_error=None if slow is None else SharedSlowError(float(slow.slow_fraction), float(slow.time_constant_s)))
    return estimate, "; ".join(data.left_out)


def shared_error_text(pooled: SubjectPooled | None) -> str:
    """What the pooled fit found of the marker error the trials share: '' when it took it as white."""
    slow = pooled.slow_error if pooled is not None else None
    if slow is None:
        return ""
    return (f"marker error {100 * slow.slow_fraction:.0f} % correlated over {slow.time_constant_s:.2f} s, "
            "shared by the trials and modelled")


def _code_version() -> str:
    """The pooled fit's code, as what a kept pooled estimate was fitted by: its modules' source."""
    digest = hashlib.sha256()
    sources = [importlib.util.find_spec(name).origin for name in ("core.analysis.pooled", "core.analysis.release")]
    for source in sources + [__file__]:  # found, not imported: a report loads the fit only when it is due
        digest.update(Path(source).read_bytes())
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


def pooled_for_subject(study: Study, subject_id: str) -> tuple[SubjectPooled | None, str]:
    """pooled_estimate of the subject's accepted trials: the one kept with the study for the same results and
    code (fitted when a trial was accepted, rejected or analysed again), else fitted now and kept."""
    key = pooled_key(study, subject_id)
    kept = kept_pooled(study, subject_id, key)
    if kept is not None:
        return kept
    estimate, note = pooled_estimate(subject_records(study, subject_id))
    keep_pooled(study, subject_id, key, estimate, note)
    return estimate, note


def keep_pooled(study: Study, subject_id: str, key: str, estimate: SubjectPooled | None, note: str) -> None:
    """Keep the subject's pooled estimate (or why there is none) with the study for `key` (pooled_key)."""
    study.cache_pooled(subject_id, key, None if estimate is None else estimate.as_dict(), note)


def kept_pooled(study: Study, subject_id: str, key: str) -> tuple[SubjectPooled | None, str] | None:
    """The pooled estimate kept with the study for `key` (pooled_key), or None when there is none for it or
    the kept one is damaged (then it is fitted again)."""
    kept = study.cached_pooled(subject_id, key)
    if kept is None:
        return None
    estimate, note = kept
    if estimate is None:
        return None, note
    try:
        return SubjectPooled.from_dict(estimate), note
    except InputError:
        return None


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
        import scipy.special  # fdtri is the F quantile (scipy.stats costs a command 0.4 s to import)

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
        return {}, ("test-retest needs two or more subjects measured on two or more days; "
                    + ("none is yet" if not retested else "only 1 is so far"))
    out = {}
    for q in QUANTITIES:
        scores = np.array([[days[d][q] for d in sorted(days)[:2]] for days in retested.values()])
        try:
            out[q] = icc_3_1(scores).as_dict()
        except AnkleCamError as exc:
            return {}, str(exc)
    return out, ""

