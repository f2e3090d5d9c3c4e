"""The augmented-state hybrid EKF of the paper (eq. 8-13).

State x = [theta, omega, b, k_s] (rad, rad/s, N m s/rad, N m/rad); theta about the equilibrium theta_f.
    x1' = x2;  x2' = (w_s - x3 x2 - x4 x1) / I_h;  x3' = w_B;  x4' = w_Ks          (eq. 8)
Between samples x' = f(x, 0) and P' = F P + P F^T + L Q L^T are integrated in continuous time (eq. 12);
at each sample the Joseph-form update of eq. 13 (filterpy's ExtendedKalmanFilter.update, fused and compiled).

The propagation is exact for x (for fixed b, k_s the (theta, omega) flow is linear, so it is the matrix
exponential, with the flow's sensitivities to b and k_s from the exponential of the block-triangular
system) and the transition matrix; the process-noise integral uses Simpson's rule on the exact transition
(error O(dt^5)). tests/oracles.py holds the references it is checked against: the same by solve_ivp, and a
pass in plain Python around filterpy's own `ExtendedKalmanFilter.update`.

Speed: the propagation's scalar 2x2 blocks and a fused form of filterpy's Joseph update (H picks theta or
theta and omega, so P H^T is a column slice) are compiled with numba, and a whole pass runs in one compiled
loop; the tests hold it to the same numbers as filterpy's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.compiled import compiled as _kernel
from core.errors import EstimationError


MEASURES = ("theta", "theta+omega")
# Keep ||A h|| small so the Taylor series below converges to machine precision in few terms.
_MAX_NORM_STEP = 0.6
_TAYLOR_ORDER = 10


@dataclass(frozen=True)
class EkfTuning:
    """x0: (4,) initial [theta, omega, b, k_s]; P0: (4, 4); Q: (3, 3) intensity of [w_s, w_B, w_Ks]
    (w_s a torque, N m); R: (m, m) measurement noise covariance (rad^2, rad^2/s^2)."""

    x0: np.ndarray
    P0: np.ndarray
    Q: np.ndarray
    R: np.ndarray


def paper_tuning(measure: str = "theta+omega") -> EkfTuning:
    """Eq. 14: P0 = diag(1, 1, 100, 100), x0 = [0, 0, 250, 250], Q = 0.1 I3, R = 0.001 I."""
    m = 2 if measure == "theta+omega" else 1
    return EkfTuning(x0=np.array([0.0, 0.0, 250.0, 250.0]), P0=np.diag([1.0, 1.0, 100.0, 100.0]),
                     Q=0.1 * np.eye(3), R=0.001 * np.eye(m))


@_kernel
def _series(h: float, a: float, c: float, inv_i: float):
    """e^{M h} for the block-triangular system of (theta, omega) and its sensitivities to b and k_s.

    A = [[0, 1], [-a, -c]], dA/db = [[0, 0], [0, -1/I]], dA/dk_s = [[0, 0], [-1/I, 0]].
    Returns E (e^{A h}) and Gb, Gk (d e^{A h} / d b, d k_s), each as 4 floats row-major."""
    # running Taylor terms T_n = (A h)^n / n!, S_n = sensitivity terms; scalars for speed on 2x2 blocks
    t00, t01, t10, t11 = 1.0, 0.0, 0.0, 1.0
    e00, e01, e10, e11 = 1.0, 0.0, 0.0, 1.0
    b00 = b01 = b10 = b11 = 0.0
    k00 = k01 = k10 = k11 = 0.0
    gb00 = gb01 = gb10 = gb11 = 0.0
    gk00 = gk01 = gk10 = gk11 = 0.0
    for n in range(1, _TAYLOR_ORDER + 1):
        s = h / n
        # S_n = (A S_{n-1} + D T_{n-1}) h / n; A M = [[m10, m11], [-a m00 - c m10, -a m01 - c m11]]
        nb00, nb01 = b10 * s, b11 * s
        nb10 = (-a * b00 - c * b10 - inv_i * t10) * s
        nb11 = (-a * b01 - c * b11 - inv_i * t11) * s
        nk00, nk01 = k10 * s, k11 * s
        nk10 = (-a * k00 - c * k10 - inv_i * t00) * s
        nk11 = (-a * k01 - c * k11 - inv_i * t01) * s
        nt00, nt01 = t10 * s, t11 * s
        nt10 = (-a * t00 - c * t10) * s
        nt11 = (-a * t01 - c * t11) * s
        t00, t01, t10, t11 = nt00, nt01, nt10, nt11
        b00, b01, b10, b11 = nb00, nb01, nb10, nb11
        k00, k01, k10, k11 = nk00, nk01, nk10, nk11
        e00 += t00; e01 += t01; e10 += t10; e11 += t11
        gb00 += b00; gb01 += b01; gb10 += b10; gb11 += b11
        gk00 += k00; gk01 += k01; gk10 += k10; gk11 += k11
    return (e00, e01, e10, e11), (gb00, gb01, gb10, gb11), (gk00, gk01, gk10, gk11)


@_kernel
def _mm(A, B):
    """2x2 product of row-major 4-tuples."""
    return (A[0] * B[0] + A[1] * B[2], A[0] * B[1] + A[1] * B[3],
            A[2] * B[0] + A[3] * B[2], A[2] * B[1] + A[3] * B[3])


@_kernel
def _mmt(A, B):
    """A B^T for row-major 2x2 4-tuples."""
    return (A[0] * B[0] + A[1] * B[1], A[0] * B[2] + A[1] * B[3],
            A[2] * B[0] + A[3] * B[1], A[2] * B[2] + A[3] * B[3])


@_kernel
def _sensitivity(Gb, Gk, th, om):
    """d x12(h) / d (b, k_s) for start state (th, om): a 2x2 block, columns b and k_s."""
    return (Gb[0] * th + Gb[1] * om, Gk[0] * th + Gk[1] * om,
            Gb[2] * th + Gb[3] * om, Gk[2] * th + Gk[3] * om)


@_kernel
def _congruence(A, g, Pxx, Pxp, Ppp):
    """Phi P Phi^T for Phi = [[A, g], [0, I]] on the blocks of a symmetric 4x4 P (2x2 row-major tuples)."""
    APxp = _mm(A, Pxp)
    gPpp = _mm(g, Ppp)
    cross = _mmt(APxp, g)
    xx = _mmt(_mm(A, Pxx), A)
    ggt = _mmt(gPpp, g)
    Pxx_new = (xx[0] + cross[0] + cross[0] + ggt[0],
               xx[1] + cross[1] + cross[2] + ggt[1],
               xx[2] + cross[2] + cross[1] + ggt[2],
               xx[3] + cross[3] + cross[3] + ggt[3])
    Pxp_new = (APxp[0] + gPpp[0], APxp[1] + gPpp[1], APxp[2] + gPpp[2], APxp[3] + gPpp[3])
    return Pxx_new, Pxp_new


@_kernel
def _noise_xx(A, g, qs, qb, qk):
    """The theta-omega block of Phi Lq Phi^T with Lq = diag(0, qs, qb, qk)."""
    return (A[1] * A[1] * qs + g[0] * g[0] * qb + g[1] * g[1] * qk,
            A[1] * A[3] * qs + g[0] * g[2] * qb + g[1] * g[3] * qk,
            A[1] * A[3] * qs + g[0] * g[2] * qb + g[1] * g[3] * qk,
            A[3] * A[3] * qs + g[2] * g[2] * qb + g[3] * g[3] * qk)


def noise_intensity(Q: np.ndarray, inertia: float) -> np.ndarray:
    """L Q L^T with L = df/dw = [[0,0,0],[1/I,0,0],[0,1,0],[0,0,1]] (4, 4)."""
    L = np.zeros((4, 3))
    L[1, 0] = 1.0 / inertia
    L[2, 1] = 1.0
    L[3, 2] = 1.0
    return L @ Q @ L.T


@_kernel
def _propagate_blocks(th, om, b, k_s, Pxx, Pxp, Ppp, dt, inv_i, qs, qb, qk):
    """The exact propagation on scalars: theta, omega and the three 2x2 blocks of P (row-major tuples)."""
    a, c = k_s * inv_i, b * inv_i
    norm = abs(a) + abs(c) + 1.0
    n_sub = max(1, math.ceil(dt * norm / _MAX_NORM_STEP))
    tau = dt / n_sub
    E, Gb, Gk = _series(0.5 * tau, a, c, inv_i)
    E2 = _mm(E, E)
    w = tau / 6.0
    for _ in range(n_sub):
        g1 = _sensitivity(Gb, Gk, th, om)
        th_m = E[0] * th + E[1] * om
        om_m = E[2] * th + E[3] * om
        g2 = _sensitivity(Gb, Gk, th_m, om_m)
        th = E[0] * th_m + E[1] * om_m
        om = E[2] * th_m + E[3] * om_m
        Eg1 = _mm(E, g1)
        g = (Eg1[0] + g2[0], Eg1[1] + g2[1], Eg1[2] + g2[2], Eg1[3] + g2[3])
        Pxx, Pxp = _congruence(E2, g, Pxx, Pxp, Ppp)
        # Simpson on the exact transition: tau/6 (Phi(tau,0) Lq Phi^T + 4 Phi(tau,tau/2) Lq Phi^T + Lq)
        n_full = _noise_xx(E2, g, qs, qb, qk)
        n_half = _noise_xx(E, g2, qs, qb, qk)
        Pxx = (Pxx[0] + w * (n_full[0] + 4.0 * n_half[0]),
               Pxx[1] + w * (n_full[1] + 4.0 * n_half[1]),
               Pxx[2] + w * (n_full[2] + 4.0 * n_half[2]),
               Pxx[3] + w * (n_full[3] + 4.0 * n_half[3] + qs))
        Pxp = (Pxp[0] + w * (g[0] * qb + 4.0 * g2[0] * qb), Pxp[1] + w * (g[1] * qk + 4.0 * g2[1] * qk),
               Pxp[2] + w * (g[2] * qb + 4.0 * g2[2] * qb), Pxp[3] + w * (g[3] * qk + 4.0 * g2[3] * qk))
        Ppp = (Ppp[0] + tau * qb, Ppp[1], Ppp[2], Ppp[3] + tau * qk)
    return th, om, Pxx, Pxp, Ppp


@_kernel
def _propagate_inplace(x, P, dt, inv_i, qs, qb, qk):
    """x: (4,), P: (4, 4) symmetric, both overwritten with the propagated values."""
    Pxx = (P[0, 0], P[0, 1], P[1, 0], P[1, 1])
    Pxp = (P[0, 2], P[0, 3], P[1, 2], P[1, 3])
    Ppp = (P[2, 2], P[2, 3], P[3, 2], P[3, 3])
    th, om, Pxx, Pxp, Ppp = _propagate_blocks(x[0], x[1], x[2], x[3], Pxx, Pxp, Ppp, dt, inv_i, qs, qb, qk)
    x[0] = th
    x[1] = om
    sym01 = 0.5 * (Pxx[1] + Pxx[2])
    sym23 = 0.5 * (Ppp[1] + Ppp[2])
    P[0, 0] = Pxx[0]
    P[0, 1] = sym01
    P[1, 0] = sym01
    P[1, 1] = Pxx[3]
    P[0, 2] = P[2, 0] = Pxp[0]
    P[0, 3] = P[3, 0] = Pxp[1]
    P[1, 2] = P[2, 1] = Pxp[2]
    P[1, 3] = P[3, 1] = Pxp[3]
    P[2, 2] = Ppp[0]
    P[2, 3] = sym23
    P[3, 2] = sym23
    P[3, 3] = Ppp[3]


@_kernel
def _joseph_update(x, P, z, seen, R):
    """filterpy's ExtendedKalmanFilter.update for H = the rows of I4 where `seen` (theta, omega), in place:
    S = H P H^T + R, K = P H^T S^-1, x += K (z - H x), P = (I - K H) P (I - K H)^T + K R K^T.
    x: (4,), P: (4, 4), z: (m,), seen: (m,) bool, R: (m, m); m = 1 or 2."""
    idx = np.empty(2, dtype=np.int64)
    ms = 0
    for j in range(z.shape[0]):
        if seen[j]:
            idx[ms] = j
            ms += 1
    if ms == 0:
        return
    K = np.zeros((4, 2))
    if ms == 1:
        i0 = idx[0]
        s = P[i0, i0] + R[i0, i0]
        for r in range(4):
            K[r, 0] = P[r, i0] / s
    else:
        i0, i1 = idx[0], idx[1]
        s00 = P[i0, i0] + R[i0, i0]
        s01 = P[i0, i1] + R[i0, i1]
        s10 = P[i1, i0] + R[i1, i0]
        s11 = P[i1, i1] + R[i1, i1]
        det = s00 * s11 - s01 * s10
        si00, si01, si10, si11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        for r in range(4):
            K[r, 0] = P[r, i0] * si00 + P[r, i1] * si10
            K[r, 1] = P[r, i0] * si01 + P[r, i1] * si11
    innov0 = z[idx[0]] - x[idx[0]]
    innov1 = z[idx[1]] - x[idx[1]] if ms == 2 else 0.0
    for r in range(4):
        x[r] += K[r, 0] * innov0 + K[r, 1] * innov1
    A = np.eye(4)  # I - K H
    for r in range(4):
        for j in range(ms):
            A[r, idx[j]] -= K[r, j]
    AP = np.zeros((4, 4))
    for r in range(4):
        for c in range(4):
            acc = 0.0
            for q in range(4):
                acc += A[r, q] * P[q, c]
            AP[r, c] = acc
    for r in range(4):
        for c in range(4):
            acc = 0.0
            for q in range(4):
                acc += AP[r, q] * A[c, q]
            for j in range(ms):
                for l in range(ms):
                    acc += K[r, j] * R[idx[j], idx[l]] * K[c, l]
            P[r, c] = acc


@_kernel
def _pass_kernel(t_s, y, inv_i, x0, P0, qs, qb, qk, R):
    """A whole pass: y (N, m) with NaN = missing. Returns states (N, 4), P_diag (N, 4), P_final (4, 4)."""
    n, m = y.shape
    x = x0.copy()
    P = P0.copy()
    states = np.empty((n, 4))
    pdiag = np.empty((n, 4))
    seen = np.empty(m, dtype=np.bool_)
    t_prev = t_s[0]
    for i in range(n):
        dt = t_s[i] - t_prev
        if dt > 0:
            _propagate_inplace(x, P, dt, inv_i, qs, qb, qk)
        t_prev = t_s[i]
        for j in range(m):
            seen[j] = np.isfinite(y[i, j])
        _joseph_update(x, P, y[i], seen, R)
        for r in range(4):
            states[i, r] = x[r]
            pdiag[i, r] = P[r, r]
    return states, pdiag, P


def propagate(x: np.ndarray, P: np.ndarray, dt: float, inertia: float, LQL: np.ndarray):
    """Integrate x' = f(x, 0), P' = F P + P F^T + L Q L^T over dt (eq. 12). x: (4,), P: (4, 4).

    LQL must be diagonal in [w_s, w_B, w_Ks] (the paper's Q is); the blocks are done in scalars for speed."""
    if dt <= 0:
        return x, P
    x_new = np.array(x, dtype=float)
    P_new = np.array(P, dtype=float)
    _propagate_inplace(x_new, P_new, float(dt), 1.0 / inertia, float(LQL[1, 1]), float(LQL[2, 2]),
                       float(LQL[3, 3]))
    return x_new, P_new


@dataclass(frozen=True)
class EkfPass:
    """One filter pass over the record. states: (N, 4) posterior x at each sample; P_diag: (N, 4)."""

    states: np.ndarray = field(repr=False)
    P_diag: np.ndarray = field(repr=False)
    P_final: np.ndarray = field(repr=False)

    @property
    def b(self) -> float:
        return float(self.states[-1, 2])

    @property
    def k_s(self) -> float:
        return float(self.states[-1, 3])


def run_pass(t_s: np.ndarray, y: np.ndarray, inertia: float, x0: np.ndarray, P0: np.ndarray, Q: np.ndarray,
             R: np.ndarray) -> EkfPass:
    """One pass of the hybrid EKF, compiled. t_s: (N,) s, strictly increasing; y: (N, m) measurements about
    theta_f (m = 1: theta; m = 2: theta, omega), NaN = missing (propagated through, no update)."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    LQL = noise_intensity(Q, inertia)
    R = np.asarray(R, dtype=float)
    states, pdiag, P_final = _pass_kernel(np.asarray(t_s, dtype=float), np.ascontiguousarray(y), 1.0 / inertia,
                                          np.asarray(x0, dtype=float), np.asarray(P0, dtype=float),
                                          float(LQL[1, 1]), float(LQL[2, 2]), float(LQL[3, 3]), R)
    return EkfPass(states=states, P_diag=pdiag, P_final=P_final)


@dataclass(frozen=True)
class IteratedEkf:
    """The paper's re-filtering (II.F): passes[-1] is the final one; history: (passes, 2) b, k_s at the end
    of each pass."""

    passes: list[EkfPass] = field(repr=False)
    history: np.ndarray
    converged: bool

    @property
    def final(self) -> EkfPass:
        return self.passes[-1]

    @property
    def iterations(self) -> int:
        return len(self.history)


def iterate(t_s, y, inertia: float, tuning: EkfTuning, *, tol: float = 0.01, max_passes: int = 100,
            keep_passes: bool = False, pass_runner=run_pass) -> IteratedEkf:
    """Re-run the filter on the same record, each pass starting from the last pass's b and k_s, until both
    change by less than `tol` (or max_passes). Only the final pass's states are kept unless keep_passes.
    pass_runner: run_pass or another implementation of one pass with its signature (the benchmark's
    references)."""
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or t_s.size < 5:
        raise EstimationError("the EKF needs at least 5 samples")
    if not np.all(np.diff(t_s) > 0):
        raise EstimationError("sample times must increase strictly")
    x0 = np.array(tuning.x0, dtype=float)
    passes: list[EkfPass] = []
    history = []
    converged = False
    for _ in range(max_passes):
        p = pass_runner(t_s, y, inertia, x0, tuning.P0, tuning.Q, tuning.R)
        if not np.all(np.isfinite(p.states[-1])):
            raise EstimationError("the EKF diverged (non-finite state); the record may not be a recoil "
                                  "transient, or the noise settings are far off")
        passes = passes + [p] if keep_passes else [p]
        history.append((p.b, p.k_s))
        change = np.abs(np.array([p.b, p.k_s]) - x0[2:])
        x0 = np.array([tuning.x0[0], tuning.x0[1], p.b, p.k_s])
        if np.all(change < tol):
            converged = True
            break
    return IteratedEkf(passes=passes, history=np.array(history), converged=converged)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the kernels now rather than on the first real trial."""
    tuning = paper_tuning()
    run_pass(np.arange(6.0), np.zeros((6, 2)), 60.0, tuning.x0, tuning.P0, tuning.Q, tuning.R)
    propagate(tuning.x0, tuning.P0, 0.1, 60.0, noise_intensity(tuning.Q, 60.0))
