"""A subject's b and k_s from all their accepted trials at once: one damping and one net stiffness shared by
every trial, while each trial keeps its own initial angle, equilibrium, release time and reaction torque (the
release models of core.analysis.release).

The shared pair is the least-squares fit of every trial's angle record together, each trial weighted by its own
residual variance (a noisy trial counts less). Its 95 % interval is a profile likelihood, as one trial's is
(b or k_s stepped out on the log scale, everything else re-fitted; open where it never crosses): a Wald
interval sees only the curvature at the optimum, and trials that each cannot tell b from k_s share a ridge that
pooling does not close (two over-damped trials at the paper's noise, each interval 0 to no upper bound, pooled
to b 106000 (95000-119000) for a true 562 N m s/rad). The deviance is scaled by the residual variance, by the
sandwich's widening (its meat sums each trial's prewhitened Newey-West scores: video errors are correlated
within a trial, not between trials) and by the heterogeneity: a subject's trials differ by more than their
noise (sway amplitude, how relaxed they were), and the spread of each trial's own fit (in the same model)
around the pooled pair, Q = sum ((x_i - x_pooled) / se_i)^2 over n - 1, widens it when Q exceeds 1 (a
multiplicative heterogeneity model, Thompson & Sharp 1999), so the interval is the subject's, not only that of
the measurements. Which release model: see pooled_fit.

The error: white, unless the trials' residuals show a slowly varying part (inference.shared_slow_error, at 1 %);
then one such error for all the trials (the same cameras and lighting), corrected for what the fit takes up of
it (inference.debiased_slow_error) and held, and each trial's residuals whitened by it (generalised least
squares): one trial of 10 s says little of an error correlated over a third of a second, a subject's trials
together say more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize

from core.analysis.inference import WHITE, SlowError, debiased_slow_error, log_interval, long_run_factor, \
    newey_west_meat, normal_pseudo_inverse, shared_slow_error, walk_profile, whiten
from core.analysis.release import FADE_RANGE_S, HAC_WINDOW_S, MAX_HOLD_S, MIN_OMEGA_N, RELEASE_SEARCH_S, _solve
from core.analysis.terms import MIN_TRIALS
from core.errors import EstimationError

# the shared b is at least 0: a subject's damping is not negative. One trial's fit may go below (and is warned of);
# pooled over trials that each say little, a negative b had only a Wald interval, tight and wrong (b -7, -31 to 16,
# for a true 505 at the paper's noise)
MIN_DAMPING = 0.0


@dataclass(frozen=True)
class TrialRecord:
    """One accepted trial's fitted samples. t_s: (N,) s from the trial's fitted release; theta_rad: (N,) rad,
    no NaN; model: 'free' or 'reaction', the one its own fit chose (pooled_fit puts every trial in the reaction
    model); hold_s, fade_s: its reaction's, where the pooled fit starts it; b, k_s with their SEs: the trial's
    own estimates (they start the shared pair); max_reaction_nm: the bound on its reaction
    (release.max_reaction_nm of the subject's mass); label: how the trial is named in messages."""

    t_s: np.ndarray = field(repr=False)
    theta_rad: np.ndarray = field(repr=False)
    inertia_kgm2: float
    model: str
    b: float
    b_se: float
    k_s: float
    k_s_se: float
    max_reaction_nm: float
    hold_s: float = 0.1
    fade_s: float = 0.2
    label: str = ""


@dataclass(frozen=True)
class PooledEstimate:
    """b (N m s/rad) and k_s (N m/rad) shared by n_trials trials; se and ci95 per quantity (heterogeneity
    included); heterogeneity: Q / (n - 1) per quantity (1 = the trials agree within their noise); slow_error:
    the error's slowly varying part the trials share, None when their residuals show none."""

    b: float
    k_s: float
    se: dict
    ci95: dict
    heterogeneity: dict
    n_trials: int
    converged: bool
    slow_error: SlowError | None = None

    def as_dict(self) -> dict:
        return {"b": self.b, "k_s": self.k_s, "b_se": self.se["b"], "k_s_se": self.se["k_s"],
                "b_ci95": list(self.ci95["b"]), "k_s_ci95": list(self.ci95["k_s"]),
                "heterogeneity": dict(self.heterogeneity), "n_trials": self.n_trials, "converged": self.converged,
                "slow_error": self.slow_error.as_dict() if self.slow_error is not None else None}


def _layout(records):
    """Per trial: (slice of its own parameters in x, lower bounds, upper bounds, start)."""
    parts, lo, hi, x0 = [], [], [], []
    at = 2
    for rec in records:
        own_lo, own_hi, own_x0 = [-RELEASE_SEARCH_S], [RELEASE_SEARCH_S], [0.0]
        if rec.model in ("reaction", "reaction_freed"):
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


def _trial_residual(rec: TrialRecord, q, noise=WHITE, theta: np.ndarray | None = None) -> np.ndarray:
    """One trial's (whitened) residual (N,) at q = (b, k_s, its own), in its record's model and reaction bound;
    theta: its angle (N,) rad, the record's own unless given."""
    return _solve(rec.t_s, rec.theta_rad if theta is None else theta, rec.inertia_kgm2, q, rec.model, noise,
                  rec.max_reaction_nm)[1]


def _separate_fit(rec: TrialRecord, q0: np.ndarray, lo: np.ndarray, hi: np.ndarray, noise=WHITE
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One trial alone in the model its record names and the pooled fit's error model noise (phi, psi), from
    the pooled optimum q0 (b, k_s, its own): (b, k_s) and their SEs (white, widened by the residuals' long-run
    variance factor). The heterogeneity compares these with the pooled pair, in the same model: a trial's
    filed estimate may be of another model."""
    def residuals(q):
        return _trial_residual(rec, q, noise)
    res = scipy.optimize.least_squares(residuals, np.clip(q0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf",
                                       x_scale="jac")
    r, J = res.fun, res.jac
    n_linear = {"reaction": 3, "reaction_freed": 4}.get(rec.model, 2)
    s2 = float(r @ r) / max(len(r) - len(q0) - n_linear, 1)
    factor = long_run_factor(r, float(np.median(np.diff(rec.t_s))))
    cov = normal_pseudo_inverse(J) * s2 * factor
    return res.x[:2], np.sqrt(np.maximum(np.diag(cov)[:2], 0.0))


REACTION_SHAPES = [(hold_s, fade_s) for hold_s in (0.0, 0.15, 0.3) for fade_s in (0.01, 0.05, 0.2)]


def _best_reaction_shapes(x: np.ndarray, trial_cost, parts, lo, hi) -> np.ndarray:
    """x with each reaction trial's (hold_s, fade_s), the 2nd and 3rd of its own parameters, replaced by the one
    of REACTION_SHAPES (or its own) that fits that trial best; trial_cost(x, j): trial j's residual sum of
    squares."""
    out = x.copy()
    for j, part in enumerate(parts):
        if part.stop - part.start < 3:
            continue
        at = part.start + 1
        best = (trial_cost(out, j), out[at], out[at + 1])
        for hold_s, fade_s in REACTION_SHAPES:
            trial = out.copy()
            trial[at:at + 2] = np.clip([hold_s, fade_s], lo[at:at + 2] + 1e-9, hi[at:at + 2] - 1e-9)
            cost = trial_cost(trial, j)
            if cost < best[0]:
                best = (cost, trial[at], trial[at + 1])
        out[at], out[at + 1] = best[1], best[2]
    return out


def _fit_pooled(records: list[TrialRecord]) -> PooledEstimate:
    """One b and k_s shared by the trials, each in the model its record names."""
    parts, own_lo, own_hi, own_x0 = _layout(records)
    weights = np.array([1.0 / max(r.b_se, 1e-9) ** 2 for r in records])
    b0 = float(np.sum(weights * [r.b for r in records]) / weights.sum())
    weights = np.array([1.0 / max(r.k_s_se, 1e-9) ** 2 for r in records])
    k0 = float(np.sum(weights * [r.k_s for r in records]) / weights.sum())
    k_min = max(MIN_OMEGA_N ** 2 * r.inertia_kgm2 for r in records)
    lo = np.array([MIN_DAMPING, k_min] + own_lo)
    hi = np.array([np.inf, np.inf] + own_hi)
    x0 = np.clip(np.array([b0, max(k0, k_min * 1.01)] + own_x0), lo + 1e-9, hi - 1e-9)

    # each trial's residual scale from its own fit at its own estimates
    scales = []
    for rec, part in zip(records, parts):
        q = np.r_[rec.b, max(rec.k_s, k_min * 1.01), x0[part]]
        r = _trial_residual(rec, q)
        n_params = 3 + len(q)
        scales.append(math.sqrt(max(float(r @ r) / max(len(r) - n_params, 1), 1e-30)))

    dts = [float(np.median(np.diff(rec.t_s))) for rec in records]
    noises = [WHITE] * len(records)  # each trial's error (phi, psi): white unless the trials share a slow one

    def residuals_for(thetas):
        def residuals(x):
            out = []
            for rec, theta, part, s, noise in zip(records, thetas, parts, scales, noises):
                q = np.r_[x[0], x[1], x[part]]
                out.append(_trial_residual(rec, q, noise, theta) / s)
            return np.concatenate(out)
        return residuals

    residuals = residuals_for([rec.theta_rad for rec in records])
    # the shared pair starts where the pooled cost is lowest among the trials' weighted mean, each trial's own
    # estimate and an (omega_n, zeta) grid: near critical damping a trial's own estimate can lie in another
    # valley (a stiffer, more damped body with a push), and the trials' mean with it
    inertia = float(np.mean([r.inertia_kgm2 for r in records]))
    candidates = [(b0, k0)] + [(r.b, r.k_s) for r in records] + [
        (2 * zeta * inertia * wn, inertia * wn * wn) for wn in np.geomspace(0.5, 15.0, 8)
        for zeta in (0.3, 0.7, 1.0, 1.4, 2.0)]
    starts = [np.clip(np.array([b, max(k, k_min * 1.01)] + own_x0), lo + 1e-9, hi - 1e-9) for b, k in candidates
              if np.isfinite(b) and np.isfinite(k)]

    def pooled_cost(x) -> float:
        r = residuals(x)
        return float(r @ r) if np.all(np.isfinite(r)) else math.inf

    x0 = min(starts, key=pooled_cost)

    def trial_cost(x, j):
        rec, part = records[j], parts[j]
        r = _trial_residual(rec, np.r_[x[0], x[1], x[part]], noises[j]) / scales[j]
        return float(r @ r)

    sizes = [len(r.t_s) for r in records]
    sparsity = np.zeros((sum(sizes), len(x0)), int)
    sparsity[:, :2] = 1
    row = 0
    for n, part in zip(sizes, parts):
        sparsity[row:row + n, part] = 1
        row += n
    res = scipy.optimize.least_squares(residuals, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                                       jac_sparsity=sparsity)
    # a slowly varying error shared by the trials (the same cameras and lighting), estimated from all of them:
    # one trial of 10 s says little of an error correlated over a third of a second, four say more. When their
    # residuals show it, it is corrected for what the fit takes up of it (debiased_slow_error) and every trial is
    # fitted again by least squares of its residuals whitened by it (generalised least squares), each scaled by
    # its own innovations; the sandwich below still allows for what the error model leaves
    starts_of_trials = np.cumsum(sizes)[:-1]
    pieces = np.split(res.fun, starts_of_trials)
    error = shared_slow_error(pieces, dts)
    if error is not None:
        means = [rec.theta_rad + s * piece for rec, s, piece in zip(records, scales, pieces)]

        def refit(thetas):
            again = scipy.optimize.least_squares(residuals_for(thetas), res.x, bounds=(lo, hi), method="trf",
                                                 x_scale="jac", jac_sparsity=sparsity)
            return np.split(again.fun, starts_of_trials)

        error = debiased_slow_error(error, refit, means, scales, dts)
        noises = [SlowError(error.rho ** (dt / dts[0]), error.slow_fraction, dt).arma for dt in dts]
        # the dof as for the white scales, less the error's two parameters
        dofs = [max(len(piece) - 3 - 2 - len(x0[part]) - 2, 1) for piece, part in zip(pieces, parts)]
        scales = [s * math.sqrt(max(float(np.sum(whiten(piece, noise) ** 2)) / dof, 1e-30))
                  for s, piece, noise, dof in zip(scales, pieces, noises, dofs)]
        res = scipy.optimize.least_squares(residuals, res.x, bounds=(lo, hi), method="trf", x_scale="jac",
                                           jac_sparsity=sparsity)
    J = np.asarray(res.jac.todense() if hasattr(res.jac, "todense") else res.jac)
    r = res.fun
    col = np.linalg.norm(J, axis=0)
    col[~(col > 0)] = 1.0
    Js = J / col
    bread = np.linalg.pinv(Js.T @ Js, rcond=1e-10)
    meat = np.zeros_like(bread)
    row = 0
    for n, dt in zip(sizes, dts):
        g = Js[row:row + n] * r[row:row + n, None]
        meat += newey_west_meat(g, r[row:row + n], lags=int(min(max(2, round(HAC_WINDOW_S / dt)), n // 4)))
        row += n
    dof = max(len(r) - len(res.x), 1)
    white = bread * float(r @ r) / dof
    sandwich = bread @ meat @ bread * len(r) / dof
    variance = np.maximum(np.diag(sandwich), np.diag(white))[:2] / col[:2] ** 2
    widening = np.maximum(np.diag(sandwich) / np.maximum(np.diag(white), 1e-300), 1.0)[:2]
    est = {"b": float(res.x[0]), "k_s": float(res.x[1])}
    separate = [_separate_fit(rec, np.r_[res.x[:2], res.x[part]], lo[np.r_[0, 1, np.arange(len(x0))[part]]],
                              hi[np.r_[0, 1, np.arange(len(x0))[part]]], noise)
                for rec, part, noise in zip(records, parts, noises)]
    se, ci, heterogeneity = {}, {}, {}
    for i, name in enumerate(("b", "k_s")):
        values = np.array([v[0][i] for v in separate])
        ses = np.array([max(v[1][i], 1e-12) for v in separate])
        ratio = float(np.sum(((values - est[name]) / ses) ** 2) / (len(records) - 1))
        heterogeneity[name] = ratio
        se[name] = float(math.sqrt(variance[i]) * math.sqrt(max(1.0, ratio)))
        if not (est[name] > 0 and res.success):
            ci[name] = log_interval(est[name], se[name])
            continue
        # the profile likelihood, as for one trial: a Wald interval sees only the curvature at the optimum, and
        # trials that each cannot tell b from k_s (over-damped, in the noise) share a ridge that pooling does
        # not close; the deviance is scaled by the residual variance, the sandwich's widening and the
        # heterogeneity, as the SE is
        others = np.array([j for j in range(len(res.x)) if j != i])
        deviance_scale = float(r @ r) / dof * widening[i] * max(1.0, ratio)

        def deviance_at(v, x_start, i=i, others=others, deviance_scale=deviance_scale):
            def fixed(o):
                return residuals(np.concatenate((o[:i], (v,), o[i:])))  # np.insert's generality costs here
            starts = [np.clip(x[others], lo[others] + 1e-9, hi[others] - 1e-9) for x in (x_start, res.x)]
            start = min(starts, key=lambda o: float(np.sum(fixed(o) ** 2)))
            # a reaction's hold and fade trade against b and k_s: each trial's has other valleys than the one
            # the walk follows (as in one trial's profile), and each trial's residual depends only on the shared
            # parameters and its own, so each trial takes the best of the reaction shapes on its own
            reshaped = _best_reaction_shapes(np.insert(start, i, v), trial_cost, parts, lo, hi)
            candidates = [start] + ([np.delete(reshaped, i)] if not np.allclose(reshaped, np.insert(start, i, v))
                                    else [])
            best = None
            for candidate in candidates:
                step = scipy.optimize.least_squares(fixed, candidate, bounds=(lo[others], hi[others]), method="trf",
                                                    x_scale="jac", jac_sparsity=sparsity[:, others], max_nfev=40,
                                                    ftol=1e-6, xtol=1e-6)
                if best is None or step.cost < best.cost:
                    best = step
            return (2.0 * (best.cost - res.cost)) / deviance_scale, np.insert(best.x, i, v)

        ci[name] = walk_profile(est[name], se[name] / est[name], deviance_at, res.x,
                                lowest=k_min if i == 1 else 0.0)
    return PooledEstimate(b=est["b"], k_s=est["k_s"], se=se, ci95=ci, heterogeneity=heterogeneity,
                          n_trials=len(records), converged=bool(res.success), slow_error=error)


def pooled_fit(records: list[TrialRecord]) -> PooledEstimate:
    """The shared b and k_s of a subject's trials (at least MIN_TRIALS), with intervals.

    Every trial is fitted in the reaction model here, whichever model its own fit chose: it holds the free one
    (a = 0), so its interval holds whether or not the trial had a reaction. A trial's own choice cannot rule a
    small reaction out (the reaction model, three parameters more, is never more than about 6 AICc behind), and a
    reaction too small to show in one trial still biases the free model's b and k_s the same way in every
    trial, which pooling does not average out while it narrows the interval: an over-damped subject's four
    trials, each fitted free under a 10 N m fading reaction, pooled to b 369-570 for a true 319 N m s/rad.
    bench_pooled_coverage measured the choices (50 subjects a world): each trial in its own model covered
    84-100 %, the union of both 97-100 %, the reaction model in every trial 92-98 %."""
    if len(records) < MIN_TRIALS:
        raise EstimationError(f"a pooled estimate needs {MIN_TRIALS} or more accepted trials with an estimate; "
                              f"the subject has {len(records)}")
    return _fit_pooled([replace(rec, model="reaction") for rec in records])
