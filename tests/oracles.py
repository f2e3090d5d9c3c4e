"""References the code is checked against, kept out of the shipped package: the paper's synthetic record
(section II.F), the EKF's propagation by solve_ivp and a filter pass in plain Python around filterpy's own
`ExtendedKalmanFilter.update`. The tests import them; so do the benchmarks (they put tests/ on sys.path)."""

from __future__ import annotations

import numpy as np

from core.analysis import ekf
from core.analysis.pendulum import damping_ratio, free_response, net_stiffness

# --- the paper's synthetic test (section II.F) ------------------------------------------------------------

PAPER_SYNTHETIC = {"inertia": 100.0, "mass_kg": 80.0, "h_m": 1.0, "k": 1000.0, "theta0": 0.1, "omega0": 0.0,
                   "rate_hz": 10.0, "duration_s": 30.0}


def paper_synthetic_truth() -> dict:
    p = PAPER_SYNTHETIC
    k_s = net_stiffness(p["k"], p["mass_kg"], p["h_m"])
    return {"k_s": k_s, "b": float(np.sqrt(p["inertia"] * k_s)), **p}


def paper_synthetic_record(seed: int, noise_sd: float = 0.02, *, zeta: float | None = None,
                           rate_hz: float | None = None, theta_f: float = 0.0,
                           duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The paper's synthetic data: eq. 7 from x0 = [0.1, 0], I = 100, k_s = 215.2, b = sqrt(I k_s)
    (zeta 0.5) unless `zeta` is given, 10 Hz for 30 s, N(0, noise_sd) on theta and omega.

    Returns t_s (N,), y (N, 2) [theta, omega] measured (theta about 0 plus theta_f), truth dict."""
    truth = paper_synthetic_truth()
    if zeta is not None:
        truth["b"] = float(2 * zeta * np.sqrt(truth["inertia"] * truth["k_s"]))
    rate = rate_hz or truth["rate_hz"]
    duration = duration_s or truth["duration_s"]
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    theta, omega = free_response(t, truth["theta0"], truth["omega0"], truth["b"], truth["k_s"],
                                 truth["inertia"])
    rng = np.random.default_rng(seed)
    y = np.column_stack([theta + theta_f, omega]) + rng.normal(0.0, noise_sd, (t.size, 2))
    truth = {**truth, "theta_f": theta_f, "zeta": damping_ratio(truth["b"], truth["k_s"], truth["inertia"])}
    return t, y, truth


# --- the EKF's references ---------------------------------------------------------------------------------

def propagate_reference(x: np.ndarray, P: np.ndarray, dt: float, inertia: float, LQL: np.ndarray,
                        rtol: float = 1e-10, atol: float = 1e-12):
    """The straightforward propagation of eq. 12: solve_ivp on its 4 + 16 states."""
    from scipy.integrate import solve_ivp

    if dt <= 0:
        return x, P

    def rhs(_t, z):
        s = z[:4]
        Pm = z[4:].reshape(4, 4)
        F = np.array([[0.0, 1.0, 0.0, 0.0],
                      [-s[3] / inertia, -s[2] / inertia, -s[1] / inertia, -s[0] / inertia],
                      [0.0, 0.0, 0.0, 0.0],
                      [0.0, 0.0, 0.0, 0.0]])
        dx = [s[1], (-s[2] * s[1] - s[3] * s[0]) / inertia, 0.0, 0.0]
        dP = F @ Pm + Pm @ F.T + LQL
        return np.concatenate([dx, dP.reshape(-1)])

    sol = solve_ivp(rhs, (0.0, dt), np.concatenate([x, P.reshape(-1)]), method="RK45", rtol=rtol, atol=atol)
    z = sol.y[:, -1]
    Pn = z[4:].reshape(4, 4)
    return z[:4], 0.5 * (Pn + Pn.T)


_H_FULL = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def run_pass_filterpy(t_s, y, inertia, x0, P0, Q, R, propagator=ekf.propagate) -> ekf.EkfPass:
    """One pass as ekf.run_pass computes it, in Python: `propagator` between samples (ekf.propagate, or
    propagate_reference) and filterpy's ExtendedKalmanFilter.update at each sample. Same signature as
    ekf.run_pass plus the propagator, so `functools.partial` of it serves as ekf.iterate's pass_runner."""
    from filterpy.kalman import ExtendedKalmanFilter

    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    LQL = ekf.noise_intensity(Q, inertia)
    R = np.asarray(R, dtype=float)
    m = y.shape[1]
    kf = ExtendedKalmanFilter(dim_x=4, dim_z=m)
    kf.x = np.array(x0, dtype=float)
    kf.P = np.array(P0, dtype=float)
    n = len(t_s)
    states = np.empty((n, 4))
    pdiag = np.empty((n, 4))
    t_prev = t_s[0]
    H_full = _H_FULL[:m]
    for i in range(n):
        kf.x, kf.P = propagator(kf.x, kf.P, t_s[i] - t_prev, inertia, LQL)
        t_prev = t_s[i]
        yi = y[i]
        seen = np.isfinite(yi)
        if seen.all():
            H = H_full
            kf.update(yi, lambda _x, H=H: H, lambda x, H=H: H @ x, R=R)
        elif seen.any():
            H = H_full[seen]
            kf.update(yi[seen], lambda _x, H=H: H, lambda x, H=H: H @ x, R=R[np.ix_(seen, seen)])
        states[i] = kf.x
        pdiag[i] = np.diag(kf.P)
    return ekf.EkfPass(states=states, P_diag=pdiag, P_final=kf.P.copy())
