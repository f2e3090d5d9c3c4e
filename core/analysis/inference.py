"""The inference machinery of AnkleCam's estimates, in one place: what turns a least-squares fit of a trial (or of
a subject's trials) into standard errors, intervals and a choice of model. The models themselves (the release
model, core.analysis.release; the pooled fit, core.analysis.pooled; the output-error fit,
core.analysis.estimation) call it; nothing here knows a pendulum, and nothing formats a number for a person
(core.study.formatting does).

- Standard errors: the white-noise covariance s^2 (J^T J)^-1 (normal_pseudo_inverse for parameters the data
  cannot tell), widened, never narrowed, to a Newey-West (HAC) estimate with Bartlett weights, prewhitened by
  the residuals' AR(1) (Andrews & Monahan 1992) for the slowly varying errors video gives (hac_covariance,
  newey_west_meat).
- Model choice: AICc with an effective number of samples, n over the residuals' long-run variance factor
  (aicc, long_run_factor), so correlated errors do not make a small improvement look decisive.
- The error model: white, or white plus a slowly varying first-order Gauss-Markov part (SlowError), found by a
  likelihood ratio at 1 % (slow_error, shared_slow_error), written as an ARMA(1,1) whose inverse whitens
  residuals and Jacobians (whiten: generalised least squares by the conditional likelihood), and corrected for
  what a fit absorbs of it by indirect inference (debiased_slow_error).
- A random effect on a basis behind residuals (the release model's distortion of the angle): its variance by
  restricted maximum likelihood and its likelihood ratio (random_effect_variance).
- Intervals: profile likelihood, walked out on the log scale until the (curvature-adjusted) deviance crosses the
  chi-square(1) 95 % point (walk_profile; the model supplies the deviance); the Wald interval on the log scale
  where no profile is run (log_interval).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from core.compiled import compiled

Z95 = 1.959963984540054
CHI2_1_95 = 3.841458820694124
CHI2_2_99 = 9.21034037197618  # the slow error is modelled when it explains the residuals at the 1 % level
PROFILE_REACH = 30.0  # an interval that reaches 30x (or 1/30) of the estimate is open on that side


# --- standard errors -----------------------------------------------------------------------------------


def standard_error(variance: float) -> float:
    """sqrt of a variance; NaN (without numpy's warning) where it is not a finite non-negative number."""
    return float(math.sqrt(variance)) if np.isfinite(variance) and variance >= 0 else float("nan")


def hac_covariance(J: np.ndarray, r: np.ndarray, *, t_s: np.ndarray, n_channels: int = 1,
                   window_s: float = 1.0, pseudo_inverse: bool = False, prewhiten: bool = False) -> np.ndarray:
    """(k, k) covariance of least-squares parameters from the Jacobian J (n_channels * N, k) of the residuals
    r at the optimum: the white-noise s^2 (J^T J)^-1, each SE widened (never narrowed) to its Newey-West value
    for residuals correlated over window_s. pseudo_inverse: for a model with parameters the data cannot tell
    (they get no variance instead of making every other one undefined)."""
    n, k = J.shape
    s2 = float(r @ r) / max(n - k, 1)
    # parameters of very different sizes (radians beside N m/rad): invert with unit columns, so that a
    # pseudo-inverse drops only what the data cannot tell, not what is merely small in these units
    scale = np.linalg.norm(J, axis=0)
    scale[~(scale > 0)] = 1.0
    Js = J / scale
    try:
        inverse = np.linalg.pinv(Js.T @ Js, rcond=1e-10) if pseudo_inverse else np.linalg.inv(Js.T @ Js)
    except np.linalg.LinAlgError:
        return np.full((k, k), np.nan)
    cov = _widen_for_correlation(inverse * s2, np.ones(k, dtype=bool), Js, r, n_channels=n_channels, t_s=t_s,
                                 window_s=window_s, pseudo_inverse=pseudo_inverse, prewhiten=prewhiten)
    return cov / np.outer(scale, scale)


def normal_pseudo_inverse(J: np.ndarray) -> np.ndarray:
    """(J^T J)^+ (k, k) of a Jacobian J (N, k), inverted with unit columns (parameters of very different sizes)
    and a pseudo-inverse (a direction the data cannot tell gets no variance): times s^2, the white-noise
    covariance."""
    scale = np.linalg.norm(J, axis=0)
    scale[~(scale > 0)] = 1.0
    Js = J / scale
    return np.linalg.pinv(Js.T @ Js, rcond=1e-10) / np.outer(scale, scale)


def newey_west_meat(scores: np.ndarray, r: np.ndarray, *, lags: int, prewhiten: bool = True) -> np.ndarray:
    """(k, k) long-run covariance of per-sample scores (N, k) (Jacobian rows times residuals r (N,)), Bartlett
    weights over `lags`. prewhiten: Andrews & Monahan (1992): the scores are whitened by the residuals' AR(1)
    before the kernel estimate and recoloured after, which a persistent (slowly varying) error needs."""
    g = scores
    recolour = 1.0
    if prewhiten:
        rho = float(np.clip((r[1:] @ r[:-1]) / max(r @ r, 1e-300), 0.0, 0.97))
        g = g[1:] - rho * g[:-1]
        recolour = 1.0 / (1.0 - rho) ** 2
    part = g.T @ g
    for lag in range(1, lags + 1):
        gamma = g[lag:].T @ g[:-lag]
        part += (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    return part * recolour


def _widen_for_correlation(cov: np.ndarray, free: np.ndarray, J: np.ndarray, r: np.ndarray, *, n_channels: int,
                           t_s: np.ndarray, window_s: float = 1.0, pseudo_inverse: bool = False,
                           prewhiten: bool = False) -> np.ndarray:
    """cov: (5, 5) white-noise covariance; J: (n_channels * N, k) Jacobian of the weighted residuals r.
    prewhiten: see newey_west_meat."""
    N = len(t_s)
    if N < 10 or not np.all(np.isfinite(cov[np.ix_(free, free)])):
        return cov
    dt = float(np.median(np.diff(t_s)))
    lags = int(min(max(2, round(window_s / dt)), N // 4))
    try:
        bread = np.linalg.pinv(J.T @ J, rcond=1e-10) if pseudo_inverse else np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return cov
    k = J.shape[1]
    meat = np.zeros((k, k))
    for c in range(n_channels):
        rc = r[c * N:(c + 1) * N]
        meat += newey_west_meat(J[c * N:(c + 1) * N] * rc[:, None], rc, lags=lags, prewhiten=prewhiten)
    hac = bread @ meat @ bread * N / max(N - k, 1)
    white = cov[np.ix_(free, free)]
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.sqrt(np.maximum(1.0, np.nan_to_num(np.diag(hac) / np.diag(white), nan=1.0, posinf=1.0)))
    out = cov.copy()
    out[np.ix_(free, free)] = white * np.outer(factor, factor)
    return out


# --- model choice ---------------------------------------------------------------------------------------


def long_run_factor(r: np.ndarray, dt_s: float) -> float:
    """Long-run variance over variance of the residuals r (N,) at dt_s s a sample (Bartlett weights over 1 s,
    at most N / 4 lags): 1 for white noise."""
    lags = int(min(max(2, round(1.0 / dt_s)), len(r) // 4))
    r = r - r.mean()
    var = float(r @ r) / len(r)
    if var <= 0:
        return 1.0
    total = 1.0
    for lag in range(1, lags + 1):
        total += 2.0 * (1.0 - lag / (lags + 1.0)) * float(r[lag:] @ r[:-lag]) / len(r) / var
    return max(1.0, total)


def aicc(rss: float, n: int, n_eff: float, k: int) -> float:
    """AICc of a least-squares fit with Gaussian errors, counting n_eff independent samples."""
    return float(n_eff * math.log(max(rss / n, 1e-300)) + 2 * k + 2 * k * (k + 1) / max(n_eff - k - 1, 1.0))


# --- the error model -------------------------------------------------------------------------------------


WHITE = (0.0, 0.0)  # the error model (phi, psi) of ordinary least squares


@compiled
def _whiten_into(x, phi, psi, out):
    """x (N,) through the inverse of an ARMA(1,1) error, x_i = phi x_{i-1} + e_i + psi e_{i-1}, into out:
    e_i = x_i - phi x_{i-1} - psi e_{i-1}, from e_-1 = x_-1 = 0 (the conditional form). phi = psi = 0 is the
    identity. A missing frame is skipped, as if its neighbours were one frame apart."""
    prev_x, prev_e = 0.0, 0.0
    for i in range(x.size):
        e = x[i] - phi * prev_x - psi * prev_e
        prev_x, prev_e = x[i], e
        out[i] = e


@compiled
def _first_order_into(innovations, rho, before, out):
    """out_i = rho out_{i-1} + innovations_i from out_-1 = before: a first-order autoregression, what
    scipy.signal.lfilter([1], [1, -rho], innovations, zi=[rho * before]) gives, without importing scipy.signal
    (0.7 s of every command's start-up with scipy 1.17)."""
    prev = before
    for i in range(innovations.size):
        prev = rho * prev + innovations[i]
        out[i] = prev


def whiten(x: np.ndarray, noise) -> np.ndarray:
    """x (N,) or (N, k) (column by column) through the inverse of the ARMA(1,1) error noise = (phi, psi)."""
    x = np.asarray(x, float)
    if tuple(noise) == WHITE:
        return x.copy()
    columns = x.reshape(len(x), -1).T
    out = np.empty_like(columns)
    for j in range(columns.shape[0]):
        _whiten_into(np.ascontiguousarray(columns[j]), float(noise[0]), float(noise[1]), out[j])
    return out.T.reshape(x.shape)


def warm_up() -> None:
    """Compile (or load from numba's cache) the error model's kernels now rather than in a trial's analysis."""
    x = np.linspace(0.0, 1.0, 8)
    whiten(x, (0.5, 0.1))
    whiten(np.column_stack([x, x]), (0.5, 0.1))  # a matrix's columns are strided views: numba's second signature
    _first_order_into(x, 0.5, 0.0, np.empty(8))


SLOW_ERROR_MAX_TAU_S = 2.0  # s: an error slower than this is drift of the equilibrium, not of the markers


@dataclass(frozen=True)
class SlowError:
    """The angle's error as white noise plus a slowly varying part (a first-order Gauss-Markov process, as video
    errors from lighting, clothing and the marker's outline are): rho, the slow part's correlation from one
    sample to the next; slow_fraction, its share of the error variance; dt_s, the sample interval (s)."""

    rho: float
    slow_fraction: float
    dt_s: float

    @property
    def arma(self) -> tuple[float, float]:
        """(phi, psi) of the same error written as an ARMA(1,1) (see _whiten_into): phi = rho, and psi the
        invertible root of the MA(1) that (1 - rho L) leaves, psi / (1 + psi^2) = gamma1 / gamma0."""
        rho, f = self.rho, self.slow_fraction
        gamma0 = f * (1.0 - rho * rho) + (1.0 - f) * (1.0 + rho * rho)
        r = -rho * (1.0 - f) / gamma0 if gamma0 > 0 else 0.0
        psi = (1.0 - math.sqrt(max(1.0 - 4.0 * r * r, 0.0))) / (2.0 * r) if r != 0 else 0.0
        return (float(rho), float(psi))

    @property
    def time_constant_s(self) -> float:
        return float(-self.dt_s / math.log(self.rho)) if 0 < self.rho < 1 else 0.0

    def as_dict(self) -> dict:
        return {"slow_fraction": self.slow_fraction, "time_constant_s": self.time_constant_s}


def slow_error(r: np.ndarray, dt_s: float) -> SlowError | None:
    """The white-plus-slow error of residuals r (N,) at dt_s s a sample, by conditional least squares of its
    innovations, or None when it does not explain them better than white noise by a likelihood ratio at the
    1 % level (chi-square, 2 degrees). Only positively correlated, slower-than-a-frame errors are looked for:
    a flexible model that absorbs slow error leaves residuals that look anti-persistent, and an error model
    fitted to that would weight the slow part of the motion, where an over-damped subject's b is, many times
    over."""
    return shared_slow_error([r], [dt_s])


def shared_slow_error(pieces: list, dts_s: list) -> SlowError | None:
    """slow_error of one error process behind several records (a subject's trials: the same cameras and
    lighting): pieces, [(N_i,)] residuals, each of unit scale or scaled alike; dts_s, [s] each one's sample
    interval. Each record is whitened from its own start; one time constant (rho at the first record's
    interval) and slow fraction for all; the likelihood ratio counts every sample. None: white, as for one."""
    pieces = [np.asarray(r, float) - float(np.mean(r)) for r in pieces]
    n = sum(len(r) for r in pieces)
    total = sum(float(r @ r) for r in pieces)
    dt_s = float(dts_s[0])
    if n < 30 or not total > 0 or not all(dt > 0 for dt in dts_s):
        return None
    rho_max = math.exp(-dt_s / SLOW_ERROR_MAX_TAU_S)

    def innovations(p):
        return np.concatenate([whiten(r, SlowError(p[0] ** (dt / dt_s), p[1], dt).arma)
                               for r, dt in zip(pieces, dts_s)])

    best = None
    for start in ((0.5 * rho_max, 0.5), (0.9 * rho_max, 0.5), (0.9 * rho_max, 0.95)):
        res = scipy.optimize.least_squares(innovations, start, bounds=([0.0, 0.0], [rho_max, 1.0]),
                                           method="trf", xtol=1e-6, ftol=1e-8)
        if best is None or res.cost < best.cost:
            best = res
    if not n * math.log(total / max(2.0 * best.cost, 1e-300)) > CHI2_2_99:
        return None
    return SlowError(float(best.x[0]), float(best.x[1]), dt_s)


# the error tied to the measured value (a random effect on a smooth basis) is modelled when it explains the
# residuals at the 1 % level: its variance is on the boundary (0) under white noise, so the likelihood ratio is
# a 50:50 mixture of 0 and chi-square(1), whose 99 % point this is
CHIBAR2_1_99 = 5.411894431054342


@dataclass(frozen=True)
class RandomEffect:
    """Residuals r (N,) explained as white noise of variance sigma2 plus B u, u ~ N(0, ratio sigma2 I), for a
    basis B (N, m) (restricted likelihood: the fit's own directions projected out): ratio, tau^2 / sigma^2;
    sigma2, the white variance; deviance, twice the restricted log likelihood's gain over ratio = 0."""

    ratio: float
    sigma2: float
    deviance: float


def random_effect_variance(r: np.ndarray, basis: np.ndarray, fit_jacobian: np.ndarray, *,
                           max_sd: float = math.inf) -> RandomEffect:
    """The variance of a random effect on a basis behind residuals, by restricted maximum likelihood: r (N,), the
    residuals of a least-squares fit whose Jacobian is fit_jacobian (N, p); basis (N, m). The fit's directions are
    projected out of the basis first (what the fit absorbed of the effect is not evidence against it), and the
    restricted likelihood of N - p samples, -(N - p)/2 log RSS(g) - 1/2 log det(I + g B'B) with B the projected
    basis and RSS(g) = r' (I + g B B')^-1 r, is maximised over g = tau^2 / sigma^2 (a log grid, then refined),
    with tau at most max_sd (in r's units; sigma taken as the residuals' own SD for the bound)."""
    r = np.asarray(r, float)
    n = r.size
    scale = np.linalg.norm(fit_jacobian, axis=0)
    scale[~(scale > 0)] = 1.0
    u, sv, _ = np.linalg.svd(fit_jacobian / scale, full_matrices=False)
    q = u[:, sv > sv[0] * 1e-10] if sv.size and sv[0] > 0 else u[:, :0]
    b = basis - q @ (q.T @ basis)
    dof = n - q.shape[1]
    s, v = np.linalg.eigh(b.T @ b)
    s = np.maximum(s, 0.0)
    z2 = (v.T @ (b.T @ r)) ** 2
    rr = float(r @ r)

    def loglik(log_g: float) -> float:
        g = math.exp(log_g)
        rss = rr - g * float(np.sum(z2 / (1.0 + g * s)))
        return -0.5 * dof * math.log(max(rss, 1e-300)) - 0.5 * float(np.sum(np.log1p(g * s)))

    base = -0.5 * dof * math.log(max(rr, 1e-300))
    top = math.log(1e4)
    if math.isfinite(max_sd):
        top = min(top, math.log(max(max_sd ** 2 / max(rr / max(dof, 1), 1e-300), 2e-4)))
    grid = np.linspace(math.log(1e-4), top, 41)
    values = [loglik(x) for x in grid]
    i = int(np.argmax(values))
    best_x, best = float(grid[i]), values[i]
    if 0 < i < len(grid) - 1:
        res = scipy.optimize.minimize_scalar(lambda x: -loglik(x), bounds=(grid[i - 1], grid[i + 1]),
                                             method="bounded", options={"xatol": 1e-3})
        if -res.fun > best:
            best_x, best = float(res.x), float(-res.fun)
    g = math.exp(best_x)
    rss = rr - g * float(np.sum(z2 / (1.0 + g * s)))
    return RandomEffect(ratio=g, sigma2=max(rss, 0.0) / max(dof, 1), deviance=max(2.0 * (best - base), 0.0))


DEBIAS_DRAWS = 5  # simulated records (or subjects) per round of debiased_slow_error
DEBIAS_ROUNDS = 2
DEBIAS_SEED = 20261217  # the same draws every round and every time: a subject's figures do not change on a rerun


def slow_plus_white(rng: np.random.Generator, n: int, rho: float, slow_fraction: float) -> np.ndarray:
    """(n,) an error of unit variance: a stationary first-order process of sample-to-sample correlation rho
    carrying slow_fraction of the variance, plus white noise."""
    innovations = rng.normal(0.0, math.sqrt(slow_fraction * (1.0 - rho * rho)), n)
    first = rng.normal(0.0, math.sqrt(slow_fraction))
    slow = np.empty(n)
    _first_order_into(innovations, rho, first, slow)
    return slow + rng.normal(0.0, math.sqrt(1.0 - slow_fraction), n)


def debiased_slow_error(error: SlowError, refit, means: list, scales: list, dts_s: list) -> SlowError:
    """A slow error estimated from a fit's residuals (shared_slow_error), corrected for what the fit takes up of
    it. A trial's own parameters (release time, reaction, equilibrium, initial angle) follow the slow part of the
    error, so the residuals are the error less its slowest part: on the pooled benchmark's slowly varying
    subjects (0.3 s) the residuals gave 0.13-0.24 s, the same trials' own angle error 0.21-0.38 s, and held
    there the pooled interval covered k_s in 82 % of subjects. So the estimator is run through the whole fit on
    simulated records (indirect inference, as a parametric bootstrap's bias correction iterated): means, [(N_i,)
    rad] the fitted angles of each record (one trial's, or a subject's trials), plus an error of the record's
    scale [rad] (scales) with the candidate's time constant and slow fraction at dts_s [s] a sample;
    refit(thetas) -> the residual pieces of the same white fit to them; shared_slow_error of those. The
    candidate moves by how far the data's estimate is from the simulated estimates' mean (on the log time
    constant and the slow fraction's log-odds), DEBIAS_ROUNDS times over DEBIAS_DRAWS simulations. Simulations
    that show no slow error are left out; none left: error as it was."""
    def coordinates(e: SlowError) -> np.ndarray:
        f = min(max(e.slow_fraction, 1e-3), 1.0 - 1e-3)
        return np.array([math.log(e.time_constant_s), math.log(f / (1.0 - f))])

    if not error.rho > 0:
        return error
    observed = coordinates(error)
    candidate = observed.copy()
    for _ in range(DEBIAS_ROUNDS):
        tau_s, slow_fraction = math.exp(candidate[0]), 1.0 / (1.0 + math.exp(-candidate[1]))
        rho = math.exp(-dts_s[0] / tau_s)
        rng = np.random.default_rng(DEBIAS_SEED)
        estimates = []
        for _ in range(DEBIAS_DRAWS):
            thetas = [m + s * slow_plus_white(rng, len(m), rho ** (dt / dts_s[0]), slow_fraction)
                      for m, s, dt in zip(means, scales, dts_s)]
            found = shared_slow_error(refit(thetas), dts_s)
            if found is not None and found.rho > 0:
                estimates.append(coordinates(found))
        if not estimates:
            break
        candidate = candidate + observed - np.mean(estimates, axis=0)
    tau_s = float(np.clip(math.exp(candidate[0]), dts_s[0], SLOW_ERROR_MAX_TAU_S))
    return SlowError(math.exp(-dts_s[0] / tau_s), 1.0 / (1.0 + math.exp(-candidate[1])), dts_s[0])


# --- intervals ------------------------------------------------------------------------------------------


def walk_profile(value: float, relative_se: float, deviance_at, state, *, lowest: float = 0.0
                 ) -> tuple[float, float]:
    """The 95 % interval of a positive parameter from its profile deviance: stepped out on the log scale from
    the estimate value (the first step a quarter of relative_se, so that a wide profile is not walked out in
    steps made for a narrow one; each next 1.6x longer) until deviance_at(v, state) -> (deviance, state) (the
    state: where the previous step's re-fit ended, to start the next from) crosses the chi-square(1) 95 %
    point. A side that does not within PROFILE_REACH (or goes below lowest) is open: 0 or infinity."""
    first_step = min(max(0.015, 0.25 * relative_se), 0.1) if math.isfinite(relative_se) else 0.015
    ends = []
    for direction in (-1.0, 1.0):
        at, step, log_v, prev = state, first_step, math.log(value), (math.log(value), 0.0)
        end = 0.0 if direction < 0 else math.inf
        while abs(log_v - math.log(value)) < math.log(PROFILE_REACH):
            log_v += direction * step
            v = math.exp(log_v)
            if v < lowest:
                break
            deviance, at = deviance_at(v, at)
            if deviance >= CHI2_1_95:  # crossed: the signed root of the deviance is nearly linear in the value
                root, prev_root = math.sqrt(deviance), math.sqrt(prev[1])
                frac = (math.sqrt(CHI2_1_95) - prev_root) / max(root - prev_root, 1e-12)
                crossing = prev[0] + frac * (log_v - prev[0])
                if abs(crossing - math.log(value)) < math.log(PROFILE_REACH):  # else open on that side
                    end = math.exp(crossing)
                break
            prev = (log_v, max(deviance, 0.0))
            step *= 1.6
        ends.append(end)
    return (float(ends[0]), float(ends[1]))


def log_interval(value: float, se: float) -> tuple[float, float]:
    """95 % interval of a positive quantity on the log scale; a symmetric one when it is not positive."""
    if not (np.isfinite(value) and np.isfinite(se)):
        return (float("nan"), float("nan"))
    if value <= 0:
        return (value - Z95 * se, value + Z95 * se)
    f = math.exp(min(Z95 * se / value, 700.0))  # an SE hundreds of times the value: an interval of (0, inf)
    return (value / f, value * f)
