"""Bounded nonlinear least squares: scipy.optimize.least_squares(method="trf", x_scale="jac", tr_solver="exact",
loss "linear") step for step, its linear algebra compiled.

The release model's fits and every step of its profiles are small problems (3-7 parameters, a few hundred
residuals) solved many times over: in scipy's Trust Region Reflective most of the time went to its own
per-iteration work on arrays of 3-7 numbers (the Coleman-Li scaling, the SVD's set-up, the reflected and
anti-gradient steps), about twice the time of the residuals themselves. Here the same algorithm (Branch, Coleman
& Li 1999, as scipy 1.17's trf_bounds and its helpers write it: the same scaling, trust-region solution by one
SVD and More's root finding, the same step selection, radius update and termination tests) runs its linear
algebra in compiled kernels (an iteration calls three: the scaled problem and its SVD, each trial step, the new
gradient); the residuals and their Jacobian stay the caller's Python.
tests/test_trust_region.py holds it to scipy's iterates and ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.compiled import compiled

EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class BoundedFit:
    """x: (n,) the end; cost: half the sum of squared residuals there; fun: (m,) the residuals; jac: (m, n) their
    Jacobian; status: scipy's (0 evaluations used up, 1 gtol, 2 ftol, 3 xtol, 4 ftol and xtol); nfev, njev."""

    x: np.ndarray
    cost: float
    fun: np.ndarray
    jac: np.ndarray
    status: int
    nfev: int
    njev: int

    @property
    def success(self) -> bool:
        return self.status > 0


@compiled(error_model="numpy")  # inf and NaN where numpy gives them, as in scipy
def _strictly_feasible(x, lb, ub, rstep):
    """scipy's make_strictly_feasible: x moved inside the bounds (by rstep relative, or one ulp when rstep is 0)."""
    out = x.copy()
    for i in range(x.size):
        lower_dist = x[i] - lb[i]
        upper_dist = ub[i] - x[i]
        if rstep == 0.0:
            if x[i] >= ub[i]:
                out[i] = np.nextafter(ub[i], lb[i])
            elif x[i] <= lb[i]:
                out[i] = np.nextafter(lb[i], ub[i])
        else:
            lower = np.isfinite(lb[i]) and lower_dist <= min(upper_dist, rstep * max(1.0, abs(lb[i])))
            upper = np.isfinite(ub[i]) and upper_dist <= min(lower_dist, rstep * max(1.0, abs(ub[i])))
            if upper:
                out[i] = ub[i] - rstep * max(1.0, abs(ub[i]))
            elif lower:
                out[i] = lb[i] + rstep * max(1.0, abs(lb[i]))
        if out[i] < lb[i] or out[i] > ub[i]:
            out[i] = 0.5 * (lb[i] + ub[i])
    return out


@compiled(error_model="numpy")
def _scaling(x, g, lb, ub):
    """Coleman-Li's scaling vector v (n,) and its derivative dv (n,) (scipy's CL_scaling_vector)."""
    n = x.size
    v = np.ones(n)
    dv = np.zeros(n)
    for i in range(n):
        if g[i] < 0 and np.isfinite(ub[i]):
            v[i] = ub[i] - x[i]
            dv[i] = -1.0
        if g[i] > 0 and np.isfinite(lb[i]):
            v[i] = x[i] - lb[i]
            dv[i] = 1.0
    return v, dv


@compiled(error_model="numpy")
def _gradient_norm(x, g, lb, ub):
    v, _ = _scaling(x, g, lb, ub)
    return np.max(np.abs(g * v))


@compiled(error_model="numpy")
def _gradient_and_scale(J, f, scale_inv_old):
    """The cost's gradient J^T f (n,) and the Jacobian's column norms as the variables' scale (never below the
    last ones; 1 for a zero column on the first call, when scale_inv_old is empty). Loops: numba compiles them
    in a fraction of the time of the array expressions."""
    m, n = J.shape
    g = np.zeros(n)
    squares = np.zeros(n)
    for i in range(m):
        for j in range(n):
            g[j] += J[i, j] * f[i]
            squares[j] += J[i, j] * J[i, j]
    scale_inv = np.sqrt(squares)
    for j in range(n):
        if scale_inv_old.size == 0:
            if scale_inv[j] == 0.0:
                scale_inv[j] = 1.0
        elif scale_inv_old[j] > scale_inv[j]:
            scale_inv[j] = scale_inv_old[j]
    return g, scale_inv


@compiled(error_model="numpy")
def _iteration(x, g, lb, ub, scale_inv, J, f):
    """The iteration's scaled problem: d (n,), diag_h (n,), g_h (n,), J_h (m, n), and the SVD of the augmented
    Jacobian [J_h; diag(diag_h)^0.5]: uf (n,), s (n,), V (n, n)."""
    m, n = J.shape
    v, dv = _scaling(x, g, lb, ub)
    d = np.empty(n)
    diag_h = np.empty(n)
    g_h = np.empty(n)
    for j in range(n):
        if dv[j] != 0.0:
            v[j] *= scale_inv[j]
        scale = 1.0 / scale_inv[j]
        d[j] = v[j] ** 0.5 * scale
        diag_h[j] = g[j] * dv[j] * scale
        g_h[j] = d[j] * g[j]
    augmented = np.zeros((m + n, n))
    for i in range(m):
        for j in range(n):
            augmented[i, j] = J[i, j] * d[j]
    for j in range(n):
        augmented[m + j, j] = diag_h[j] ** 0.5
    U, s, VT = np.linalg.svd(augmented, full_matrices=False)
    uf = np.zeros(n)
    for i in range(m):
        for j in range(n):
            uf[j] += U[i, j] * f[i]
    return d, diag_h, g_h, augmented[:m].copy(), uf, s, VT.T.copy()


@compiled(error_model="numpy")
def _dot(a, b):
    """a . b for (n,) vectors, as a loop (numba compiles BLAS's bindings for every signature, slowly)."""
    total = 0.0
    for i in range(a.size):
        total += a[i] * b[i]
    return total


@compiled(error_model="numpy")
def _matvec(A, x):
    """A (m, n) times x (n,)."""
    m, n = A.shape
    out = np.zeros(m)
    for i in range(m):
        for j in range(n):
            out[i] += A[i, j] * x[j]
    return out


@compiled(error_model="numpy")
def _norm(x):
    """The Euclidean norm of x (n,) (np.linalg.norm compiles several times slower)."""
    total = 0.0
    for value in x:
        total += value * value
    return math.sqrt(total)


@compiled(error_model="numpy")
def _phi_and_derivative(alpha, suf, s, Delta):
    denom = s ** 2 + alpha
    p_norm = _norm(suf / denom)
    return p_norm - Delta, -np.sum(suf ** 2 / denom ** 3) / p_norm


@compiled(error_model="numpy")
def _trust_region_step(n, m, uf, s, V, Delta, initial_alpha):
    """scipy's solve_lsq_trust_region (More's method with one SVD): (p_h (n,), alpha)."""
    suf = s * uf
    full_rank = m >= n and s[-1] > EPS * m * s[0]
    if full_rank:
        p = -_matvec(V, uf / s)
        if _norm(p) <= Delta:
            return p, 0.0
    alpha_upper = _norm(suf) / Delta
    if full_rank:
        phi, phi_prime = _phi_and_derivative(0.0, suf, s, Delta)
        alpha_lower = -phi / phi_prime
    else:
        alpha_lower = 0.0
    if not full_rank and initial_alpha == 0.0:
        alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
    else:
        alpha = initial_alpha
    for _ in range(10):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
        phi, phi_prime = _phi_and_derivative(alpha, suf, s, Delta)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = max(alpha_lower, alpha - ratio)
        alpha -= (phi + Delta) * ratio / Delta
        if abs(phi) < 0.01 * Delta:
            break
    p = -_matvec(V, suf / (s ** 2 + alpha))
    p *= Delta / _norm(p)
    return p, alpha


@compiled(error_model="numpy")
def _quadratic(J, g, s, diag):
    """0.5 s^T (J^T J + diag) s + g^T s."""
    Js = _matvec(J, s)
    return 0.5 * (_dot(Js, Js) + _dot(s * diag, s)) + _dot(s, g)


@compiled(error_model="numpy")
def _to_bound(x, s, lb, ub):
    """The step t >= 0 along s to the first bound, and which variables it hits (-1, 0, 1) (step_size_to_bound)."""
    n = x.size
    steps = np.full(n, np.inf)
    for i in range(n):
        if s[i] != 0.0:
            steps[i] = max((lb[i] - x[i]) / s[i], (ub[i] - x[i]) / s[i])
    min_step = np.min(steps)
    hits = np.zeros(n)
    for i in range(n):
        if steps[i] == min_step:
            hits[i] = np.sign(s[i])
    return min_step, hits


@compiled(error_model="numpy")
def _minimize_1d(a, b, lower, upper, c):
    """min of t (a t + b) + c over [lower, upper]: (t, value), scipy's order of candidates and ties."""
    t_best, y_best = lower, lower * (a * lower + b) + c
    y = upper * (a * upper + b) + c
    if y < y_best:
        t_best, y_best = upper, y
    if a != 0.0:
        extremum = -0.5 * b / a
        if lower < extremum < upper:
            y = extremum * (a * extremum + b) + c
            if y < y_best:
                t_best, y_best = extremum, y
    return t_best, y_best


@compiled(error_model="numpy")
def _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta):
    """scipy's trf select_step: the trust-region step, its reflection off the first bound, or the scaled
    anti-gradient, whichever the quadratic model says is lowest: (step, step_h, predicted reduction)."""
    inside = True
    for i in range(x.size):
        if not (lb[i] <= x[i] + p[i] <= ub[i]):
            inside = False
    if inside:
        return p, p_h, -_quadratic(J_h, g_h, p_h, diag_h)
    p_stride, hits = _to_bound(x, p, lb, ub)
    r_h = p_h.copy()
    for i in range(x.size):
        if hits[i] != 0.0:
            r_h[i] *= -1.0
    r = d * r_h
    p = p * p_stride
    p_h = p_h * p_stride
    x_on_bound = x + p
    # where the reflected direction leaves the trust region (scipy's intersect_trust_region, its positive root)
    qa = _dot(r_h, r_h)
    qb = _dot(p_h, r_h)
    qc = _dot(p_h, p_h) - Delta ** 2
    root = math.sqrt(qb * qb - qa * qc)
    q = -(qb + math.copysign(root, qb))
    to_tr = max(q / qa, qc / q)
    to_bound, _ = _to_bound(x_on_bound, r, lb, ub)
    r_stride = min(to_bound, to_tr)
    if r_stride > 0:
        r_stride_l = (1 - theta) * p_stride / r_stride
        r_stride_u = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_stride_l = 0.0
        r_stride_u = -1.0
    if r_stride_l <= r_stride_u:
        v = _matvec(J_h, r_h)
        a = 0.5 * (_dot(v, v) + _dot(r_h * diag_h, r_h))
        u = _matvec(J_h, p_h)
        b = _dot(g_h, r_h) + _dot(u, v) + _dot(p_h * diag_h, r_h)
        c = 0.5 * _dot(u, u) + _dot(g_h, p_h) + 0.5 * _dot(p_h * diag_h, p_h)
        r_stride, r_value = _minimize_1d(a, b, r_stride_l, r_stride_u, c)
        r_h = r_h * r_stride + p_h
        r = r_h * d
    else:
        r_value = np.inf
    p = p * theta
    p_h = p_h * theta
    p_value = _quadratic(J_h, g_h, p_h, diag_h)
    ag_h = -g_h
    ag = d * ag_h
    to_tr = Delta / _norm(ag_h)
    to_bound, _ = _to_bound(x, ag, lb, ub)
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    v = _matvec(J_h, ag_h)
    a = 0.5 * (_dot(v, v) + _dot(ag_h * diag_h, ag_h))
    b = _dot(g_h, ag_h)
    ag_stride, ag_value = _minimize_1d(a, b, 0.0, ag_stride, 0.0)
    ag_h = ag_h * ag_stride
    ag = ag * ag_stride
    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return ag, ag_h, -ag_value


@compiled(error_model="numpy")
def _propose(x, J_h, diag_h, g_h, d, uf, s, V, Delta, alpha, lb, ub, theta):
    """One trial step: (x_new (n,), the step's norm, its scaled norm, the predicted reduction, alpha)."""
    m, n = J_h.shape
    p_h, alpha = _trust_region_step(n, m, uf, s, V, Delta, alpha)
    step, step_h, predicted = _select_step(x, J_h, diag_h, g_h, d * p_h, p_h, d, Delta, lb, ub, theta)
    x_new = _strictly_feasible(x + step, lb, ub, 0.0)
    return x_new, _norm(step), _norm(step_h), predicted, alpha


def least_squares(fun, jac, x0, lb, ub, *, ftol: float = 1e-8, xtol: float = 1e-8, gtol: float = 1e-8,
                  max_nfev: int | None = None) -> BoundedFit:
    """Minimise 0.5 |fun(x)|^2 over lb <= x <= ub, as scipy.optimize.least_squares(fun, x0, jac=jac,
    bounds=(lb, ub), method="trf", x_scale="jac", ftol, xtol, gtol, max_nfev) does. fun(x) -> (m,) residuals;
    jac(x) -> (m, n), called right after fun(x) at the same x; x0, lb, ub: (n,), x0 inside the bounds.
    Raises ValueError, as scipy does, for residuals that are not finite at x0."""
    lb, ub = np.asarray(lb, float), np.asarray(ub, float)
    x0 = np.atleast_1d(np.asarray(x0, float))
    if not np.all((x0 >= lb) & (x0 <= ub)):
        raise ValueError("Initial guess is outside of provided bounds")
    x = _strictly_feasible(x0, lb, ub, 1e-10)
    f = np.ascontiguousarray(fun(x), dtype=float)
    if not np.all(np.isfinite(f)):
        raise ValueError("Residuals are not finite in the initial point.")
    J = np.ascontiguousarray(jac(x), dtype=float)
    nfev = njev = 1
    max_nfev = x.size * 100 if max_nfev is None else max_nfev
    cost = 0.5 * float(np.dot(f, f))
    g, scale_inv = _gradient_and_scale(J, f, np.empty(0))
    v, dv = _scaling(x, g, lb, ub)
    v[dv != 0] *= scale_inv[dv != 0]
    Delta = float(_norm(x * scale_inv / v ** 0.5)) or 1.0
    alpha = 0.0
    status = None
    while True:
        g_norm = float(_gradient_norm(x, g, lb, ub))
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        d, diag_h, g_h, J_h, uf, s, V = _iteration(x, g, lb, ub, scale_inv, J, f)
        theta = max(0.995, 1.0 - g_norm)
        actual_reduction = -1.0
        while actual_reduction <= 0 and nfev < max_nfev:
            x_new, step_norm, step_h_norm, predicted, alpha = _propose(x, J_h, diag_h, g_h, d, uf, s, V, Delta,
                                                                      alpha, lb, ub, theta)
            f_new = np.ascontiguousarray(fun(x_new), dtype=float)
            nfev += 1
            if not np.all(np.isfinite(f_new)):
                Delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * float(np.dot(f_new, f_new))
            actual_reduction = cost - cost_new
            # the radius (scipy's update_tr_radius)
            if predicted > 0:
                ratio = actual_reduction / predicted
            elif predicted == actual_reduction == 0:
                ratio = 1.0
            else:
                ratio = 0.0
            Delta_new = Delta
            if ratio < 0.25:
                Delta_new = 0.25 * step_h_norm
            elif ratio > 0.75 and step_h_norm > 0.95 * Delta:
                Delta_new = 2.0 * Delta
            # termination (scipy's check_termination)
            ftol_met = actual_reduction < ftol * cost and ratio > 0.25
            xtol_met = step_norm < xtol * (xtol + float(_norm(x)))
            if ftol_met or xtol_met:
                status = 4 if ftol_met and xtol_met else 2 if ftol_met else 3
                break
            alpha *= Delta / Delta_new
            Delta = Delta_new
        if actual_reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = np.ascontiguousarray(jac(x), dtype=float)
            njev += 1
            g, scale_inv = _gradient_and_scale(J, f, scale_inv)
    return BoundedFit(x=x, cost=cost, fun=f, jac=J, status=0 if status is None else status, nfev=nfev, njev=njev)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels on a small problem that meets a bound."""
    t = np.linspace(0.0, 1.0, 12)
    y = 2.0 * np.exp(-3.0 * t)

    def residuals(q):
        return q[0] * np.exp(-q[1] * t) - y

    def jacobian(q):
        e = np.exp(-q[1] * t)
        return np.column_stack([e, -q[0] * t * e])

    least_squares(residuals, jacobian, np.array([0.5, 1.0]), np.array([0.0, 0.0]), np.array([1.5, 10.0]))
