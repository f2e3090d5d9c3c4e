"""The inverted-pendulum model of quiet standing (paper eq. 6-7) and simulated hold-and-release trials.

    eq. 6 (nonlinear): I_h th'' + b th' + k (th - th_ref) = m g h sin(th)
    eq. 7 (linear):    I_h th'' + b th' + k_s (th - th_f) = 0,     k_s = k - m g h

theta is the sway angle from the vertical (rad), positive in the chosen sway direction; b in N m s/rad,
k and k_s in N m/rad, I_h in kg m^2, m in kg, h in m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError

G_M_S2 = 9.81


def inertia_from_mass(mass_kg: float, h_m: float) -> float:
    """I_h = m h^2 (eq. 15): the body as a point mass at the COG marker."""
    return float(mass_kg) * float(h_m) ** 2


def net_stiffness(k: float, mass_kg: float, h_m: float) -> float:
    return k - mass_kg * G_M_S2 * h_m


def damping_ratio(b: float, k_s: float, inertia: float) -> float:
    """zeta = b / (2 sqrt(I k_s)); NaN when k_s <= 0 (the linear model is then unstable)."""
    return float(b / (2.0 * np.sqrt(inertia * k_s))) if k_s > 0 else float("nan")


def natural_frequency(k_s: float, inertia: float) -> float:
    """omega_n = sqrt(k_s / I) in rad/s; NaN when k_s <= 0."""
    return float(np.sqrt(k_s / inertia)) if k_s > 0 else float("nan")


def transition_terms(t: np.ndarray, a: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    """For A = [[0, 1], [-a, -c]]: e^{A t} = e^{mu t} (ch I + sh (A - mu I)), mu = -c/2, with
    ch = cosh(r t), sh = sinh(r t) / r, r = sqrt(c^2/4 - a) (cos/sin when complex).
    Returns (e^{mu t} ch, e^{mu t} sh), each shaped as t, written so that neither overflows when the two real
    poles are far apart, and by series near critical damping. (The release fit calls this thousands of times
    a trial: compiled, core.analysis.responses.transition_terms_into; imported here when first needed, so
    that the simulator's processes, which use this module but not this function, do not load numba.)"""
    from core.analysis.responses import transition_terms_into

    t = np.asarray(t, dtype=float)
    flat = np.ascontiguousarray(t.ravel())
    ec, es = np.empty_like(flat), np.empty_like(flat)
    transition_terms_into(flat, float(a), float(c), ec, es)
    return ec.reshape(t.shape), es.reshape(t.shape)


def transition_terms_many(t: np.ndarray, a: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """transition_terms for G systems at once: a, c (G,), t (N,) -> (G, N) each (a grid of starts)."""
    from core.analysis.responses import transition_terms_into

    t = np.ascontiguousarray(t, dtype=float)
    a, c = np.asarray(a, float), np.asarray(c, float)
    ec, es = np.empty((a.size, t.size)), np.empty((a.size, t.size))
    for g in range(a.size):
        transition_terms_into(t, float(a[g]), float(c[g]), ec[g], es[g])
    return ec, es


def free_response(t_s, theta0: float, omega0: float, b: float, k_s: float, inertia: float,
                  theta_f: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution of eq. 7 from (theta0, omega0) at t = 0 (vectorised over t_s).

    t_s: (N,) seconds from the start; returns theta (N,) rad and omega (N,) rad/s."""
    a, c = k_s / inertia, b / inertia
    ec, es = transition_terms(np.asarray(t_s, dtype=float), a, c)
    d0 = theta0 - theta_f
    theta = theta_f + ec * d0 + es * (0.5 * c * d0 + omega0)
    omega = ec * omega0 + es * (-a * d0 - 0.5 * c * omega0)
    return theta, omega


def equilibrium_angle(theta_ref: float, k: float, mass_kg: float, h_m: float) -> float:
    """The rest angle of eq. 6: k (th - th_ref) = m g h sin(th), solved by Newton iteration."""
    mgh = mass_kg * G_M_S2 * h_m
    th = theta_ref * k / (k - mgh)
    for _ in range(50):
        f = k * (th - theta_ref) - mgh * np.sin(th)
        th -= f / (k - mgh * np.cos(th))
    return float(th)


@dataclass(frozen=True)
class HoldReleaseTruth:
    """Ground truth of a simulated hold-and-release trial."""

    mass_kg: float
    h_m: float
    inertia_kgm2: float
    b: float
    k: float
    theta_f: float
    t_release_s: float
    t_recoil_s: float

    @property
    def k_s(self) -> float:
        return net_stiffness(self.k, self.mass_kg, self.h_m)

    @property
    def zeta(self) -> float:
        return damping_ratio(self.b, self.k_s, self.inertia_kgm2)

    def as_dict(self) -> dict:
        return {"mass_kg": self.mass_kg, "h_m": self.h_m, "inertia_kgm2": self.inertia_kgm2, "b": self.b,
                "k": self.k, "k_s": self.k_s, "zeta": self.zeta, "theta_f": self.theta_f,
                "t_release_s": self.t_release_s, "t_recoil_s": self.t_recoil_s}


def damping_for_ratio(zeta: float, k: float, mass_kg: float, h_m: float, inertia: float | None = None) -> float:
    inertia = inertia_from_mass(mass_kg, h_m) if inertia is None else inertia
    k_s = net_stiffness(k, mass_kg, h_m)
    if k_s <= 0:
        raise InputError(f"k = {k} N m/rad does not exceed m g h = {k - k_s:.1f}: the subject would fall")
    return 2.0 * zeta * np.sqrt(inertia * k_s)


def simulate_hold_release(t_s, *, mass_kg: float, h_m: float, k: float, b: float, lean_rad: float = 0.02,
                          push_rad: float = 0.08, t_push_s: float = 1.0, t_hold_s: float = 2.5,
                          t_release_s: float = 4.5, sway_noise_nm: float = 0.0, active_nm: float = 0.0,
                          reaction_s: float = 0.25, active_ramp_s: float = 0.15,
                          rng: np.random.Generator | None = None) -> tuple[np.ndarray, HoldReleaseTruth]:
    """A hold-and-release trial (Fig. 1) by eq. 6: quiet stance at a forward lean, a push backwards
    ramped in over [t_push, t_hold], held, released at t_release; recoil and settling to the lean.

    The push holds the body about push_rad behind its lean. Returns ((N, 2) [theta, omega], truth).
    sway_noise_nm: SD of a slowly varying torque disturbance (0 = none), for realism.
    active_nm: the subject's own forward torque against the push during the hold (II.A, phase B). It outlasts
    the release by a reaction time (reaction_s, then fades over active_ramp_s): the body falls forward well
    past its lean (phase C) before the recoil (phase D), which then is the free response of eq. 6.
    """
    inertia = inertia_from_mass(mass_kg, h_m)
    mgh = mass_kg * G_M_S2 * h_m
    if k <= mgh:
        raise InputError(f"k = {k} N m/rad does not exceed m g h = {mgh:.1f}: the subject would fall")
    # theta_ref: the neural set-point that makes the lean an equilibrium of eq. 6.
    theta_ref = lean_rad - mgh * np.sin(lean_rad) / k
    # A steady push that holds the body at lean - push: k (th - ref) - mgh sin th = u at th = lean - push.
    th_hold = lean_rad - push_rad
    u_hold = k * (th_hold - theta_ref) - mgh * np.sin(th_hold)

    noise = None
    if sway_noise_nm > 0:
        rng = rng or np.random.default_rng(0)
        knots_t = np.arange(t_s[0] - 1.0, t_s[-1] + 1.0, 0.25)
        knots = rng.normal(0.0, sway_noise_nm, knots_t.size)
        noise = (knots_t, knots)
    # The experimenter's hand: a stiff, well-damped support that leads the body to the held posture and
    # keeps it still, so the body is at rest when it is let go (as in a real hold).
    k_hand = 5.0 * k
    b_hand = 2.0 * np.sqrt((k_hand + k - mgh) * inertia)

    def target(t):
        if t < t_push_s:
            return lean_rad
        if t < t_hold_s:
            s = (t - t_push_s) / (t_hold_s - t_push_s)
            return lean_rad - push_rad * (3 * s * s - 2 * s ** 3)
        return th_hold

    def active(t):
        if t < t_push_s:
            return 0.0
        if t < t_hold_s:
            return active_nm * (t - t_push_s) / (t_hold_s - t_push_s)
        after = t - t_release_s - reaction_s
        if after <= 0:
            return active_nm
        return active_nm * max(0.0, 1.0 - after / active_ramp_s) if active_ramp_s > 0 else 0.0

    def torque(t, x):
        if t < t_push_s or t >= t_release_s:
            u = 0.0
        else:
            blend = min(1.0, (t - t_push_s) / (0.2 * (t_hold_s - t_push_s)))
            ff = (u_hold * (lean_rad - target(t)) / push_rad if push_rad else 0.0) - active(t)
            u = ff + blend * (k_hand * (target(t) - x[0]) - b_hand * x[1])
        if active_nm:
            u += active(t)
        if noise is not None:
            u += np.interp(t, noise[0], noise[1])
        return u

    # integrate in pieces so the release discontinuity is hit exactly; within a piece the adaptive step at
    # rtol 1e-10 follows the hand's ramps (capping it at 0.01 s changed theta by < 1e-9 rad, at 5-9x the time)
    t_s = np.asarray(t_s, dtype=float)
    from scipy.integrate import solve_ivp

    states = np.empty((t_s.size, 2))
    x0 = [lean_rad, 0.0]
    edges = [t_s[0], t_release_s, t_s[-1] + 1e-9]
    if active_nm:
        edges = sorted({t_s[0], t_release_s, t_release_s + reaction_s, t_release_s + reaction_s + active_ramp_s,
                        t_s[-1] + 1e-9})
        edges = [e for e in edges if t_s[0] <= e <= t_s[-1] + 1e-9]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (t_s >= lo) & (t_s < hi)
        grid = np.concatenate([[lo], t_s[sel], [hi]])
        grid = np.unique(grid)
        sol = solve_ivp(lambda t, x: [x[1], (mgh * np.sin(x[0]) - k * (x[0] - theta_ref) - b * x[1] +
                                             torque(t, x)) / inertia],
                        (grid[0], grid[-1]), x0, t_eval=grid, method="DOP853", rtol=1e-10, atol=1e-12)
        values = sol.y.T
        idx = np.searchsorted(grid, t_s[sel])
        states[sel] = values[idx]
        x0 = list(values[-1])
    after = t_s >= t_release_s
    # recoil: the extreme displacement after release, where the paper starts the analysis (Fig. 1D)
    theta_f = equilibrium_angle(theta_ref, k, mass_kg, h_m)
    if after.any():
        i_after = np.flatnonzero(after)
        dev = np.abs(states[i_after, 0] - theta_f)
        # the first extreme after release: where omega changes sign from positive
        om = states[i_after, 1]
        sign_change = np.flatnonzero((om[:-1] > 0) & (om[1:] <= 0))
        i_rec = i_after[sign_change[0] + 1] if sign_change.size else i_after[int(np.argmax(dev))]
        t_recoil = float(t_s[i_rec])
    else:
        t_recoil = float("nan")
    truth = HoldReleaseTruth(mass_kg=mass_kg, h_m=h_m, inertia_kgm2=inertia, b=b, k=k, theta_f=theta_f,
                             t_release_s=t_release_s, t_recoil_s=t_recoil)
    return states, truth
