"""A subject's b and k_s from all their accepted trials at once: one damping and one net stiffness shared by
every trial, while each trial keeps its own initial angle, equilibrium, release time and reaction torque (the
release model of core.analysis.release, each trial in the model its own fit chose).

The shared pair is the least-squares fit of every trial's angle record together, each trial weighted by its own
residual variance (a noisy trial counts less). Its covariance is a sandwich whose meat sums each trial's
prewhitened Newey-West scores (video errors are correlated within a trial, not between trials). A subject's
trials differ by more than their noise (sway amplitude, how relaxed they were): the spread of the per-trial
estimates around the pooled one, Q = sum ((x_i - x_pooled) / se_i)^2 over n - 1, widens the SE when it
exceeds 1 (a multiplicative heterogeneity model, Thompson & Sharp 1999), so the interval is the subject's,
not only that of the measurements. The 95 % interval is taken on the log scale (b and k_s are positive).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

from core.analysis.estimation import newey_west_meat
from core.analysis.release import FADE_RANGE_S, HAC_WINDOW_S, MAX_HOLD_S, MIN_OMEGA_N, RELEASE_SEARCH_S, \
    _solve, log_interval
from core.errors import EstimationError

MIN_TRIALS = 2


@dataclass(frozen=True)
class TrialRecord:
    """One accepted trial's fitted samples. t_s: (N,) s from the trial's fitted release; theta_rad: (N,) rad,
    no NaN; model: 'free' or 'reaction'; hold_s, fade_s: its reaction's (start values); b, k_s with their SEs:
    the trial's own estimates; label: how the trial is named in messages."""

    t_s: np.ndarray = field(repr=False)
    theta_rad: np.ndarray = field(repr=False)
    inertia_kgm2: float
    model: str
    b: float
    b_se: float
    k_s: float
    k_s_se: float
    hold_s: float = 0.1
    fade_s: float = 0.2
    label: str = ""


@dataclass(frozen=True)
class PooledEstimate:
    """b (N m s/rad) and k_s (N m/rad) shared by n_trials trials; se and ci95 per quantity (heterogeneity
    included); heterogeneity: Q / (n - 1) per quantity (1 = the trials agree within their noise)."""

    b: float
    k_s: float
    se: dict
    ci95: dict
    heterogeneity: dict
    n_trials: int
    converged: bool

    def as_dict(self) -> dict:
        return {"b": self.b, "k_s": self.k_s, "b_se": self.se["b"], "k_s_se": self.se["k_s"],
                "b_ci95": list(self.ci95["b"]), "k_s_ci95": list(self.ci95["k_s"]),
                "heterogeneity": dict(self.heterogeneity), "n_trials": self.n_trials, "converged": self.converged}


def _layout(records):
    """Per trial: (slice of its own parameters in x, lower bounds, upper bounds, start)."""
    parts, lo, hi, x0 = [], [], [], []
    at = 2
    for rec in records:
        own_lo, own_hi, own_x0 = [-RELEASE_SEARCH_S], [RELEASE_SEARCH_S], [0.0]
        if rec.model == "reaction":
            own_lo += [0.0, FADE_RANGE_S[0]]
            own_hi += [MAX_HOLD_S, FADE_RANGE_S[1]]
            own_x0 += [float(np.clip(rec.hold_s, 0.0, MAX_HOLD_S)),
                       float(np.clip(rec.fade_s, *FADE_RANGE_S))]
        parts.append(slice(at, at + len(own_lo)))
        at += len(own_lo)
        lo += own_lo
        hi += own_hi
        x0 += own_x0
    return parts, lo, hi, x0


def pooled_fit(records: list[TrialRecord]) -> PooledEstimate:
    """The shared b and k_s of a subject's trials (at least MIN_TRIALS), with intervals."""
    if len(records) < MIN_TRIALS:
        raise EstimationError(f"a pooled estimate needs {MIN_TRIALS} or more accepted trials with an estimate; "
                              f"the subject has {len(records)}")
    parts, own_lo, own_hi, own_x0 = _layout(records)
    weights = np.array([1.0 / max(r.b_se, 1e-9) ** 2 for r in records])
    b0 = float(np.sum(weights * [r.b for r in records]) / weights.sum())
    weights = np.array([1.0 / max(r.k_s_se, 1e-9) ** 2 for r in records])
    k0 = float(np.sum(weights * [r.k_s for r in records]) / weights.sum())
    k_min = max(MIN_OMEGA_N ** 2 * r.inertia_kgm2 for r in records)
    lo = np.array([-np.inf, k_min] + own_lo)
    hi = np.array([np.inf, np.inf] + own_hi)
    x0 = np.clip(np.array([b0, max(k0, k_min * 1.01)] + own_x0), lo + 1e-9, hi - 1e-9)

    # each trial's residual scale from its own fit at its own estimates
    scales = []
    for rec, part in zip(records, parts):
        q = np.r_[rec.b, max(rec.k_s, k_min * 1.01), x0[part]]
        r = _solve(rec.t_s, rec.theta_rad, rec.inertia_kgm2, q, rec.model)[1]
        n_params = 3 + len(q)
        scales.append(math.sqrt(max(float(r @ r) / max(len(r) - n_params, 1), 1e-30)))

    def residuals(x):
        out = []
        for rec, part, s in zip(records, parts, scales):
            q = np.r_[x[0], x[1], x[part]]
            out.append(_solve(rec.t_s, rec.theta_rad, rec.inertia_kgm2, q, rec.model)[1] / s)
        return np.concatenate(out)

    sizes = [len(r.t_s) for r in records]
    sparsity = np.zeros((sum(sizes), len(x0)), int)
    sparsity[:, :2] = 1
    row = 0
    for n, part in zip(sizes, parts):
        sparsity[row:row + n, part] = 1
        row += n
    res = scipy.optimize.least_squares(residuals, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                                       jac_sparsity=sparsity)
    J = np.asarray(res.jac.todense() if hasattr(res.jac, "todense") else res.jac)
    r = res.fun
    col = np.linalg.norm(J, axis=0)
    col[~(col > 0)] = 1.0
    Js = J / col
    bread = np.linalg.pinv(Js.T @ Js, rcond=1e-10)
    meat = np.zeros_like(bread)
    row = 0
    for rec, n in zip(records, sizes):
        g = Js[row:row + n] * r[row:row + n, None]
        dt = float(np.median(np.diff(rec.t_s)))
        meat += newey_west_meat(g, r[row:row + n], lags=int(min(max(2, round(HAC_WINDOW_S / dt)), n // 4)))
        row += n
    dof = max(len(r) - len(x0), 1)
    white = bread * float(r @ r) / dof
    sandwich = bread @ meat @ bread * len(r) / dof
    variance = np.maximum(np.diag(sandwich), np.diag(white))[:2] / col[:2] ** 2
    est = {"b": float(res.x[0]), "k_s": float(res.x[1])}
    se, ci, heterogeneity = {}, {}, {}
    for i, name in enumerate(("b", "k_s")):
        values = np.array([getattr(rec, name) for rec in records])
        ses = np.array([max(getattr(rec, f"{name}_se"), 1e-12) for rec in records])
        ratio = float(np.sum(((values - est[name]) / ses) ** 2) / (len(records) - 1))
        heterogeneity[name] = ratio
        se[name] = float(math.sqrt(variance[i]) * math.sqrt(max(1.0, ratio)))
        ci[name] = log_interval(est[name], se[name])
    return PooledEstimate(b=est["b"], k_s=est["k_s"], se=se, ci95=ci, heterogeneity=heterogeneity,
                          n_trials=len(records), converged=bool(res.success))
