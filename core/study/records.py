"""What the study returns, typed: a trial as filed (`FiledTrial`, its row) and its current result (`FiledResult`,
None when the trial has none). Both frozen: a misspelt field fails at once (AttributeError), where a dict read by
key would give None and a wrong number on a report.

A fresh analysis' summary (VideoAnalysis.summary(), TrialResult.as_dict()) is read into the same `FiledResult`
by `result_from_summary`, exactly as the study reads it back once filed; so the one formatter
(core.study.formatting.trial_figures) has one typed input for a trial just analysed and a stored one.

Everything read from the study is untrusted: the row's columns are checked in core.study.store (a damaged row
is refused, naming the column); what the stored summary holds is read field by field here, and what is not
well formed is left out (None, or empty), never trusted."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping

from core.analysis.terms import RELEASE_MODELS
from core.jsonutil import jsonable
from core.study.sources import stored_checksums

RESULT_NUMBERS = ("k", "k_se", "k_s", "k_s_se", "b", "b_se", "h_m", "zeta", "omega_n", "k_freq", "k_over_mgh",
                  "t_recoil_s")
RESULT_INTERVALS = ("k_ci95", "k_s_ci95", "b_ci95")
RESULT_DETAILS = ("release_amplitude_deg", "peak_velocity_deg_s", "inertia_kgm2", "t_release_s", "reaction_hold_s",
                  "reaction_fade_s", "theta_f", "k_freq_corrected", "residual_rms_deg",
                  "residual_autocorrelation_1s")
RESULT_DIR_RE = re.compile(r"^result(-\d{8}-\d{6})?$")
EKF_TRACKS = ("t_s", "b_track", "b_sd", "k_s_track", "k_s_sd")
MAX_EKF_TRACK_POINTS = 2000
MARKER_SOURCES = ("video", "live")


def holds(value, kind: str) -> bool:
    """value is of kind 'text' (a str), 'number' (a finite int or float, not a bool) or 'whole' (a finite int)."""
    if kind == "text":
        return isinstance(value, str)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return math.isfinite(value) and (kind == "number" or isinstance(value, int))


@dataclass(frozen=True)
class EkfCrossCheck:
    """The paper's EKF (II.F) run beside the reported estimate: its final b (N m s/rad) and k_s (N m/rad), and
    its tracks over the recoil, each (N,) with 2 <= N <= MAX_EKF_TRACK_POINTS: t_s (s, increasing), b_track and
    its SD b_sd (N m s/rad), k_s_track and its SD k_s_sd (N m/rad)."""

    b: float
    k_s: float
    t_s: tuple[float, ...]
    b_track: tuple[float, ...]
    b_sd: tuple[float, ...]
    k_s_track: tuple[float, ...]
    k_s_sd: tuple[float, ...]


def ekf_cross_check(v) -> EkfCrossCheck | None:
    """The paper's EKF's final b, k_s and its tracks from a summary, or None when any part is not well formed
    (numbers; tracks of one length, at most MAX_EKF_TRACK_POINTS; times increasing)."""
    if not isinstance(v, dict) or not all(holds(v.get(q), "number") for q in ("b", "k_s")):
        return None
    tracks = [v.get(name) for name in EKF_TRACKS]
    if not all(isinstance(t, list) and 2 <= len(t) <= MAX_EKF_TRACK_POINTS and len(t) == len(tracks[0])
               and all(holds(x, "number") for x in t) for t in tracks):
        return None
    if any(b <= a for a, b in zip(tracks[0], tracks[0][1:])):
        return None
    return EkfCrossCheck(float(v["b"]), float(v["k_s"]), *(tuple(float(x) for x in t) for t in tracks))


def interval(v) -> tuple[float, float] | None:
    """A stored 95 % interval (low, high) (JSON has no infinity: an open upper end is stored as null and read as
    inf), or None when it is not two numbers."""
    ok = isinstance(v, list) and len(v) == 2 and holds(v[0], "number") and (v[1] is None or holds(v[1], "number"))
    return (float(v[0]), math.inf if v[1] is None else float(v[1])) if ok else None


@dataclass(frozen=True)
class FiledResult:
    """A trial's result: the estimate and what it came from. Units: k, k_s, their SEs, k_freq, k_freq_corrected
    N m/rad; b, b_se N m s/rad; h_m m; omega_n rad/s; zeta, k_over_mgh and the residual autocorrelation at 1 s
    none; t_recoil_s, t_release_s, reaction_hold_s, reaction_fade_s s; inertia_kgm2 kg m^2; theta_f rad;
    release_amplitude_deg, residual_rms_deg deg; peak_velocity_deg_s deg/s. Every figure None when there is
    none (no estimate, or not well formed in the study).

    id, method, calibration_id: the result's row in the study, the method asked for ('best', 'paper') and the
    calibration it was analysed with (None for an analysis not filed yet). frames: frame pairs analysed;
    frames_missing: of them without a 3D position; lost_frames: frames missing from each camera's recorded
    timestamps, as the analysis counted them (None when not known). error: why there is no estimate (None).
    k_ci95, k_s_ci95, b_ci95: (low, high) 95 % intervals (high inf: no upper bound), None when there is none.
    warnings: the analysis' notes; poorly_determined: the quantities the data did not determine ('damping b'...).
    result_dir: the trial folder's result folder ('result', 'result-YYYYmmdd-HHMMSS'); release_model: the
    release model preferred (core.analysis.terms.RELEASE_MODELS); marker_source: 'video' (tracked in the decoded
    videos) or 'live' (the live view's fixes); sources: {file name in the trial folder (or
    core.study.sources.CALIBRATION_KEY): SHA-256} of what it was analysed from; k_freq_reason: why k_freq is
    none; ekf_cross_check: the paper's EKF beside it (None when it gave none)."""

    id: int | None
    method: str | None
    calibration_id: int | None
    k: float | None
    k_se: float | None
    k_s: float | None
    k_s_se: float | None
    b: float | None
    b_se: float | None
    h_m: float | None
    zeta: float | None
    omega_n: float | None
    k_freq: float | None
    k_over_mgh: float | None
    t_recoil_s: float | None
    frames: int | None
    frames_missing: int | None
    error: str | None
    warnings: tuple[str, ...]
    k_ci95: tuple[float, float] | None
    k_s_ci95: tuple[float, float] | None
    b_ci95: tuple[float, float] | None
    release_amplitude_deg: float | None
    peak_velocity_deg_s: float | None
    inertia_kgm2: float | None
    t_release_s: float | None
    reaction_hold_s: float | None
    reaction_fade_s: float | None
    theta_f: float | None
    k_freq_corrected: float | None
    residual_rms_deg: float | None
    residual_autocorrelation_1s: float | None
    result_dir: str | None
    release_model: str | None
    lost_frames: tuple[int, ...] | None
    ekf_cross_check: EkfCrossCheck | None
    marker_source: str | None
    sources: Mapping[str, str]
    poorly_determined: tuple[str, ...]
    k_freq_reason: str | None

    @property
    def has_estimate(self) -> bool:
        return self.k is not None


def filed_result(columns: Mapping, summary: dict) -> FiledResult:
    """A result from its checked columns (RESULT_NUMBERS, frames, frames_missing, error, and the row's id,
    method and calibration_id; core.study.store checks their kinds) and its summary as JSON values (untrusted:
    what is not well formed is left out)."""
    warnings = summary.get("warnings") or []
    sync = summary.get("sync")
    cameras = sync.get("cameras") if isinstance(sync, dict) else None
    lost = [c.get("drops") for c in cameras if isinstance(c, dict)] if isinstance(cameras, list) else []
    folder, model, source = summary.get("result_dir"), summary.get("release_model"), summary.get("marker_source")
    poorly = summary.get("poorly_determined")
    reason = summary.get("k_freq_reason")
    return FiledResult(
        id=columns.get("id"), method=columns.get("method"), calibration_id=columns.get("calibration_id"),
        **{q: None if columns.get(q) is None else float(columns[q]) for q in RESULT_NUMBERS},
        frames=columns.get("frames"), frames_missing=columns.get("frames_missing"), error=columns.get("error"),
        warnings=tuple(w for w in warnings if isinstance(w, str)) if isinstance(warnings, list) else (),
        **{q: interval(summary.get(q)) for q in RESULT_INTERVALS},
        **{q: float(summary[q]) if holds(summary.get(q), "number") else None for q in RESULT_DETAILS},
        result_dir=folder if isinstance(folder, str) and RESULT_DIR_RE.match(folder) else None,
        release_model=model if model in RELEASE_MODELS else None,
        lost_frames=tuple(int(v) for v in lost) if lost and all(holds(v, "whole") and v >= 0 for v in lost)
        else None,
        ekf_cross_check=ekf_cross_check(summary.get("ekf_cross_check")),
        marker_source=source if source in MARKER_SOURCES else None,
        sources=stored_checksums(summary.get("sources")),  # what the result came from (core.study.sources)
        poorly_determined=tuple(p for p in poorly if isinstance(p, str)) if isinstance(poorly, list) else (),
        k_freq_reason=reason if isinstance(reason, str) else None)


def result_from_summary(summary: Mapping) -> FiledResult:
    """A fresh analysis' summary (VideoAnalysis.summary(), TrialResult.as_dict(), a fit's as_dict()) as the
    study would read it back once filed: JSON values (NaN and infinity are none), each figure of its kind."""
    doc = jsonable(dict(summary))
    columns = {q: doc.get(q) if holds(doc.get(q), "number") else None for q in RESULT_NUMBERS}
    columns.update({q: doc.get(q) if holds(doc.get(q), "whole") else None for q in ("frames", "frames_missing")})
    error = doc.get("error")
    columns["error"] = error if isinstance(error, str) else None
    return filed_result(columns, doc)


@dataclass(frozen=True)
class PastResult:
    """One of a trial's results as the study keeps them all (Analyse again never deletes one): result, the
    result as FiledResult; created_utc, when it was filed (ISO 8601, UTC); current, whether it is the one the
    trial shows now."""

    result: FiledResult
    created_utc: str
    current: bool


@dataclass(frozen=True)
class FiledTrial:
    """A trial as the study holds it. id: its row; subject_id; number: the subject's trial number (1, 2, ...);
    state: core.study.session.State's value ('recording', 'analysing', 'done', 'failed', 'interrupted'...);
    folder: its folder relative to the study, path: the same, absolute (checked inside the study);
    calibration_id: the calibration it was recorded with (None); started_utc: ISO 8601 UTC; frames: frames
    recorded; drops: frames each camera's recorder dropped, one count per camera; simulated: 1 for a simulated
    trial, else 0; accepted: 1 accepted, 0 rejected at review, None not reviewed; note: the clinician's note;
    reason: why it failed, was stopped or is incomplete ('' when nothing); result: its current result, None
    when it has none (not analysed, or the analysis itself failed)."""

    id: int
    subject_id: str
    number: int
    state: str
    folder: str
    path: str
    calibration_id: int | None
    started_utc: str
    frames: int
    drops: tuple[int, ...]
    simulated: int
    accepted: int | None
    note: str
    reason: str
    result: FiledResult | None

    @property
    def has_estimate(self) -> bool:
        return self.result is not None and self.result.k is not None

    def row_json(self) -> dict:
        """The trial's row as JSON values, its columns in the study's order and then its path (the result left
        out): what `anklecam demo --study --json` lists."""
        return {"id": self.id, "subject_id": self.subject_id, "number": self.number, "state": self.state,
                "folder": self.folder, "calibration_id": self.calibration_id, "started_utc": self.started_utc,
                "frames": self.frames, "drops": list(self.drops), "simulated": self.simulated,
                "accepted": self.accepted, "note": self.note, "reason": self.reason, "path": self.path}

    @property
    def used_calibration_id(self) -> int | None:
        """The calibration its current result was analysed with, else the one it was recorded with (None)."""
        if self.result is not None and self.result.calibration_id is not None:
            return self.result.calibration_id
        return self.calibration_id

    @property
    def warnings(self) -> tuple[str, ...]:
        """Its current result's warnings (() without a result)."""
        return self.result.warnings if self.result is not None else ()


def result_of(source: FiledTrial | FiledResult | None) -> FiledResult | None:
    """The result a trial (its current one) or a result (itself) holds; None for None."""
    return source.result if isinstance(source, FiledTrial) else source
