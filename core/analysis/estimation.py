"""Estimating damping b and net stiffness k_s from a recoil record: the paper's method and our default.

method="paper": the iterated hybrid EKF of II.F with the eq. 14 tuning, theta measured about theta_f (the
    final equilibrium, taken as the mean of the record's last fifth), standard errors from the filter's
    final covariance (the paper reports none; these are the filter's own, not calibrated).
method="best" (default): the same hybrid EKF with noise tuned from the data gives the state estimate and a
    start, then an output-error refinement: a weighted least-squares fit of the exact free response of eq. 7
    in (theta0, omega0, b, k_s, theta_f), started from the EKF and a grid over (omega_n, zeta) so it finds
    the global minimum for under- and over-damped records alike. Its standard errors come from the
    Jacobian at the optimum, with the noise level estimated from the residuals (checked over many seeds to
    cover the truth at the nominal rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize

from core.analysis import ekf as ekf_mod
from core.errors import EstimationError, InputError
from core.analysis.inference import hac_covariance, standard_error
# re-exported: callers that import them from here keep working
from core.analysis.inference import newey_west_meat, normal_pseudo_inverse  # noqa: F401
from core.analysis.pendulum import G_M_S2, damping_ratio, free_response, natural_frequency, transition_terms_many

METHODS = ("paper", "best")


@dataclass(frozen=True)
class FitResult:
    """What a fit gives. b in N m s/rad, k_s in N m/rad, theta_f in rad, omega_n in rad/s.

    t_s: (N,) sample times; theta_est: (N,) estimated theta (absolute, rad); omega_est: (N,) rad/s.
    pass_history: (passes, 2) b and k_s at the end of each EKF pass.
    """

    method: str
    measure: str
    inertia_kgm2: float
    b: float
    b_se: float
    k_s: float
    k_s_se: float
    theta_f: float
    theta_f_se: float
    iterations: int
    converged: bool
    t_s: np.ndarray = field(repr=False)
    theta_est: np.ndarray = field(repr=False)
    omega_est: np.ndarray = field(repr=False)
    pass_history: np.ndarray = field(repr=False)
    residual_sd: tuple = ()
    notes: tuple = ()
    ekf_track: np.ndarray | None = field(default=None, repr=False)

    def ekf_cross_check(self, max_points: int = 240) -> dict | None:
        """The paper's EKF (its last pass) over the fitted samples: final b (N m s/rad) and k_s (N m/rad), and
        their estimates along the record with the filter's 1-sigma, at most max_points samples (for the plot).
        None when the EKF gave no pass."""
        return _track_dict(self.ekf_track, self.iterations, self.converged, max_points)

    @property
    def zeta(self) -> float:
        return damping_ratio(self.b, self.k_s, self.inertia_kgm2)

    @property
    def omega_n(self) -> float:
        return natural_frequency(self.k_s, self.inertia_kgm2)

    def as_dict(self) -> dict:
        return {"method": self.method, "measure": self.measure, "inertia_kgm2": self.inertia_kgm2,
                "b": self.b, "b_se": self.b_se, "k_s": self.k_s, "k_s_se": self.k_s_se,
                "theta_f": self.theta_f, "theta_f_se": self.theta_f_se, "zeta": _finite(self.zeta),
                "omega_n": _finite(self.omega_n), "iterations": self.iterations, "converged": self.converged,
                "notes": list(self.notes)}


def _finite(v: float):
    return float(v) if np.isfinite(v) else None


def validate_record(t_s, y, measure: str) -> tuple[np.ndarray, np.ndarray]:
    """Check a record: t_s (N,) strictly increasing seconds, y (N, m) finite or NaN (missing)."""
    if measure not in ekf_mod.MEASURES:
        raise InputError(f"measure {measure!r} is not one of {', '.join(ekf_mod.MEASURES)}")
    t_s = np.asarray(t_s, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    m = 2 if measure == "theta+omega" else 1
    if y.shape[0] != t_s.size:
        raise InputError(f"{t_s.size} times but {y.shape[0]} measurements")
    if y.shape[1] < m:
        raise InputError("measure theta+omega needs an omega column (omega_rad_s); use --measure theta")
    y = y[:, :m]
    if not np.all(np.isfinite(t_s)):
        raise InputError("the time column holds NaN or infinity; every sample needs a time")
    if np.any(np.diff(t_s) <= 0):
        i = int(np.flatnonzero(np.diff(t_s) <= 0)[0])
        raise InputError(f"time does not increase at sample {i + 1} (t = {t_s[i]:g} then {t_s[i + 1]:g} s); "
                         "sort the record or remove repeated rows")
    if np.any(np.isinf(y)):
        raise InputError("the angle record holds infinity; mark missing samples as NaN (empty) instead")
    good = np.isfinite(y[:, 0])
    if good.sum() < 10:
        raise EstimationError(f"only {int(good.sum())} valid theta samples; an estimate needs at least 10 "
                              "(record a longer recoil)")
    if t_s[-1] - t_s[0] <= 0:
        raise EstimationError("the record has no duration")
    _check_bounds(t_s, y)
    return t_s, y


# Bounds of a hold-and-release record: far beyond any real trial, so that one mistyped time or a wrong file is
# refused at once instead of running for minutes.
MAX_RECORD_SAMPLES = 200_000
MAX_RECORD_S = 600.0
MAX_GAP_S = 2.0


def _check_bounds(t_s: np.ndarray, y: np.ndarray) -> None:
    dt = np.diff(t_s)
    if np.median(dt) >= 1.0:
        raise InputError(f"the samples are {np.median(dt):g} s apart: t_s must be in seconds (times in milliseconds "
                         "would look like this); convert the time column to seconds")
    if t_s.size > MAX_RECORD_SAMPLES:
        raise InputError(f"the record has {t_s.size} samples, more than the {MAX_RECORD_SAMPLES} a trial can have; "
                         "give one trial's recoil")
    if t_s[-1] - t_s[0] > MAX_RECORD_S:
        raise InputError(f"the record lasts {t_s[-1] - t_s[0]:g} s, more than the {MAX_RECORD_S:g} s a trial can; "
                         f"check for a mistyped time (the last one is {t_s[-1]:g} s)")
    if dt.max() > MAX_GAP_S:
        i = int(np.argmax(dt))
        raise InputError(f"the record has a gap of {dt[i]:g} s (t = {t_s[i]:g} then {t_s[i + 1]:g} s), more than "
                         f"the {MAX_GAP_S:g} s a recording can lose; check the times there")
    theta = y[np.isfinite(y[:, 0]), 0]
    if np.ptp(theta) < 1e-9:
        raise EstimationError(f"theta stays at {theta[0]:g} rad throughout: the record shows no motion to fit "
                              "(check the angle column)")


def _tail_mean(t_s: np.ndarray, theta: np.ndarray) -> float:
    good = np.isfinite(theta)
    tt, th = t_s[good], theta[good]
    sel = tt >= tt[0] + 0.8 * (tt[-1] - tt[0])
    return float(np.mean(th[sel])) if sel.sum() >= 2 else float(np.mean(th[-2:]))


def fit_record(t_s, y, inertia_kgm2: float, *, method: str = "best", measure: str = "theta",
               theta_f: float | None = None, max_passes: int | None = None) -> FitResult:
    """Estimate b and k_s from a recoil record.

    t_s: (N,) s, strictly increasing (uneven allowed); y: (N,) theta or (N, 2) [theta, omega] in rad and
    rad/s, NaN = missing. theta_f: the equilibrium if known; else estimated.
    """
    if method not in METHODS:
        raise InputError(f"method {method!r} is not one of {', '.join(METHODS)}")
    if not (np.isfinite(inertia_kgm2) and inertia_kgm2 > 0):
        raise InputError(f"the inertia must be a positive number of kg m^2, got {inertia_kgm2}")
    t_s, y = validate_record(t_s, y, measure)
    t_rel = t_s - t_s[0]
    if method == "paper":
        fit = _fit_paper(t_rel, t_s, y, inertia_kgm2, measure, theta_f, max_passes or 500)
    else:
        fit = _fit_best(t_rel, t_s, y, inertia_kgm2, measure, theta_f, max_passes or 30)
    missing = int(np.sum(~np.isfinite(y[:, 0])))
    if missing:  # said, not silent: the filter carried the state across them, the fit left them out
        fit = replace(fit, notes=fit.notes + (f"{missing} of {len(t_s)} theta samples are missing (NaN); the "
                                              "estimate rests on the other samples",))
    return fit


def _ekf_track(t_s: np.ndarray, final: ekf_mod.EkfPass) -> np.ndarray:
    """(N, 5): t_s, b, b's SD, k_s, k_s's SD along the EKF's last pass (the paper's plot of the estimates
    settling)."""
    sd = np.sqrt(np.maximum(final.P_diag, 0.0))
    return np.column_stack([t_s, final.states[:, 2], sd[:, 2], final.states[:, 3], sd[:, 3]])


def _fit_paper(t_rel, t_s, y, inertia, measure, theta_f, max_passes) -> FitResult:
    th_f = _tail_mean(t_rel, y[:, 0]) if theta_f is None else float(theta_f)
    yy = y.copy()
    yy[:, 0] -= th_f
    tuning = ekf_mod.paper_tuning(measure)
    it = ekf_mod.iterate(t_rel, yy, inertia, tuning, max_passes=max_passes)
    final = it.final
    b, k_s = final.b, final.k_s
    P = final.P_final
    notes = ["standard errors are the EKF's final covariance (eq. 14 tuning), not calibrated"]
    if not it.converged:
        notes.append(f"the re-filtering did not settle to 0.01 within {it.iterations} passes")
    return FitResult(method="paper", measure=measure, inertia_kgm2=inertia, b=b, b_se=float(np.sqrt(P[2, 2])),
                     k_s=k_s, k_s_se=float(np.sqrt(P[3, 3])), theta_f=th_f, theta_f_se=float("nan"),
                     iterations=it.iterations, converged=it.converged, t_s=t_s,
                     theta_est=final.states[:, 0] + th_f, omega_est=final.states[:, 1],
                     pass_history=it.history, notes=tuple(notes),
                     ekf_track=_ekf_track(t_s, final))


# --- the default method ----------------------------------------------------------------------------------


def _noise_sd(values: np.ndarray) -> float:
    """Robust white-noise SD from third differences (removes a smooth signal to O(dt^3))."""
    v = values[np.isfinite(values)]
    if v.size < 8:
        return float(np.nanstd(values)) or 1e-3
    d = np.diff(v, 3)
    mad = np.median(np.abs(d - np.median(d))) * 1.4826
    return max(float(mad / np.sqrt(20.0)), 1e-6)


def _model(params, t, inertia):
    th0, om0, b, k_s, th_f = params
    with np.errstate(over="ignore", invalid="ignore"):  # a trial step far off overflows; its cost is then inf
        return free_response(t, th0, om0, b, k_s, inertia, th_f)


def _residuals(params, t, y, w, inertia, channels):
    theta, omega = _model(params, t, inertia)
    r = [(theta - y[:, 0]) * w[0]]
    if channels == 2:
        r.append((omega - y[:, 1]) * w[1])
    return np.concatenate(r)


def _profile_start(t, y, w, inertia, channels, b, k_s, fixed_f):
    """For fixed (b, k_s) the response is linear in (theta0 - theta_f, omega0, theta_f): solve exactly."""
    th_a, om_a = free_response(t, 1.0, 0.0, b, k_s, inertia)  # response to unit displacement
    th_b, om_b = free_response(t, 0.0, 1.0, b, k_s, inertia)  # to unit velocity
    cols_th = [th_a, th_b]
    cols_om = [om_a, om_b]
    if fixed_f is None:
        cols_th.append(np.ones_like(t))
        cols_om.append(np.zeros_like(t))
    A = np.column_stack(cols_th) * w[0]
    rhs = (y[:, 0] - (0.0 if fixed_f is None else fixed_f)) * w[0]
    if channels == 2:
        A = np.vstack([A, np.column_stack(cols_om) * w[1]])
        rhs = np.concatenate([rhs, y[:, 1] * w[1]])
    coef, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    cost = float(np.sum((A @ coef - rhs) ** 2))
    th_f = coef[2] if fixed_f is None else fixed_f
    return cost, (coef[0] + th_f, coef[1], b, k_s, th_f)


def _grid_costs(t, y, w, inertia, channels, starts, fixed_f) -> np.ndarray:
    """(G,) the cost _profile_start gives each of G (b, k_s) starts, all at once: the free responses for every
    start on a (G, N) grid (pendulum.transition_terms_many), the linear solve by normal equations.
    For ranking a grid only (the chosen start is then solved exactly by _profile_start)."""
    b = np.array([s[0] for s in starts], dtype=float)[:, None]
    k_s = np.array([s[1] for s in starts], dtype=float)[:, None]
    a, c = k_s / inertia, b / inertia
    ec, es = transition_terms_many(t, a[:, 0], c[:, 0])
    cols_th = [ec + 0.5 * c * es, es]  # responses to a unit displacement and to a unit velocity
    cols_om = [-a * es, ec - 0.5 * c * es]
    if fixed_f is None:
        cols_th.append(np.ones_like(ec))
        cols_om.append(np.zeros_like(ec))
    A = np.stack(cols_th, axis=2) * w[0]  # (G, N, p)
    rhs = np.broadcast_to((y[:, 0] - (0.0 if fixed_f is None else fixed_f)) * w[0], A.shape[:2])
    if channels == 2:
        A = np.concatenate([A, np.stack(cols_om, axis=2) * w[1]], axis=1)
        rhs = np.concatenate([rhs, np.broadcast_to(y[:, 1] * w[1], (len(starts), len(t)))], axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        AtA = np.matmul(A.transpose(0, 2, 1), A)
        Atb = np.matmul(A.transpose(0, 2, 1), rhs[..., None])
        cost = np.full(len(starts), np.inf)
        ok = np.all(np.isfinite(AtA), axis=(1, 2)) & (np.linalg.cond(np.nan_to_num(AtA)) < 1e12)
        coef = np.linalg.solve(AtA[ok], Atb[ok])
        cost[ok] = np.sum((np.matmul(A[ok], coef)[..., 0] - rhs[ok]) ** 2, axis=1)
    return np.where(np.isfinite(cost), cost, np.inf)


def output_error_fit(t_rel, y, inertia, *, starts, theta_f=None, weights=(1.0, 1.0)):
    """Weighted LS fit of the exact free response. y: (N, m) with no NaN rows. Returns (params, cov,
    residual SDs). params: (theta0, omega0, b, k_s, theta_f)."""
    channels = y.shape[1]
    w = np.asarray(weights, dtype=float)
    best = None
    for b0, k0 in starts:
        if not (np.isfinite(b0) and np.isfinite(k0)) or k0 <= 0:
            continue
        cost, p = _profile_start(t_rel, y, w, inertia, channels, b0, k0, theta_f)
        if best is None or cost < best[0]:
            best = (cost, p)
    if best is None:
        raise EstimationError("no usable starting point for the output-error fit")
    p0 = np.array(best[1], dtype=float)
    free = np.ones(5, dtype=bool)
    if theta_f is not None:
        free[4] = False

    def fun(q):
        full = p0.copy()
        full[free] = q
        return _residuals(full, t_rel, y, w, inertia, channels)

    res = scipy.optimize.least_squares(fun, p0[free], method="lm", x_scale="jac")
    params = p0.copy()
    params[free] = res.x
    cov = np.full((5, 5), np.nan)
    # Video-based angles carry slowly varying errors (a centroid's bias moves as the marker crosses pixels
    # and MJPG blocks), so residuals are correlated and the white-noise covariance is too small. A
    # Newey-West (Bartlett, 1 s lag window) estimate per channel widens the SEs where that is so; it never
    # narrows them below the white-noise ones. Inverted with unit columns: radians beside N m/rad made the
    # plain (J^T J)^-1 lose its last digits, and once a negative variance.
    cov[np.ix_(free, free)] = hac_covariance(res.jac, res.fun, t_s=t_rel, n_channels=channels)
    theta, omega = _model(params, t_rel, inertia)
    sds = [float(np.std(theta - y[:, 0], ddof=1))]
    if channels == 2:
        sds.append(float(np.std(omega - y[:, 1], ddof=1)))
    return params, cov, tuple(sds)


def _grid_starts(inertia: float, duration_s: float, dt_s: float):
    w_lo = 2 * np.pi / max(duration_s, 1.0) * 0.5
    w_hi = min(np.pi / dt_s, 40.0)
    starts = []
    for wn in np.geomspace(w_lo, w_hi, 28):
        for zeta in np.geomspace(0.03, 4.0, 18):
            starts.append((2 * zeta * inertia * wn, inertia * wn * wn))
    return starts


@dataclass(frozen=True)
class EkfCrossCheck:
    """The paper's augmented-state hybrid EKF over a recoil record, noise tuned from the data: the named
    cross-check beside the release model's reported estimate. b (N m s/rad), k_s (N m/rad) and their SDs from
    the filter's final covariance (its own, not calibrated); pass_history: (passes, 2) b and k_s after each
    pass; track: (N, 5) t_s, b, b's SD, k_s, k_s's SD along the last pass, or None when the EKF diverged
    (b and k_s are then NaN)."""

    b: float
    k_s: float
    b_sd: float
    k_s_sd: float
    iterations: int
    converged: bool
    pass_history: np.ndarray = field(repr=False)
    track: np.ndarray | None = field(default=None, repr=False)
    notes: tuple = ()

    def as_dict(self, max_points: int = 240) -> dict | None:
        """As FitResult.ekf_cross_check: None when the EKF gave no pass."""
        return _track_dict(self.track, self.iterations, self.converged, max_points)


def _track_dict(track, iterations: int, converged: bool, max_points: int) -> dict | None:
    if track is None or len(track) == 0:
        return None
    step = max(1, int(math.ceil(len(track) / max_points)))
    keep = np.r_[np.arange(0, len(track) - 1, step), len(track) - 1]
    return {"b": float(track[-1, 1]), "k_s": float(track[-1, 3]), "passes": int(iterations),
            "converged": bool(converged), "t_s": track[keep, 0].tolist(), "b_track": track[keep, 1].tolist(),
            "b_sd": track[keep, 2].tolist(), "k_s_track": track[keep, 3].tolist(), "k_s_sd": track[keep, 4].tolist()}


def data_tuned_ekf(t_s, theta, inertia_kgm2: float, *, max_passes: int = 30) -> EkfCrossCheck:
    """The EKF of method "best" alone, without the output-error refinement: t_s (N,) s, theta (N,) rad (NaN =
    missing) over the recoil. What a trial runs beside the release model (core.analysis.trial)."""
    t_s, y = validate_record(t_s, theta, "theta")
    t_rel = t_s - t_s[0]
    ekf = _data_tuned_ekf(t_rel, t_s, y, float(inertia_kgm2), None, max_passes)
    if ekf["track"] is None:
        return EkfCrossCheck(b=float("nan"), k_s=float("nan"), b_sd=float("nan"), k_s_sd=float("nan"),
                             iterations=0, converged=False, pass_history=np.empty((0, 2)), track=None,
                             notes=("the paper's EKF (the cross-check) diverged on this recoil",))
    track = ekf["track"]
    return EkfCrossCheck(b=float(track[-1, 1]), k_s=float(track[-1, 3]), b_sd=float(track[-1, 2]),
                         k_s_sd=float(track[-1, 4]), iterations=ekf["iterations"], converged=ekf["converged"],
                         pass_history=ekf["history"], track=track)


def _data_tuned_ekf(t_rel, t_s, y, inertia, theta_f, max_passes) -> dict:
    """Step 1 of method "best": the hybrid EKF with noise from the data (R from the measured scatter, a small
    random walk on b and k_s), started from the best point of an (omega_n, zeta) grid. Returns its b, k_s,
    pass history, passes, convergence and track (None when it diverged; b and k_s are then the grid's), with
    the grid's solution, the weights and the complete samples the output-error step needs."""
    channels = y.shape[1]
    th_f0 = _tail_mean(t_rel, y[:, 0]) if theta_f is None else float(theta_f)
    sd = [_noise_sd(y[:, j]) for j in range(channels)]
    yy = y.copy()
    yy[:, 0] -= th_f0
    grid = _grid_starts(inertia, float(t_rel[-1]), float(np.median(np.diff(t_rel))))
    good = np.all(np.isfinite(y), axis=1)
    if good.sum() < 8:
        raise EstimationError("too few complete samples for an estimate (need 8 or more)")
    w = np.array([1.0 / sd[j] for j in range(channels)] + [1.0] * (2 - channels))
    # start the EKF from the best grid point so it does not wander from a far guess
    costs = _grid_costs(t_rel[good], y[good], w, inertia, channels, grid, theta_f)
    b0, k0 = grid[int(np.argmin(costs))]
    _, p_grid = _profile_start(t_rel[good], y[good], w, inertia, channels, b0, k0, theta_f)
    x0 = np.array([yy[np.flatnonzero(good)[0], 0], 0.0 if channels == 1 else yy[np.flatnonzero(good)[0], 1],
                   max(p_grid[2], 1e-3), max(p_grid[3], 1e-3)])
    scale_b, scale_k = max(abs(x0[2]), 1.0), max(abs(x0[3]), 1.0)
    tuning = ekf_mod.EkfTuning(
        x0=x0, P0=np.diag([sd[0] ** 2 * 4 + 1e-6, (sd[-1] ** 2 * 4 if channels == 2 else 1.0),
                           (0.5 * scale_b) ** 2, (0.5 * scale_k) ** 2]),
        Q=np.diag([1e-6 * inertia ** 2, 1e-6 * scale_b ** 2, 1e-6 * scale_k ** 2]),
        R=np.diag(np.square(sd)))
    out = {"p_grid": p_grid, "w": w, "good": good}
    try:
        it = ekf_mod.iterate(t_rel, yy, inertia, tuning, max_passes=max_passes,
                             tol=0.001 * max(scale_b, scale_k))
        return {**out, "b": it.final.b, "k_s": it.final.k_s, "history": it.history, "iterations": it.iterations,
                "converged": it.converged, "track": _ekf_track(t_s, it.final)}
    except EstimationError:
        return {**out, "b": p_grid[2], "k_s": p_grid[3], "history": np.empty((0, 2)), "iterations": 0,
                "converged": False, "track": None}


def _fit_best(t_rel, t_s, y, inertia, measure, theta_f, max_passes) -> FitResult:
    channels = y.shape[1]
    # 1) hybrid EKF, noise from the data
    ekf = _data_tuned_ekf(t_rel, t_s, y, inertia, theta_f, max_passes)
    p_grid, w, good = ekf["p_grid"], ekf["w"], ekf["good"]
    ekf_b, ekf_k = ekf["b"], ekf["k_s"]
    history, iterations, converged, ekf_track = ekf["history"], ekf["iterations"], ekf["converged"], ekf["track"]
    notes = [] if ekf_track is not None else ["the EKF diverged; the output-error fit started from the grid alone"]
    # 2) output-error refinement: weighted LS of the exact free response, two rounds of noise weights
    starts = [(ekf_b, ekf_k), (p_grid[2], p_grid[3])]
    params, cov, sds = output_error_fit(t_rel[good], y[good], inertia, starts=starts, theta_f=theta_f,
                                        weights=w)
    if channels == 2:
        w = np.array([1.0 / max(s, 1e-9) for s in sds])
        params, cov, sds = output_error_fit(t_rel[good], y[good], inertia,
                                            starts=[(params[2], params[3])], theta_f=theta_f, weights=w)
    th0, om0, b, k_s, th_f = params
    theta_est, omega_est = free_response(t_rel, th0, om0, b, k_s, inertia, th_f)
    if k_s <= 0:
        notes.append("the net stiffness is not positive: the fitted model is unstable, check the record")
    ses = [standard_error(cov[i, i]) for i in (2, 3, 4)]
    if not (np.isfinite(ses[0]) and np.isfinite(ses[1])):
        notes.append(NO_STANDARD_ERROR_NOTE)
    return FitResult(method="best", measure=measure, inertia_kgm2=inertia, b=float(b),
                     b_se=ses[0], k_s=float(k_s), k_s_se=ses[1],
                     theta_f=float(th_f), theta_f_se=ses[2] if theta_f is None else 0.0,
                     iterations=iterations, converged=bool(converged), t_s=t_s, theta_est=theta_est,
                     omega_est=omega_est, pass_history=history, residual_sd=sds, notes=tuple(notes),
                     ekf_track=ekf_track)


NO_STANDARD_ERROR_NOTE = ("the fit's covariance is not positive for b or k_s (the record cannot tell them apart): "
                          "no standard error for it")


@dataclass(frozen=True)
class Stiffness:
    """k = k_s + m g h (N m/rad), its SE (from k_s; m and h taken as known) and k / (m g h)."""

    k: float
    k_se: float
    mgh: float

    @property
    def k_over_mgh(self) -> float:
        return self.k / self.mgh


def total_stiffness(fit: FitResult, mass_kg: float, h_m: float) -> Stiffness:
    mgh = mass_kg * G_M_S2 * h_m
    return Stiffness(k=fit.k_s + mgh, k_se=fit.k_s_se, mgh=mgh)
