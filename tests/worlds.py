"""Trials written by the tests, not by the virtual lab: the nonlinear pendulum (sin theta) from a prescribed
still hold, a reaction torque after the release that fades exponentially (a shape the estimator's
held-then-fading model only approximates when it is not held), marker noise (white, or partly slowly varying).
Returns the markers, so every test goes through the same sway-angle and analysis code as a recording."""

import numpy as np
from scipy.integrate import solve_ivp

G = 9.81


def hold_release_trial(seed, *, zeta, reaction_nm, tau_s=0.12, noise_rad=0.002, slow_fraction=0.0, direction_deg=30.0,
                       k_s=260.0, push=0.08, mass=72.0, h=0.97, slow_tau_s=0.3):
    """slow_fraction: the part of the marker noise variance that varies slowly (AR(1) of time constant
    slow_tau_s)."""
    rng = np.random.default_rng(seed)
    inertia, mgh = mass * h * h, mass * G * h
    k, b = k_s + mgh, 2 * zeta * np.sqrt(inertia * k_s)
    lean = 0.015
    theta_ref = lean - mgh * np.sin(lean) / k
    t_rel = 3.3
    t = np.arange(0, t_rel + 9.0, 1 / 30) + 0.011
    theta = np.empty_like(t)
    before = t < t_rel
    s = np.clip((t[before] - 1.0) / 1.0, 0, 1)
    theta[before] = lean - push * s * s * (3 - 2 * s)

    def rhs(tt, x):
        u = reaction_nm * np.exp(-(tt - t_rel) / tau_s)
        return [x[1], (-b * x[1] - k * (x[0] - theta_ref) + mgh * np.sin(x[0]) + u) / inertia]

    sol = solve_ivp(rhs, (t_rel, t[-1] + 1e-9), [lean - push, 0.0], t_eval=t[~before], rtol=1e-10, atol=1e-12,
                    max_step=0.01)
    theta[~before] = sol.y[0]
    sd = noise_rad * h * 1000
    phi = np.exp(-1 / (30.0 * slow_tau_s))
    slow = np.zeros((len(t), 3))
    e = rng.normal(0, sd * np.sqrt(slow_fraction) * np.sqrt(1 - phi ** 2), (len(t), 3))
    for i in range(1, len(t)):
        slow[i] = phi * slow[i - 1] + e[i]
    fwd = np.array([np.cos(np.radians(direction_deg)), np.sin(np.radians(direction_deg)), 0.0])
    ankle = np.tile([50.0, -30.0, 80.0], (len(t), 1))
    cog = ankle + h * 1000 * (np.sin(theta)[:, None] * fwd + np.cos(theta)[:, None] * [0, 0, 1])
    cog += rng.normal(0, sd * np.sqrt(1 - slow_fraction), cog.shape) + slow
    return t, ankle, cog, mass, {"k": k, "k_s": k_s, "b": b}


