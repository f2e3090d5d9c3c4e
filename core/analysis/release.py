"""The release modelled instead of skipped: b and k_s from the release on, with the subject's own reaction.

At the release the experimenter's hold is gone at once, but the subject's own torque against it fades over a
reaction time. From the release on (eq. 7 with an input):

    I theta'' + b theta' + k_s (theta - theta_f) = u(t),   u(t) = a              for t - t0 <  d
                                                           u(t) = a_f e^-(t-t0-d)/T  after,

a held-then-fading reaction torque: a step of size a (N m) held for d s, then fading with time constant T s from
a_f N m, its own amplitude of either sign (a_f = a: the torque held, then fading; a_f of the other sign: a push and
a pull after it, which with a_f tied to a read as extra damping, b a third too high in such scenes of the
independent generator). T -> 0 is a step that ends at d (a reaction time), d = 0 an exponential fade, a = a_f = 0
no reaction at all (the "free" model, eq. 7 from the release). The held body is still and a velocity cannot jump,
so the motion starts from rest (omega0 = 0); before the release the model is the held angle, and the release time
t0 is a parameter too. Both models are fitted to the same samples, from a little before the release to the end of
the recoil, by variable projection: for given (b, k_s, t0, d, T) the response is linear in (theta0 - theta_f,
theta_f, a, a_f), solved exactly, and a bounded least-squares search runs over the nonlinear five (three for the
free model), from a grid of starts. The reaction is the subject's own torque, so it is bounded by what a standing
subject can add at the ankle: |a|, |a_f| <= m g REACTION_LEVER_M (the centre of pressure moved the length of a
large adult's foot).

Near critical damping a fading push and a stiffer, more damped body explain one record nearly alike: the
reaction model's cost has more than one valley. So its search is global over the reaction's hold and fade: the
cost on an (omega_n, zeta) grid times a (hold, fade) grid (SHAPE_GRID; one compiled pass), whose local minima
over (omega_n, zeta) are each refined beside the best starts; every distinct optimum is kept (ModelFit.valleys).
Each step of a profile starts from every valley and every shape of the grid, the profile is walked out from every
valley the data do not exclude (its deviance under the chi-square(1) 95 % point), and the interval spans them
all; a trial with two such readings is poorly determined, and says which (ReleaseEstimate.ambiguity).

Which model: AICc with one effective number of samples for all three (n over the reaction model's residual
long-run variance factor, so correlated video errors do not make a tiny improvement look decisive). "reaction" is
the fade tied to the hold (a_f = a), "reaction_freed" the fade with its own amplitude; the freed fade is weighed
only where the data rule the tied fade out (10 AICc behind it: a push and a pull after it; below that its extra
freedom, searched over every shape, took noise for a kick or a pull at the subject's largest torque far more often
than the nominal tests allow). The models used: the reaction model (it holds the free one, a = 0, so its interval
holds with or without a reaction), or the freed fade in its place where it is weighed (beside it under a slowly
varying error or a distortion, where the AICc says less), and the free model as well when it has the lower AICc
than these (under a slowly varying error, unless it is 10 AICc behind the best). The reported b and k_s are the
Akaike-weighted average over the models used, their standard errors Buckland's model-averaged ones (each model's
own, from the Jacobian at the optimum widened by a prewhitened Newey-West estimate over 2 s, with the spread
between the models added), and their 95 % intervals the profile likelihoods (profile_interval) united over the same
models.

The error: white, unless the residuals show a slowly varying part as well (slow_error, a likelihood ratio at
1 %); then both models are fitted again with that error's two parameters beside their own, by least squares of
the residuals whitened by it (its conditional likelihood), and the profiles re-fit them too. Modelling that
error may widen an interval, never narrow it: the white model's interval is kept inside the reported one.

A video's angle carries an error that is a function of the angle itself as well (MJPG moves a marker's centroid
by a function of its place on the block grid, which the swing revisits): when the residuals show it (a
restricted likelihood ratio at 1 %), the profiles allow for it, a distortion on a smooth basis in theta re-fitted
under its prior at every step (ThetaDistortion); the estimate is not moved by it and the interval only widens.
The statistics (HAC, AICc, the slow-error model, the profile walk) are core.analysis.inference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.interpolate

from core.analysis import trust_region
from core.analysis.inference import CHI2_1_95, CHIBAR2_1_99, SLOW_ERROR_MAX_TAU_S, WHITE, Z95, SlowError, \
    _whiten_into, aicc, hac_covariance, long_run_factor, normal_pseudo_inverse, random_effect_variance, \
    slow_error, standard_error, walk_profile, whiten
# re-exported: modules and tests that import the inference machinery from here keep working
from core.analysis.inference import PROFILE_REACH, debiased_slow_error, log_interval, shared_slow_error, \
    slow_plus_white  # noqa: F401
from core.analysis.pendulum import G_M_S2, free_response, transition_terms
from core.analysis.responses import transition_terms_into
from core.compiled import compiled
from core.analysis.terms import REACTION_LEVER_M, RELEASE_MODELS, max_reaction_nm  # noqa: F401 (the bound, here too)
from core.errors import EstimationError

# "reaction": the fade starting where the hold ends (a_f = a); "reaction_freed": the fade's amplitude its own, of
# either sign (a push and a pull after it), used beside it when the data ask for it (fit_from_release)
MODELS = RELEASE_MODELS


def _has_reaction(model: str) -> bool:
    return model in ("reaction", "reaction_freed")
MAX_HOLD_S = 0.6  # a reaction held longer than this is no reaction to a release
FADE_RANGE_S = (0.01, 1.5)
MIN_OMEGA_N = 0.15  # rad/s: a natural period over 40 s is no standing subject's (and no record tells it)
POORLY_DETERMINED_HALF_WIDTH = 0.25  # of the value: a 95 % interval wider than +-25 % is poorly determined
# AICc above the best: the reaction model is used within it, and under a slowly varying error the free model
MODEL_DELTA_KEPT = 10.0
HAC_WINDOW_S = 2.0  # s: the Newey-West window of the covariance's widening for correlated residuals
RESONANCE_MARGIN = 1e-5  # |D| / (I l^2 + |b| l + k_s) below this the fade matches a double pole too closely


@compiled(error_model="numpy")
def _pole_and_fade(pole, fade_rate, since_s):
    """The convolution of e^{r s} with e^{-l s}: (e^{r s} - e^{-l s}) / (r + l), pole r, fade rate l, at
    since_s >= 0 (a scalar), written as s e^{max(r, -l) s} (1 - e^{-|x|}) / |x|, x = (r + l) s, so that it
    neither cancels as r -> -l (the fade meeting the pole) nor overflows."""
    y = abs((pole + fade_rate) * since_s)
    ratio = -math.expm1(-y) / y if y > 1e-12 else 1.0 - 0.5 * y
    return since_s * math.exp(max(pole, -fade_rate) * since_s) * ratio


def reaction_response(t_s: np.ndarray, b: float, k_s: float, inertia: float, hold_s: float, fade_s: float
                      ) -> np.ndarray:
    """theta (N,) rad at t_s (s from the release, >= 0) driven by 1 N m of held-then-fading reaction torque,
    from rest at the equilibrium, in closed form (to 1e-10 of the response; the fine-grid convolution it
    replaced was 1e-3 off). While the torque is held (s < d) it is the step response; after it, the free motion
    from the state reached at d plus the fade's response from rest (_fade_into)."""
    s = np.ascontiguousarray(t_s, dtype=float)
    ec, es = transition_terms(s, k_s / inertia, b / inertia)
    theta = np.empty_like(s)
    _reaction_into(s, ec, es, float(b), float(k_s), float(inertia), float(hold_s), float(fade_s), theta)
    return theta


@compiled(error_model="numpy")
def _reaction_into(s, ec, es, b, k_s, inertia, hold_s, fade_s, theta):
    """reaction_response into theta (N,), with the transition terms ec, es (N,) at s already known (the design
    needs them too)."""
    faded = np.empty_like(theta)
    _reaction_parts_into(s, ec, es, b, k_s, inertia, hold_s, fade_s, theta, faded)
    for i in range(s.size):
        theta[i] += faded[i]


@compiled(error_model="numpy")
def _reaction_parts_into(s, ec, es, b, k_s, inertia, hold_s, fade_s, held, faded):
    """The reaction's two parts into held and faded (N,): theta driven by 1 N m held for hold_s s and nothing
    after it (the step response, then the free motion from the state reached at d), and by a fade e^-(s-d)/T
    N m from d on, from rest (_fade_into; 0 before d). Their sum is reaction_response."""
    a, c = k_s / inertia, b / inertia
    rate = 1.0 / max(fade_s, 1e-6)
    after = np.flatnonzero(~(s < hold_s))
    for i in range(s.size):
        if s[i] < hold_s:
            held[i] = (1.0 - ec[i] - 0.5 * c * es[i]) / k_s  # the step response
            faded[i] = 0.0
    if after.size == 0:
        return
    d = max(hold_s, 0.0)
    ec_d, es_d = np.empty(1), np.empty(1)
    transition_terms_into(np.array([d]), a, c, ec_d, es_d)
    theta_d, omega_d = (1.0 - ec_d[0] - 0.5 * c * es_d[0]) / k_s, es_d[0] / inertia
    sigma = s[after] - d
    ec_s, es_s = np.empty_like(sigma), np.empty_like(sigma)
    transition_terms_into(sigma, a, c, ec_s, es_s)
    forced = np.empty_like(sigma)
    if not _fade_into(sigma, ec_s, es_s, b, k_s, inertia, rate, forced):
        # the fade meets a double pole (0/0 in every closed form): the response is smooth in the fade rate,
        # so the means of rates either side, at eps and 2 eps, extrapolated to eps = 0 (error ~ eps^4)
        forced[:] = np.nan
        sides = np.empty((4, sigma.size))
        for eps in (3e-3, 1e-2, 3e-2):
            ok = True
            for side, f in enumerate((-1.0, 1.0, -2.0, 2.0)):
                ok = ok and _fade_into(sigma, ec_s, es_s, b, k_s, inertia, rate * (1.0 + f * eps), sides[side])
            if ok:
                forced[:] = (4.0 * (sides[0] + sides[1]) - (sides[2] + sides[3])) / 6.0
                break
    for j in range(after.size):
        held[after[j]] = ec_s[j] * theta_d + es_s[j] * (0.5 * c * theta_d + omega_d)
        faded[after[j]] = forced[j]


def reaction_parts(t_s: np.ndarray, b: float, k_s: float, inertia: float, hold_s: float, fade_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(held, faded), each (N,) rad at t_s (s from the release, >= 0): the responses to 1 N m held for hold_s s
    and to 1 N m fading from hold_s on (_reaction_parts_into); the model's reaction is a times the first plus
    a_fade times the second."""
    s = np.ascontiguousarray(t_s, dtype=float)
    ec, es = transition_terms(s, k_s / inertia, b / inertia)
    held, faded = np.empty_like(s), np.empty_like(s)
    _reaction_parts_into(s, ec, es, float(b), float(k_s), float(inertia), float(hold_s), float(fade_s), held, faded)
    return held, faded


@compiled(error_model="numpy")
def _bounded_lstsq(A, target, max_reaction, coef):
    """coef (p,) = argmin |A coef - target| (A (N, p)) with |coef[j]| <= max_reaction for j >= 2 (the reaction's
    amplitudes): the unbounded solve, then the amplitude furthest beyond the bound put on it and the others
    solved again, until none is beyond it (an active set that only grows: the bounded optimum where the
    amplitudes' columns are not strongly confounded)."""
    rcond = 2.220446049250313e-16 * A.shape[0]  # numpy's rcond=None
    coef[:] = np.linalg.lstsq(A, target, rcond)[0]
    p = coef.size
    fixed = np.zeros(p, dtype=np.bool_)
    for _ in range(p - 2):
        worst, over = -1, 0.0
        for j in range(2, p):
            if not fixed[j] and abs(coef[j]) - max_reaction > over:
                worst, over = j, abs(coef[j]) - max_reaction
        if worst < 0:
            return
        fixed[worst] = True
        coef[worst] = max_reaction if coef[worst] > 0 else -max_reaction
        free = np.flatnonzero(~fixed)
        rest = target.copy()
        for j in range(p):
            if fixed[j]:
                rest -= coef[j] * A[:, j]
        sub = np.empty((A.shape[0], free.size))
        for m in range(free.size):
            sub[:, m] = A[:, free[m]]
        solved = np.linalg.lstsq(sub, rest, rcond)[0]
        for m in range(free.size):
            coef[free[m]] = solved[m]


@compiled(error_model="numpy")
def _fade_into(sigma, ec, es, b, k_s, inertia, rate, out):
    """theta (N,) rad at sigma (s >= 0) driven by e^{-rate sigma} N m from rest, into out; ec, es: the
    transition terms at sigma. For two distinct real poles r1, r2 the modal sum (phi(r1) - phi(r2)) /
    (I (r1 - r2)) with phi the pole's convolution with the fade (_pole_and_fade), exact also where the fade
    rate meets one pole; otherwise (complex or nearly equal poles) the particular solution C e^{-rate sigma},
    C = 1 / (I rate^2 - b rate + k_s), plus the free motion that starts it from rest. False (out untouched)
    where C's denominator vanishes (the fade meeting a double pole)."""
    a, c = k_s / inertia, b / inertia
    delta = 0.25 * c * c - a
    root = math.sqrt(delta) if delta > 0 else 0.0
    if root * max(sigma.max(), 1e-3) > 1e-2:
        r1, r2 = -0.5 * c + root, -0.5 * c - root
        for i in range(sigma.size):
            out[i] = (_pole_and_fade(r1, rate, sigma[i]) - _pole_and_fade(r2, rate, sigma[i])) / (inertia * (r1 - r2))
        return True
    denom = inertia * rate * rate - b * rate + k_s
    if abs(denom) < RESONANCE_MARGIN * (inertia * rate * rate + abs(b) * rate + abs(k_s)):
        return False
    C = 1.0 / denom
    for i in range(sigma.size):  # particular + free from (-C, rate C)
        out[i] = C * (math.exp(-rate * sigma[i]) - ec[i] + es[i] * (rate - 0.5 * c))
    return True


DISTORTION_KNOT_STEP_RAD = math.radians(0.5)
# the distortion's smooth part over the record's whole range (a polynomial of up to this degree in theta) is left
# out: a gain that bends over the swing is indistinguishable from the dynamics in one record (with only the
# constant and linear parts left out, or up to degree 3, the intervals of 3 of 4 rendered scenes were open), and
# MJPG's error is not one: it repeats with the block grid (8 and 16 px, 2-4 degrees of sway at these cameras)
DISTORTION_SMOOTH_DEGREE = 5
# rad: the largest SD of a distortion coefficient (an RMS distortion of the angle of about two thirds of it):
# MJPG moves a marker's centroid by 0.1-0.15 px, which at a few pixels per degree of sway is 0.2-0.8 mrad of
# theta (measured against the independent generator's truth, the part a spline in theta explains). One record
# cannot tell its distortion from its dynamics, so the restricted likelihood's estimate is held to this
DISTORTION_MAX_SD_RAD = 1.0e-3


@dataclass(frozen=True)
class ThetaDistortion:
    """An error of the measured angle that is a function of the angle itself: theta_measured = theta(t) +
    columns.T @ u + white noise, u ~ N(0, tau_rad^2 I). Video gives it: a marker's centroid under MJPG is off
    by a function of its place on the 8x8 / 16x16 block grid (0.1-0.15 px), and in a sway the marker's place is
    a function of theta, so the error comes back whenever the swing does (neither white nor slowly varying in
    time). columns: (m, N) cubic B-splines in the fitted angle (distortion_basis); sigma_rad, the white
    error's SD beside it; deviance, the restricted likelihood ratio that switched it on. In a fit's profiles u is
    concentrated out (variable projection) under its prior, ridge^2 |u|^2 beside the RSS (_solve_into)."""

    columns: np.ndarray = field(repr=False)
    tau_rad: float
    sigma_rad: float
    deviance: float
    ridge: float = 0.0  # the prior's rows' weight in a fit's residual (_with_distortion)

    def as_dict(self) -> dict:
        return {"tau_mrad": 1e3 * self.tau_rad, "white_mrad": 1e3 * self.sigma_rad, "functions": int(len(self.columns)),
                "knot_step_deg": math.degrees(DISTORTION_KNOT_STEP_RAD), "deviance": self.deviance}


def distortion_basis(theta: np.ndarray, knot_step_rad: float = DISTORTION_KNOT_STEP_RAD,
                     smooth_degree: int = DISTORTION_SMOOTH_DEGREE) -> np.ndarray:
    """(m, N) cubic B-splines of the angle theta (N,) rad, knots knot_step_rad apart over its range,
    less their least-squares projection on the polynomials in theta up to smooth_degree (the cubics are in the
    splines' span, so m - 4 directions are left); (0, N) where there are smooth_degree + 1 splines or fewer (a
    range of at most 3 knot steps at degree 5: nothing of a block-grid scale to tell)."""
    theta = np.asarray(theta, float)
    lo, hi = float(theta.min()), float(theta.max())
    spans = int(math.ceil((hi - lo) / knot_step_rad))
    if spans + 3 <= smooth_degree + 1:
        return np.empty((0, theta.size))
    pad = 1e-9 + 0.5 * (spans * knot_step_rad - (hi - lo))
    inner = np.linspace(lo - pad, hi + pad, spans + 1)
    knots = np.r_[[inner[0]] * 3, inner, [inner[-1]] * 3]
    b = scipy.interpolate.BSpline.design_matrix(theta, knots, 3).toarray()
    x = (theta - 0.5 * (lo + hi)) / max(hi - lo, 1e-12)
    smooth = np.column_stack([x ** j for j in range(smooth_degree + 1)])
    b = b - smooth @ np.linalg.lstsq(smooth, b, rcond=None)[0]
    return np.ascontiguousarray(b.T)


def find_distortion(t, theta, inertia, fit: "ModelFit", release_range_s) -> "ThetaDistortion | None":
    """The ThetaDistortion behind a fit's (white-error) residuals, or None when its restricted likelihood ratio
    (random_effect_variance, the fit's own directions projected out; its SD held to DISTORTION_MAX_SD_RAD) is
    under the 1 % point: t, theta (N,) the fitted samples."""
    # the basis at the fitted angle, not the measured one: splines of the measured angle carry its own white
    # error, and their correlation with it switched the distortion on in 83 of 200 white-noise records (3 of 200
    # at the fitted angle)
    columns = distortion_basis(fit.theta_model)
    if len(columns) == 0:
        return None
    effect = random_effect_variance(fit.theta_model - theta, columns.T, _jacobian(t, inertia, fit.params,
                                                                                   release_range_s),
                                    max_sd=DISTORTION_MAX_SD_RAD)
    if not (effect.deviance > CHIBAR2_1_99 and effect.sigma2 > 0):
        return None
    sigma = math.sqrt(effect.sigma2)
    return ThetaDistortion(columns=columns, tau_rad=sigma * math.sqrt(effect.ratio), sigma_rad=sigma,
                           deviance=float(effect.deviance))


def _with_distortion(fit: "ModelFit", distortion: ThetaDistortion) -> "ModelFit":
    """The fit, its profiles to allow for the distortion: its prior's weight (ridge) the fit's residual SD (of the
    whitened residuals under a slow error) over tau_rad, the generalised least-squares criterion times the
    residual variance."""
    s = math.sqrt(fit.rss / max(fit.n - len(fit.params), 1))
    return replace(fit, distortion=replace(distortion, ridge=s / distortion.tau_rad))


@dataclass(frozen=True)
class ModelFit:
    """One release model fitted. params: theta0, b, k_s, theta_f, t_release_s[, reaction_nm, reaction_fade_nm,
    hold_s, fade_s] (the reaction held at reaction_nm N m for hold_s s, then fading from reaction_fade_nm);
    cov: (p, p) in the same order (HAC-widened); theta_model: (N,) at the fitted samples."""

    model: str
    params: dict
    cov: np.ndarray = field(repr=False)
    rss: float = 0.0
    n: int = 0
    n_eff: float = 0.0
    aicc: float = 0.0
    theta_model: np.ndarray = field(default=None, repr=False)
    converged: bool = True
    widening: dict = field(default_factory=dict)  # per parameter: HAC variance over white-noise variance
    # the white-plus-slow error fitted with the model (None: white, ordinary least squares); rss is then of the
    # residuals whitened by it
    slow_error: "SlowError | None" = None
    max_reaction_nm: float = math.inf  # the bound the reaction was fitted under (max_reaction_nm())
    # every distinct local optimum the global search found, lowest first: (rss, nonlinear parameters (_nonlinear's
    # order)); the first is this fit's own. Near critical damping a fading push and a stiffer, more damped body
    # can explain one record equally well: two valleys, and the intervals span every one the data do not exclude
    valleys: tuple = field(default=(), repr=False)
    distortion: ThetaDistortion | None = field(default=None, repr=False)  # allowed for in the profiles

    def se(self, name: str) -> float:
        i = list(self.params).index(name)
        return standard_error(self.cov[i, i])


@compiled(error_model="numpy")
def _solve_into(t, theta, inertia, b, k_s, t_release, hold_s, fade_s, reaction, phi, psi, max_reaction, extra, ridge,
                coef, residual):
    """The variable projection's inner solve, into coef (2, 3 or 4,) and residual (N,): the columns of the linear
    part are theta0 - theta_f, theta_f[, a[, a_fade]] (the reaction held at a, then fading from a, or from its own
    a_fade: two amplitudes, _reaction_parts_into), with |a|, |a_fade| <= max_reaction (N m; _bounded_lstsq). The
    held body is still when it is let go, and a velocity cannot jump, so the motion starts from rest: omega0 = 0 (a
    free initial velocity would mimic the reaction's push and confound it with b and k_s). phi, psi: the error's
    ARMA(1,1) (0, 0: white); the columns and the angle are whitened by it before the solve (generalised least
    squares) and the residual is the whitened one. extra (m, N): a distortion's columns C (ThetaDistortion; m = 0
    without one), whitened alike, its coefficients w concentrated out under the prior ridge^2 |w|^2: min over w of
    |r - C w|^2 + ridge^2 |w|^2 is r' M r with M = I - C (C'C + ridge^2)^-1 C', so the columns and the angle go
    through M's square root (I - V diag(1 - ridge / sqrt(s^2 + ridge^2)) V', C = V S U' its SVD) and the residual's
    squares sum to the penalised RSS. False when a column is not finite (a system so stiff its response overflows:
    far from any fit)."""
    since = np.maximum(t - t_release, 0.0)
    a, c = k_s / inertia, b / inertia
    ec, es = np.empty_like(since), np.empty_like(since)
    transition_terms_into(since, a, c, ec, es)
    design = np.empty((coef.size, since.size))  # column j is design[j]: the transpose is Fortran-ordered
    design[0] = ec + 0.5 * c * es  # the response to a unit displacement, from rest
    design[1] = 1.0
    if reaction and coef.size == 4:
        _reaction_parts_into(since, ec, es, b, k_s, inertia, hold_s, fade_s, design[2], design[3])
    elif reaction:
        _reaction_into(since, ec, es, b, k_s, inertia, hold_s, fade_s, design[2])
    if not np.all(np.isfinite(design)):
        return False
    target = theta
    white = phi == 0.0 and psi == 0.0
    if not white:
        for j in range(coef.size):
            _whiten_into(design[j].copy(), phi, psi, design[j])
        target = np.empty_like(theta)
        _whiten_into(theta, phi, psi, target)
    m = extra.shape[0]
    if m > 0:
        columns = extra.copy()
        if not white:
            for j in range(m):
                _whiten_into(extra[j], phi, psi, columns[j])
        # M's square root through C's Gram matrix (m x m; C' C = U S^2 U'): I - C K C' with
        # K = U diag((1 - ridge / sqrt(s^2 + ridge^2)) / s^2) U', a quarter of an SVD's time
        s2, u = np.linalg.eigh(columns @ columns.T)
        scale = np.zeros(m)
        for j in range(m):
            if s2[j] > 1e-12 * s2[m - 1]:
                scale[j] = (1.0 - ridge / math.sqrt(s2[j] + ridge * ridge)) / s2[j]
        k = (u * scale) @ u.T
        target = target - columns.T @ (k @ (columns @ target))
        for j in range(coef.size):
            design[j] = design[j] - columns.T @ (k @ (columns @ design[j]))
    A = design.T
    _bounded_lstsq(np.ascontiguousarray(A), target, max_reaction, coef)
    residual[:] = A @ coef - target
    return True


def _solve(t, theta, inertia, q, model, noise=WHITE, max_reaction_nm=math.inf, distortion=None):
    """q: (b, k_s, t_release[, hold_s, fade_s]); before the release the body is held at theta0. noise: the
    error's (phi, psi), see _whiten_into; max_reaction_nm: the bound on the reaction a; distortion: a
    ThetaDistortion of the measured angle concentrated out under its prior, or None. Returns the linear part's
    coefficients (2, 3, or 4 for "reaction_freed") and the (whitened) residual (N,) (NaN and ones far from any
    fit)."""
    reaction = _has_reaction(model)
    theta = np.ascontiguousarray(theta, dtype=float)
    extra, ridge = (distortion.columns, distortion.ridge) if distortion is not None else (_NO_COLUMNS, 0.0)
    coef, residual = np.empty((4 if model == "reaction_freed" else 3) if reaction else 2), np.empty_like(theta)
    try:
        ok = _solve_into(np.ascontiguousarray(t, dtype=float), theta, float(inertia), float(q[0]), float(q[1]),
                         float(q[2]), float(q[3]) if reaction else 0.0, float(q[4]) if reaction else 1.0, reaction,
                         float(noise[0]), float(noise[1]), float(max_reaction_nm), extra, float(ridge), coef,
                         residual)
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        return np.full(coef.size, np.nan), np.ones_like(theta)
    return coef, residual


_NO_COLUMNS = np.empty((0, 1))


def warm_up() -> None:
    """Compile (or load from numba's cache) the release model's kernels now rather than on the first trial."""
    t = np.linspace(-0.2, 3.0, 40)
    theta = np.exp(-t * t)
    for q, model in (([20.0, 300.0, 0.0], "free"), ([20.0, 300.0, 0.0, 0.1, 0.2], "reaction")):
        _solve(t, theta, 70.0, q, model)
    reaction_response(t[t >= 0], 20.0, 300.0, 70.0, 0.1, 0.2)
    _valley_starts(t, theta, 70.0, 3.0, float(t[1] - t[0]), 0.0, (-0.1, 0.1), 200.0)


def _full_params(q, coef, model) -> dict:
    p = {"theta0": coef[0] + coef[1], "b": q[0], "k_s": q[1], "theta_f": coef[1], "t_release_s": q[2]}
    if model == "reaction_freed":
        p.update({"reaction_nm": coef[2], "reaction_fade_nm": coef[3], "hold_s": q[3], "fade_s": q[4]})
    elif model == "reaction":
        p.update({"reaction_nm": coef[2], "hold_s": q[3], "fade_s": q[4]})
    return {k: float(v) for k, v in p.items()}


def _model_theta(t, inertia, p: dict) -> np.ndarray:
    since = np.maximum(t - p["t_release_s"], 0.0)
    theta, _ = free_response(since, p["theta0"], 0.0, p["b"], p["k_s"], inertia, p["theta_f"])
    if "reaction_nm" in p:
        held, faded = reaction_parts(since, p["b"], p["k_s"], inertia, p["hold_s"], p["fade_s"])
        theta = theta + p["reaction_nm"] * held + p.get("reaction_fade_nm", p["reaction_nm"]) * faded
    return theta


def _bounds(inertia: float, model: str, release_range_s, slow_dt_s: float | None = None) -> tuple[list, list]:
    """Bounds of the nonlinear parameters (b, k_s, t_release[, hold_s, fade_s][, rho, slow_fraction]); the
    slow error's two when slow_dt_s (its sample interval) is given."""
    k_min = MIN_OMEGA_N ** 2 * inertia  # below it k_s trades against theta_f without bound
    if _has_reaction(model):
        lo, hi = ([-np.inf, k_min, release_range_s[0], 0.0, FADE_RANGE_S[0]],
                  [np.inf, np.inf, release_range_s[1], MAX_HOLD_S, FADE_RANGE_S[1]])
    else:
        lo, hi = [-np.inf, k_min, release_range_s[0]], [np.inf, np.inf, release_range_s[1]]
    if slow_dt_s is not None:
        lo, hi = lo + [0.0, 0.0], hi + [math.exp(-slow_dt_s / SLOW_ERROR_MAX_TAU_S), 1.0]
    return lo, hi


def _nonlinear(fit: "ModelFit") -> np.ndarray:
    """The fit's nonlinear parameters in _bounds' order, the slow error's last when it has one."""
    p = fit.params
    q = [p["b"], p["k_s"], p["t_release_s"]]
    if _has_reaction(fit.model):
        q += [p["hold_s"], p["fade_s"]]
    if fit.slow_error is not None:
        q += [fit.slow_error.rho, fit.slow_error.slow_fraction]
    return np.array(q, float)


def _residual(t, theta, inertia, q, model, slow_dt_s, max_reaction_nm, distortion=None):
    """The (whitened) residual at the nonlinear parameters q (_bounds' order), a distortion concentrated out when
    one is given."""
    if slow_dt_s is None:
        return _solve(t, theta, inertia, q, model, max_reaction_nm=max_reaction_nm, distortion=distortion)[1]
    m = len(q) - 2
    return _solve(t, theta, inertia, q[:m], model, SlowError(q[m], q[m + 1], slow_dt_s).arma, max_reaction_nm,
                  distortion)[1]


_ROOT_EPS = float(np.finfo(float).eps) ** 0.5  # scipy's relative step for '2-point' differences


class _ForwardDifferences:
    """Residuals (fun) and their Jacobian (jac) for trust_region.least_squares (scipy's trf, compiled), the
    Jacobian by scipy's own '2-point' rule step for step (the same steps, turned or shortened at the bounds as
    scipy's _adjust_scheme_to_bounds does, the same column order and memory layout), so a fit ends exactly where
    scipy's would, without approx_derivative's per-call work (about a tenth of a trial's analysis). The residual
    at x comes from fun's last call there (least_squares evaluates a point before its Jacobian). lo, hi: (n,)
    bounds."""

    def __init__(self, residuals, lo, hi):
        self._residuals, self._lo, self._hi = residuals, np.asarray(lo, float), np.asarray(hi, float)
        self._x = self._args = self._f = None

    def fun(self, x, *args):
        f = self._residuals(x, *args)
        self._x, self._args, self._f = np.array(x, float), args, f
        return f

    def jac(self, x, *args):
        x = np.asarray(x, float)
        known = self._x is not None and self._args == args and np.array_equal(x, self._x)
        f0 = self._f if known else self._residuals(x, *args)
        h = _ROOT_EPS * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
        below, above = x - self._lo, self._hi - x
        fits = np.abs(h) <= np.maximum(below, above)
        h = np.where((((x + h) < self._lo) | ((x + h) > self._hi)) & fits, -h, h)
        h = np.where(~fits & (above >= below), above, h)
        h = np.where(~fits & (above < below), -below, h)
        jac_t = np.empty((x.size, np.size(f0)))
        for i in range(x.size):
            x1 = x.copy()
            x1[i] = x[i] + h[i]
            jac_t[i] = (self._residuals(x1, *args) - f0) / ((x[i] + h[i]) - x[i])
        return jac_t.T


REFINED_STARTS = 3
# scipy's default is 100 per parameter; an over-damped trial at the paper's noise walks a long, flat ridge (b and
# k_s growing together) before it converges, and open intervals there are an answer where a refusal is none
FIT_EVALUATIONS_PER_PARAMETER = 400


def profile_interval(t, theta, inertia, fit: "ModelFit", name: str, *, release_range_s) -> tuple[float, float]:
    """95 % profile-likelihood interval of b or k_s in one model: where the deviance (RSS - RSS_min) / (s^2 c),
    with every other parameter re-fitted, stays under the chi-square(1) 95 % point. s^2 is the residual
    variance and c the parameter's own HAC widening (its sandwich variance over the white-noise one), so the
    profile's curvature matches the variance that allows for correlated residuals (a curvature-adjusted
    profile, as Chandler & Bate 2007 adjust composite likelihoods), walked out by walk_profile. A fit with a
    distortion (ThetaDistortion) re-fits it at every step too, under its prior, against the same RSS_min (the
    fit's own, without it): a value is excluded only where no distortion the prior allows makes it explain the
    record as well as the optimum does, so the interval holds the one without the distortion and the distortion
    model's own."""
    index = {"b": 0, "k_s": 1}[name]
    q_hat = _nonlinear(fit)
    value = q_hat[index]
    if not value > 0:
        se = fit.se(name)
        return (value - Z95 * se, value + Z95 * se)
    slow_dt_s = fit.slow_error.dt_s if fit.slow_error is not None else None
    lo_all, hi_all = _bounds(inertia, fit.model, release_range_s, slow_dt_s)
    lo_o = [v for i, v in enumerate(lo_all) if i != index]
    hi_o = [v for i, v in enumerate(hi_all) if i != index]
    rss_min = fit.rss
    scale = rss_min / max(fit.n - len(fit.params), 1) * fit.widening.get(name, 1.0)

    def residuals(o, v):
        # np.insert's generality cost a tenth of a profile's time: it runs once per residual
        return _residual(t, theta, inertia, np.concatenate((o[:index], (v,), o[index:])), fit.model, slow_dt_s,
                         fit.max_reaction_nm, fit.distortion)

    valley_others = [np.delete(q, index) for _, q in fit.valleys[1:]]

    def deviance_at(v, q_start):
        # a reaction's hold and fade trade against b, k_s and the release time: the profile has other valleys
        # than the one it walks along, so each step starts from every valley the fit found and tries every
        # shape of the reaction's global grid as well
        starts = [np.delete(q_start, index), np.delete(q_hat, index)] + valley_others
        if _has_reaction(fit.model):  # hold and fade are 2 and 3 of the others
            starts += [np.concatenate([np.delete(q_start, index)[:2], [d, T], np.delete(q_start, index)[4:]])
                       for d, T in SHAPE_GRID]
        starts = [np.clip(o, np.array(lo_o) + 1e-9, np.array(hi_o) - 1e-9) for o in starts]
        costs = [float(np.sum(residuals(o, v) ** 2)) for o in starts]
        order = [int(i) for i in np.argsort(costs)]
        # the two lowest distinct starts refined (the other valley, at twice the cost); a start within
        # VALLEY_SEPARATION of the lowest in every parameter would end where it does
        picked = [order[0]] + [i for i in order[1:] if not np.allclose(starts[i], starts[order[0]],
                                                                        rtol=VALLEY_SEPARATION, atol=1e-9)][:1]
        best = None
        for i in picked:
            # the deviance needs the RSS to a small part of s^2, about 1/n of it: 1e-6 is ample
            steps = _ForwardDifferences(residuals, lo_o, hi_o)
            res = trust_region.least_squares(lambda o: steps.fun(o, v), lambda o: steps.jac(o, v), starts[i], lo_o,
                                             hi_o, max_nfev=25, ftol=1e-6, xtol=1e-6)
            if best is None or res.cost < best.cost:
                best = res
        return (2.0 * float(best.cost) - rss_min) / scale, np.insert(best.x, index, v)

    # walked out from the fit's own optimum and from every other valley the data do not exclude: the interval
    # spans them all
    ends = []
    for q in [q_hat] + [q for q in valleys_not_excluded(fit, name)[1:] if q[index] > 0]:
        ends.append(walk_profile(q[index], fit.se(name) / value, deviance_at, q,
                                 lowest=lo_all[1] if index == 1 else 0.0))
    return (min(e[0] for e in ends), max(e[1] for e in ends))


def valleys_not_excluded(fit: "ModelFit", name: str) -> list:
    """The nonlinear parameters (_nonlinear's order) of the fit's own optimum and of every other valley whose
    deviance for b or k_s (name; profile_interval's scale) is under the chi-square(1) 95 % point: readings of the
    record the data do not exclude."""
    rss_min = fit.valleys[0][0] if fit.valleys else fit.rss
    scale = fit.rss / max(fit.n - len(fit.params), 1) * fit.widening.get(name, 1.0)
    return [_nonlinear(fit)] + [q for rss, q in fit.valleys[1:] if (rss - rss_min) / scale < CHI2_1_95]


def _jacobian(t, inertia, params: dict, release_range_s) -> np.ndarray:
    """(N, p) the model angle's derivatives by every parameter of params (linear and nonlinear, in its order), by
    forward differences (backward at an upper bound)."""
    base = _model_theta(t, inertia, params)
    J = np.empty((len(t), len(params)))
    for j, name in enumerate(params):
        h = 1e-6 * max(abs(params[name]), 1e-3)
        if (name == "hold_s" and params[name] + h > MAX_HOLD_S) or \
                (name == "t_release_s" and params[name] + h > release_range_s[1]):
            h = -h
        bumped = dict(params, **{name: params[name] + h})
        J[:, j] = (_model_theta(t, inertia, bumped) - base) / h
    return J


def fit_model(t, theta, inertia, model: str, starts, *, release_range_s: tuple[float, float],
              max_reaction_nm: float, slow_error: "SlowError | None" = None, valley_starts=()) -> ModelFit:
    """t: (N,) s (0 near the detected release); theta: (N,) rad, no NaN. starts: [(b, k_s, t_release[, hold_s,
    fade_s])]; release_range_s: where the release may lie; max_reaction_nm: the bound on the reaction.
    slow_error: None for ordinary least squares; else a white-plus-slow error is fitted with the model (its
    conditional likelihood: the residuals whitened by it), from this one. valley_starts: [(b, k_s, t_release[,
    hold_s, fade_s][, rho, slow_fraction])], each refined on its own (the global search's candidates)."""
    slow_dt_s = slow_error.dt_s if slow_error is not None else None
    lo, hi = _bounds(inertia, model, release_range_s, slow_dt_s)
    if slow_error is not None:
        starts = [list(q0) + [slow_error.rho, slow_error.slow_fraction] for q0 in starts]
    scored = []
    for q0 in starts:
        q0 = np.clip(np.asarray(q0, float), np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        cost = float(np.sum(_residual(t, theta, inertia, q0, model, slow_dt_s, max_reaction_nm) ** 2))
        if np.isfinite(cost):
            scored.append((cost, q0))
    if not scored:
        raise EstimationError("no usable start for the release-model fit")
    scored.sort(key=lambda c: c[0])
    # the reaction model has several valleys (its hold and fade trade against b, k_s and the release time): the
    # best few starts and every valley's start (valley_starts: the global search's, _valley_starts) are each
    # refined; the lowest end is the fit, the distinct ends its valleys
    chosen = [q0 for _, q0 in scored[:REFINED_STARTS if _has_reaction(model) else 1]]
    for q0 in valley_starts:
        q0 = np.asarray(q0, float)
        if slow_error is not None and len(q0) == len(lo) - 2:
            q0 = np.r_[q0, slow_error.rho, slow_error.slow_fraction]
        chosen.append(np.clip(q0, np.array(lo) + 1e-9, np.array(hi) - 1e-9))
    ends = []
    for q0 in chosen:
        steps = _ForwardDifferences(lambda q: _residual(t, theta, inertia, q, model, slow_dt_s, max_reaction_nm),
                                    lo, hi)
        trial = trust_region.least_squares(steps.fun, steps.jac, q0, lo, hi,
                                           max_nfev=FIT_EVALUATIONS_PER_PARAMETER * len(q0))
        ends.append(trial)
    ends.sort(key=lambda r: r.cost)
    res = ends[0]
    valleys = _distinct_valleys([(2.0 * float(r.cost), r.x) for r in ends if np.isfinite(r.cost)])
    q = res.x
    if slow_error is not None:
        slow_error = SlowError(float(q[-2]), float(q[-1]), slow_dt_s)
        q = q[:-2]
    noise = slow_error.arma if slow_error is not None else WHITE
    coef, _ = _solve(t, theta, inertia, q, model, noise, max_reaction_nm)
    params = _full_params(q, coef, model)
    # the full Jacobian (linear and nonlinear parameters together) for the covariance
    names = list(params)
    base = _model_theta(t, inertia, params)
    J = _jacobian(t, inertia, params, release_range_s)
    # generalised least squares: the covariance and everything after it are of the whitened problem
    J, r = whiten(J, noise), whiten(base - theta, noise)
    dt = float(np.median(np.diff(t)))
    # d and T say nothing when a = 0 (pseudo-inverse); video errors vary slowly (prewhitened kernel)
    cov = hac_covariance(J, r, t_s=t, pseudo_inverse=True, prewhiten=True, window_s=HAC_WINDOW_S)
    n = len(t)
    white = normal_pseudo_inverse(J) * float(r @ r) / max(n - len(names), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        widening = np.nan_to_num(np.diag(cov) / np.diag(white), nan=1.0, posinf=1.0)
    long_run = long_run_factor(r, dt)
    n_eff = n / long_run
    rss = float(r @ r)
    criterion = aicc(rss, n, n_eff, len(names))
    # a flexible model absorbs the slow part of the error in the directions of its own parameters, so the
    # sandwich can see no correlation there while the residuals still show it: b's and k_s's widening is at
    # least the residuals' own long-run variance factor
    floor = {name: long_run if name in ("b", "k_s") else 1.0 for name in names}
    return ModelFit(model=model, params=params, cov=cov, rss=rss, n=n, n_eff=float(n_eff), aicc=float(criterion),
                    theta_model=base, converged=bool(res.success),
                    widening={name: float(max(w, floor[name])) for name, w in zip(names, widening)},
                    slow_error=slow_error, max_reaction_nm=float(max_reaction_nm), valleys=valleys)


VALLEY_SEPARATION = 0.05  # two optima whose b and k_s both agree within 5 % are one valley


def _distinct_valleys(ends: list) -> tuple:
    """ends: [(rss, q)] refined optima; those whose b or k_s (q[0], q[1]) differs from every lower one's by more
    than VALLEY_SEPARATION of it, lowest first."""
    def same(q, o):
        return all(abs(q[i] - o[i]) <= VALLEY_SEPARATION * max(abs(q[i]), abs(o[i]), 1e-9) for i in (0, 1))

    out = []
    for rss, q in sorted(ends, key=lambda e: e[0]):
        if not any(same(q, o) for _, o in out):
            out.append((float(rss), np.asarray(q, float)))
    return tuple(out)


# The global search over the reaction's shape: every (natural frequency, damping ratio) of a grid with every
# (hold, fade) of SHAPE_GRID, at the release the velocity shows; the local minima of the best cost over the
# shapes, on the (omega_n, zeta) map, start the valleys' refinement
SHAPE_GRID = tuple((d, T) for d in (0.0, 0.12, 0.3, 0.5) for T in (0.02, 0.1, 0.4))
VALLEY_ZETAS = (0.1, 0.25, 0.45, 0.65, 0.85, 1.05, 1.4, 2.0, 3.0)
VALLEY_OMEGAS = 12
MAX_VALLEY_STARTS = 4


@compiled(error_model="numpy")
def _shape_grid_costs(t, theta, inertia, bs, ks, t_release, holds, fades, max_reaction, freed, costs):
    """A reaction model's RSS (white error) into costs (G, S) for G bodies (bs, ks (G,)) and S shapes (holds,
    fades (S,)), the release at t_release: _solve_into's bounded solve (_bounded_lstsq), the transition terms
    computed once per body; freed: the fade's amplitude its own ("reaction_freed"), else tied to the hold's. inf
    where a response is not finite."""
    since = np.maximum(t - t_release, 0.0)
    n = since.size
    ec, es = np.empty(n), np.empty(n)
    p = 4 if freed else 3
    A = np.empty((n, p))
    held, faded = np.empty(n), np.empty(n)
    coef = np.empty(p)
    for g in range(bs.size):
        b, k_s = bs[g], ks[g]
        c = b / inertia
        transition_terms_into(since, k_s / inertia, c, ec, es)
        for i in range(n):
            A[i, 0] = ec[i] + 0.5 * c * es[i]
            A[i, 1] = 1.0
        for j in range(holds.size):
            _reaction_parts_into(since, ec, es, b, k_s, inertia, holds[j], fades[j], held, faded)
            if freed:
                A[:, 2] = held
                A[:, 3] = faded
            else:
                A[:, 2] = held + faded
            if not (np.all(np.isfinite(A))):
                costs[g, j] = np.inf
                continue
            _bounded_lstsq(A, theta, max_reaction, coef)
            r = A @ coef - theta
            costs[g, j] = float(r @ r)


def _valley_starts(t, theta, inertia, duration_s, dt_s, t_release, release_range_s, max_reaction_nm,
                   model: str = "reaction") -> list:
    """[(b, k_s, t_release, hold_s, fade_s)], at most MAX_VALLEY_STARTS: the discrete local minima (8 neighbours)
    of min over SHAPE_GRID of the reaction model's (model: "reaction" or "reaction_freed") cost on an (omega_n,
    zeta) grid, lowest first."""
    wns = np.geomspace(max(2 * np.pi / max(duration_s, 1.0) * 0.5, 0.3), min(np.pi / dt_s, 30.0), VALLEY_OMEGAS)
    zetas = VALLEY_ZETAS
    t0 = float(np.clip(t_release, release_range_s[0], release_range_s[1]))
    bs = np.array([2 * zeta * inertia * wn for wn in wns for zeta in zetas])
    ks = np.array([inertia * wn * wn for wn in wns for zeta in zetas])
    holds = np.array([d for d, _ in SHAPE_GRID])
    fades = np.array([T for _, T in SHAPE_GRID])
    costs = np.empty((len(bs), len(SHAPE_GRID)))
    _shape_grid_costs(np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(theta, dtype=float),
                      float(inertia), bs, ks, t0, holds, fades, float(max_reaction_nm), model == "reaction_freed",
                      costs)
    costs[~(ks >= MIN_OMEGA_N ** 2 * inertia)] = np.inf
    costs = np.where(np.isfinite(costs), costs, np.inf)
    cost = costs.min(axis=1).reshape(len(wns), len(zetas))
    shape = costs.argmin(axis=1).reshape(len(wns), len(zetas))
    best_shape = {(i, j): (bs[i * len(zetas) + j], ks[i * len(zetas) + j], t0, *SHAPE_GRID[shape[i, j]])
                  for i in range(len(wns)) for j in range(len(zetas)) if np.isfinite(cost[i, j])}
    minima = []
    for (i, j), q in best_shape.items():
        neighbours = cost[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2]
        if np.isfinite(cost[i, j]) and cost[i, j] <= neighbours.min():
            minima.append((cost[i, j], q))
    minima.sort(key=lambda m: m[0])
    return [q for _, q in minima[:MAX_VALLEY_STARTS]]


@dataclass(frozen=True)
class ReleaseEstimate:
    """b (N m s/rad) and k_s (N m/rad) from the release on, averaged over the release models.

    se: Buckland's model-averaged SEs; ci95: (lo, hi) per quantity; weights: Akaike weight per model;
    fits: the models; used: the models the numbers are averaged over and the intervals united over (the reaction
    model, or in its place the freed fade where the data rule the tied fade out (10 AICc behind it; else the
    freed fade's weight is 0; beside it under a slowly varying error or a distortion), and the free one when
    its AICc is the lower or, under a slowly varying error, is not 10 AICc behind; a model whose fit did not
    converge only if it is the preferred one); t_s: (N,) absolute s of the fitted samples; theta_model: (N,)
    rad, averaged over the models used."""

    b: float
    k_s: float
    theta_f: float
    se: dict
    ci95: dict
    weights: dict
    fits: dict
    t_s: np.ndarray = field(repr=False)
    theta_model: np.ndarray = field(repr=False)
    inertia_kgm2: float = 0.0
    t_release_s: float = float("nan")  # absolute, as the chosen model places it
    poorly_determined: tuple = ()
    used: tuple = MODELS
    # why the trial is poorly determined when readings in different valleys explain it alike ('' when none do)
    ambiguity: str = ""
    # why the trial is poorly determined when a used fit's reaction sits on its bound ('' when none does;
    # reaction_at_limit)
    reaction_at_limit: str = ""
    # under a slowly varying error: the white model's intervals {"b": (lo, hi), "k_s": ...}, which the reported
    # ones hold; None when the error is white
    white_error_ci95: dict | None = None
    slow_error_ci95: dict | None = None  # and the white-plus-slow models' own, before the white ones are held
    # the error tied to the angle itself (ThetaDistortion) when the intervals allow for it, else None
    distortion: ThetaDistortion | None = field(default=None, repr=False)

    @property
    def chosen(self) -> ModelFit:
        return self.fits[max(self.weights, key=self.weights.get)]

    def as_dict(self) -> dict:
        chosen = self.chosen.params
        return {"t_release_s": self.t_release_s, "release_model": self.chosen.model,
                "release_model_weights": dict(self.weights), "release_models_used": list(self.used),
                "release_model_estimates": {m: {q: f.params[q] for q in ("b", "k_s", "reaction_nm") if q in f.params}
                                            for m, f in self.fits.items()},
                "reaction_nm": chosen.get("reaction_nm"), "reaction_fade_nm": chosen.get("reaction_fade_nm"),
                "reaction_hold_s": chosen.get("hold_s"),
                "reaction_fade_s": chosen.get("fade_s"),
                "b_ci95": list(self.ci95["b"]), "k_s_ci95": list(self.ci95["k_s"]),
                "slow_error": self.chosen.slow_error.as_dict() if self.chosen.slow_error is not None else None,
                "theta_distortion": self.distortion.as_dict() if self.distortion is not None else None,
                "poorly_determined": list(self.poorly_determined) or None,
                "ambiguity": self.ambiguity or None,
                "reaction_at_limit": self.reaction_at_limit or None,
                "white_error_ci95": {q: list(v) for q, v in self.white_error_ci95.items()}
                if self.white_error_ci95 is not None else None,
                "slow_error_ci95": {q: list(v) for q, v in self.slow_error_ci95.items()}
                if self.slow_error_ci95 is not None else None}


def _starts(inertia, duration_s, dt_s, model, t_release):
    out = []
    for wn in np.geomspace(max(2 * np.pi / max(duration_s, 1.0) * 0.5, 0.3), min(np.pi / dt_s, 30.0), 14):
        for zeta in (0.05, 0.15, 0.3, 0.5, 0.8, 1.2, 1.8, 3.0):
            b, k = 2 * zeta * inertia * wn, inertia * wn * wn
            if _has_reaction(model):
                out += [(b, k, t_release, d, T) for d in (0.0, 0.15, 0.3) for T in (0.05, 0.2)]
            else:
                out.append((b, k, t_release))
    return out


RELEASE_SEARCH_S = 0.35  # the fit finds the release within this of where the velocity says it is
# ... and earlier, back to where the velocity last rose from rest (RecoilPhase.t_at_rest_s), at most this far before
# it: a slow start (near critical damping, a noisy record) stands out of the noise only 0.4-0.7 s after the release
RELEASE_REACH_BACK_S = 1.0


def release_search_from(t_release_s: float, t_at_rest_s: float | None = None) -> float:
    """The earliest release the fit looks for (s, absolute): RELEASE_SEARCH_S before the release the velocity
    shows (t_release_s), or where the velocity last rose from rest (t_at_rest_s, RecoilPhase.t_at_rest_s) if
    that is earlier, but not more than RELEASE_REACH_BACK_S before it."""
    earliest = t_release_s - RELEASE_SEARCH_S
    if t_at_rest_s is not None and np.isfinite(t_at_rest_s):
        earliest = min(earliest, max(float(t_at_rest_s), t_release_s - RELEASE_REACH_BACK_S))
    return float(earliest)


def fit_from_release(t_s, theta, inertia: float, *, t_release_s: float, max_reaction_nm: float,
                     search_from_s: float | None = None) -> ReleaseEstimate:
    """t_s: (N,) s; theta: (N,) rad (NaN = missing), from a little before the release to the end of the
    recoil. t_release_s: the release as the velocity shows it; the fit places it from search_from_s (s, absolute;
    release_search_from, by default RELEASE_SEARCH_S before t_release_s) to RELEASE_SEARCH_S after it (the held
    body is still, so before it the model is the held angle). max_reaction_nm: the largest reaction the subject
    can add (max_reaction_nm(mass_kg))."""
    t_s = np.asarray(t_s, float)
    theta = np.asarray(theta, float)
    good = np.isfinite(theta)
    if good.sum() < 20:
        raise EstimationError(f"only {int(good.sum())} angle samples after the release; an estimate needs 20")
    t, th = t_s[good] - t_release_s, theta[good]
    dt = float(np.median(np.diff(t)))
    window = (max(-RELEASE_SEARCH_S, float(t[0])), min(RELEASE_SEARCH_S, float(t[-1]) - 1.0))
    # the free model looks for the release from search_from_s on, the reaction models within RELEASE_SEARCH_S: a
    # held reaction that cancels the body's own torque keeps it still as the hold did, so in them an earlier release
    # is a later one with a soft start (seen: zeta 1.2 at 20 mrad read as zeta 0.24, a release put 0.29 s early),
    # while the free body moves as soon as it is let go, and the data place its release
    reach = t_release_s - (release_search_from(t_release_s) if search_from_s is None else float(search_from_s))
    free_window = (min(window[0], max(-reach, float(t[0]))), window[1])
    windows = {"free": free_window, "reaction": window, "reaction_freed": window}
    duration = float(t[-1])
    bound = {"release_range_s": window, "max_reaction_nm": max_reaction_nm}
    free_bound = {**bound, "release_range_s": free_window}
    free_starts = _starts(inertia, duration, dt, "free", 0.0)
    free = fit_model(t, th, inertia, "free", free_starts, **free_bound)
    if free_window[0] < window[0]:  # the best start released in the reach back refined too: the lower end is kept
        early = fit_model(t, th, inertia, "free", _starts(inertia, duration, dt, "free", 0.5 * (free_window[0] +
                                                                                                window[0])),
                          **free_bound)
        free = early if early.rss < free.rss else free
    # the reaction model starts from the free fit as well as from its own grid
    p = free.params
    rstarts = [(p["b"], p["k_s"], r, d, T) for r in (p["t_release_s"], 0.5 * window[0])
               for d in (0.0, 0.1, 0.2, 0.3, 0.45) for T in (0.03, 0.1, 0.3, 0.8)] + \
        _starts(inertia, duration, dt, "reaction", 0.0)[::3]
    # and from the valleys of the global search over its hold and fade (_valley_starts), each refined on its own
    reaction = fit_model(t, th, inertia, "reaction", rstarts, valley_starts=_valley_starts(
        t, th, inertia, duration, dt, p["t_release_s"], window, max_reaction_nm), **bound)
    # the fade with its own amplitude beside it, searched over its own grid: a push and a pull after it, which the
    # tied fade reads as extra damping (fit_from_release's used models)
    freed = fit_model(t, th, inertia, "reaction_freed", rstarts, valley_starts=_valley_starts(
        t, th, inertia, duration, dt, p["t_release_s"], window, max_reaction_nm, "reaction_freed"), **bound)
    # a video's angle carries an error that is a function of the angle itself (a marker's centroid under MJPG
    # follows its place on the block grid, which the swing revisits): when the larger model's residuals show it,
    # every fit's profiles allow for it (re-fitted at each step under its prior; profile_interval). It is not
    # fitted with the estimate: one record cannot tell it from the dynamics, and fitted jointly it took the motion
    # with it (a body 2.6 times too stiff; pushes outside the model's family read as one 7 times too stiff)
    distortion = find_distortion(t, th, inertia, reaction, window)
    if distortion is not None:
        free, reaction, freed = (_with_distortion(f, distortion) for f in (free, reaction, freed))
    white_fits = {"free": free, "reaction": reaction, "reaction_freed": freed}
    # video errors vary slowly as well as from frame to frame: when the larger model's residuals show it, both
    # models are fitted again with a white-plus-slow error (its conditional likelihood, by least squares of the
    # residuals whitened by it), the error's two parameters with the model's, and profiled with them: slow error
    # is not taken for motion, and an interval allows for how little one trial tells of its own error
    error = slow_error(reaction.theta_model - th, dt)
    if error is not None:
        free = fit_model(t, th, inertia, "free", [_nonlinear(free)] + free_starts, slow_error=error, **free_bound)
        reaction = fit_model(t, th, inertia, "reaction", [_nonlinear(reaction)] + rstarts, slow_error=error,
                             valley_starts=[q for _, q in reaction.valleys[1:]], **bound)
        freed = fit_model(t, th, inertia, "reaction_freed", [_nonlinear(freed)] + rstarts, slow_error=error,
                          valley_starts=[q for _, q in freed.valleys[1:]], **bound)
        if distortion is not None:
            free, reaction, freed = (_with_distortion(f, distortion) for f in (free, reaction, freed))
    # one noise model for both: the effective sample count from the larger model's residuals (a misfit's
    # autocorrelation is evidence against that model, not noise to discount it by)
    n_eff = reaction.n_eff
    free, reaction, freed = (replace(f, n_eff=n_eff, aicc=aicc(f.rss, f.n, n_eff, len(f.params)))
                             for f in (free, reaction, freed))
    fits = {"free": free, "reaction": reaction, "reaction_freed": freed}
    # the freed fade is weighed only where the data rule the tied fade out (10 AICc behind it, Burnham &
    # Anderson's "essentially no support"): a push and a pull after it (11-37 AICc in the independent generator's
    # biphasic scenes). The nominal tests do not hold here: searched over every hold, fade and release, the extra
    # amplitude's best improvement is a maximum over shapes, and with the tied fade true (tests/worlds.py, zeta
    # 0.35-1.2, 40 records a world) its likelihood ratio passed the chi-square(1) 95 % point in 5-10 % of records
    # at 2 mrad and up to 33 % at the paper's 20 mrad (its 95th percentile at most 9.4, so 10 AICc, a ratio of
    # about 12, is passed in under 5 % of every world: in 1 of 275). Weighed at the nominal points (an F test
    # alike) it took the noise for a kick or a pull at the subject's largest torque and became the reported
    # model (k_s 879 and b 5 for a true 260 and 319)
    weighed = ("free", "reaction") + ("reaction_freed",) * (reaction.aicc - freed.aicc > MODEL_DELTA_KEPT)
    best = min(fits[m].aicc for m in weighed)
    raw = {m: math.exp(-0.5 * (f.aicc - best)) if m in weighed else 0.0 for m, f in fits.items()}
    total = sum(raw.values())
    weights = {m: w / total for m, w in raw.items()}
    # the models behind the reported numbers: the reaction model (or the freed fade in its place, below; either
    # holds the free one, a = 0, so its interval holds whether or not there was a reaction), and the free model as
    # well when the data prefer it (the lower AICc): then the reaction's hold and fade are barely told by the data,
    # the reaction model's profile is irregular, and the simpler model's interval is added to it. Under a slowly
    # varying error the AICc says less (the reaction's fade and an error correlated over tenths of a second stand in
    # for each other), so there the free model is used unless the data rule it out (Burnham & Anderson's
    # "essentially no support" begins 10 AICc behind the best)
    free_used = free.aicc <= min(fits[m].aicc for m in weighed if m != "free") or \
        (error is not None and free.aicc - best <= MODEL_DELTA_KEPT)
    # the freed fade where it is weighed, and then not the tied one (the data rule it out: 10 AICc behind, a push
    # and a pull after it, the pull read as damping), unless the error is slowly varying or tied to the angle: the
    # AICc says less there (its fits do not model the distortion, and the freed fade took a pixel scene's error
    # for a pull 16 AICc better than the tied fade, with no push in it; alone its interval missed k_s by 2 N m/rad)
    reaction_used = reaction.aicc - best <= MODEL_DELTA_KEPT or error is not None or distortion is not None
    used = ("free",) * free_used + ("reaction",) * reaction_used + ("reaction_freed",) * ("reaction_freed" in weighed)
    # the numbers come from converged fits only: the preferred model's is refused if it did not converge
    # (analyse_markers), and the other, over-damped along the ridge where b and k_s grow together, is left out
    preferred = min(weighed, key=lambda m: fits[m].aicc)
    used = tuple(m for m in used if fits[m].converged or m == preferred)
    used_weights = {m: weights[m] / sum(weights[u] for u in used) for m in used}
    est, se, ci = {}, {}, {}
    for name in ("b", "k_s", "theta_f"):
        mean = sum(w * fits[m].params[name] for m, w in used_weights.items())
        # Buckland et al. (1997): each model's SE with its distance from the average
        spread = sum(w * math.sqrt(max(fits[m].se(name), 0.0) ** 2 + (fits[m].params[name] - mean) ** 2)
                     for m, w in used_weights.items())
        est[name], se[name] = float(mean), float(spread)
    # intervals: each used model's profile likelihood, and their hull (so it holds the average too); each spans
    # every valley of its model the data do not exclude
    for name in ("b", "k_s"):
        ends = [profile_interval(t, th, inertia, fits[m], name, release_range_s=windows[m]) for m in used]
        ci[name] = (min(e[0] for e in ends), max(e[1] for e in ends))
    white_ci, slow_ci = None, None
    if error is not None:
        slow_ci = dict(ci)
        # the slow error is modelled to widen an interval where the residuals are correlated, never to narrow
        # it: the white model's interval (the same models, ordinary least squares) stays inside the reported one
        white_ci = {}
        for name in ("b", "k_s"):
            ends = [profile_interval(t, th, inertia, white_fits[m], name, release_range_s=windows[m])
                    for m in used]
            white_ci[name] = (min(e[0] for e in ends), max(e[1] for e in ends))
            ci[name] = (min(ci[name][0], white_ci[name][0]), max(ci[name][1], white_ci[name][1]))
    theta_model = sum(w * fits[m].theta_model for m, w in used_weights.items())
    ambiguity = _ambiguity(t, th, inertia, [fits[m] for m in used] +
                           ([white_fits[m] for m in used] if error is not None else []))
    # and a reaction on its bound is a reading the assumed limit sets (reaction_at_limit)
    at_limit = reaction_at_limit([fits[m] for m in used] +
                                 ([white_fits[m] for m in used] if error is not None else []))
    poorly = []
    for name, label in (("b", "damping b"), ("k_s", "net stiffness k_s")):
        lo, hi = ci[name]
        value = est[name]
        if not (np.isfinite(lo) and np.isfinite(hi)) or value <= 0 or \
                (hi - lo) / 2 > POORLY_DETERMINED_HALF_WIDTH * abs(value) or ambiguity or at_limit:
            poorly.append(label)
    full_theta = np.full(len(t_s), np.nan)
    full_theta[good] = theta_model
    return ReleaseEstimate(b=est["b"], k_s=est["k_s"], theta_f=est["theta_f"], se=se, ci95=ci, weights=weights,
                           fits=fits, t_s=t_s, theta_model=full_theta, inertia_kgm2=float(inertia),
                           t_release_s=float(t_release_s + fits[preferred].params["t_release_s"]),
                           poorly_determined=tuple(poorly), used=used, ambiguity=ambiguity,
                           white_error_ci95=white_ci, slow_error_ci95=slow_ci, distortion=distortion,
                           reaction_at_limit=at_limit)


# |a| within 1 % of the bound is on it: _bounded_lstsq puts an amplitude beyond the bound exactly there, and an
# optimum pressed against it ends just inside (seed 159's tied fade: 217.47 N m of 217.52)
AT_LIMIT_FRACTION = 0.99


def reaction_at_limit(fits: list) -> str:
    """'' unless a fit's reaction sits on its bound (the largest torque a standing subject can add,
    max_reaction_nm); then that reading, as a reason. The bound is an assumption (REACTION_LEVER_M), not a
    measurement: an optimum on it is on the edge of the parameter space, where the profile's chi-square(1)
    calibration does not hold (the deviance of a value is taken against a constrained optimum) and the numbers
    are the limit's as much as the record's. In the independent generator's scenes it is a push shape the model
    has no term for (a push and a pull after it, a pulse) read as a kick at the largest torque, held for a frame
    or two: seed 159 (zeta 0.77, biphasic) reads k_s 164 (141-189) for a true 241, and with other draws of the
    same scene's marker noise every one of the 5 trials called well determined with the reaction on its bound
    missed k_s."""
    for fit in fits:
        if not _has_reaction(fit.model) or not math.isfinite(fit.max_reaction_nm):
            continue
        p = fit.params
        amplitudes = [p["reaction_nm"]] + ([p["reaction_fade_nm"]] if "reaction_fade_nm" in p else [])
        worst = max(amplitudes, key=abs)
        if abs(worst) >= AT_LIMIT_FRACTION * fit.max_reaction_nm:
            return (f"the fit explains the start of the motion by a torque of the subject's own at the largest a "
                    f"standing subject can add ({abs(worst):.0f} N m, held {1e3 * p['hold_s']:.0f} ms, then fading "
                    f"over {1e3 * p['fade_s']:.0f} ms): a reading set by that assumed limit, not by the record, so "
                    "b and k_s are not pinned down (the subject's push or pull after the release may have had a "
                    "shape the model does not describe)")
    return ""


def _ambiguity(t, theta, inertia, fits: list) -> str:
    """'' when in every fit the data exclude every valley but the optimum's (for b and for k_s); else the readings
    the data allow, as a reason: near critical damping a push after the release and a stiffer, more damped body
    explain the same record."""
    for fit in fits:
        readings = []
        for name in ("b", "k_s"):
            for q in valleys_not_excluded(fit, name):
                if not any(np.allclose(q[:2], r[:2]) for r in readings):
                    readings.append(q)
        if len(readings) < 2:
            continue
        noise = fit.slow_error.arma if fit.slow_error is not None else WHITE
        said = []
        for q in readings:
            coef, _ = _solve(t, theta, inertia, q[:len(q) - (2 if fit.slow_error is not None else 0)], fit.model,
                             noise, fit.max_reaction_nm)
            push = f" with a push of {coef[2]:.0f} N m after the release" if len(coef) > 2 and \
                np.max(np.abs(coef[2:])) > 0.5 \
                else " without a push"
            said.append(f"k_s {q[1]:.0f} N m/rad and b {q[0]:.0f} N m s/rad{push}")
        stiffer = max(readings, key=lambda q: q[1])
        kind = ("a push after the release and a stiffer, more damped body explain the record equally well"
                if stiffer[0] >= min(q[0] for q in readings) else "readings in different valleys explain the record "
                "equally well")
        return f"{kind} ({'; '.join(said)}), so the intervals span every reading"
    return ""
