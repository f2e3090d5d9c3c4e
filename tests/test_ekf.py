import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from core.analysis import ekf
from core.errors import EstimationError
from core.analysis.pendulum import free_response
from oracles import paper_synthetic_record, propagate_reference, run_pass_filterpy


@pytest.mark.parametrize("dt", [1 / 30, 0.1, 0.5, 2.0])
@pytest.mark.parametrize("Q", [0.1 * np.eye(3), np.diag([5.0, 0.01, 2.0])])
def test_propagation_matches_solve_ivp(dt, Q):
    inertia = 100.0
    LQL = ekf.noise_intensity(Q, inertia)
    x = np.array([0.1, -0.05, 146.7, 215.2])
    P = np.diag([1.0, 1.0, 100.0, 100.0]) + 0.1
    x1, P1 = ekf.propagate(x, P, dt, inertia, LQL)
    x2, P2 = propagate_reference(x, P, dt, inertia, LQL)
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(P1, P2, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("b, k_s", [(146.7, 215.2), (293.4, 215.2), (440.0, 215.2), (5.0, 500.0)])
def test_state_propagation_is_the_exact_free_response(b, k_s):
    x = np.array([0.1, 0.0, b, k_s])
    th, om = free_response(np.array([0.7]), 0.1, 0.0, b, k_s, 100.0)
    xn, _ = ekf.propagate(x, np.eye(4), 0.7, 100.0, np.zeros((4, 4)))
    np.testing.assert_allclose(xn[:2], [th[0], om[0]], rtol=1e-10, atol=1e-14)


def test_update_is_filterpys_joseph_form():
    """One pass equals a hand-rolled loop that calls filterpy's update with the same propagation."""
    t, y, _ = paper_synthetic_record(0, 0.02)
    tun = ekf.paper_tuning()
    p = ekf.run_pass(t[:20], y[:20], 100.0, tun.x0, tun.P0, tun.Q, tun.R)
    f = ExtendedKalmanFilter(4, 2)
    f.x, f.P = tun.x0.copy(), tun.P0.copy()
    LQL = ekf.noise_intensity(tun.Q, 100.0)
    H = np.eye(4)[:2]
    for i in range(20):
        f.x, f.P = ekf.propagate(f.x, f.P, t[i] - t[i - 1] if i else 0.0, 100.0, LQL)
        S = H @ f.P @ H.T + tun.R
        K = f.P @ H.T @ np.linalg.inv(S)
        x_expected = f.x + K @ (y[i] - H @ f.x)
        IKH = np.eye(4) - K @ H
        P_expected = IKH @ f.P @ IKH.T + K @ tun.R @ K.T
        f.update(y[i], lambda _x: H, lambda x: H @ x, R=tun.R)
        np.testing.assert_allclose(f.x, x_expected, rtol=1e-12)
        np.testing.assert_allclose(f.P, P_expected, rtol=1e-10)
    np.testing.assert_allclose(p.states[-1], f.x, rtol=1e-12)


def test_missing_samples_are_propagated_through():
    t, y, truth = paper_synthetic_record(1, 0.002)
    y = y.copy()
    y[50:60] = np.nan
    y[80, 1] = np.nan  # omega alone missing: theta still updates
    tun = ekf.paper_tuning()
    Q = np.diag([100.0, 0.1, 0.1])  # a real torque disturbance, so that a gap costs certainty
    p = ekf.run_pass(t, y, 100.0, np.array([0.1, 0, 150, 220]), tun.P0, Q, tun.R)
    assert np.all(np.isfinite(p.states))
    # uncertainty grows across the gap and shrinks once data return
    assert p.P_diag[59, 0] > p.P_diag[49, 0]
    assert p.P_diag[62, 0] < p.P_diag[59, 0]


def test_uneven_sampling():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 0.15, 300))
    t -= t[0]
    th, om = free_response(t, 0.1, 0.0, 146.7, 215.2, 100.0)
    y = np.column_stack([th, om]) + rng.normal(0, 0.002, (t.size, 2))
    it = ekf.iterate(t, y, 100.0, ekf.paper_tuning(), max_passes=400)
    assert it.final.b == pytest.approx(146.7, rel=0.05)
    assert it.final.k_s == pytest.approx(215.2, rel=0.05)


def test_paper_iteration_converges_on_synthetic_data():
    t, y, truth = paper_synthetic_record(1, 0.02)
    it = ekf.iterate(t, y, 100.0, ekf.paper_tuning(), max_passes=400)
    assert it.converged
    assert it.iterations == len(it.history) > 2
    change = np.abs(np.diff(it.history[-2:], axis=0))
    assert np.all(change < 0.01)
    assert it.final.b == pytest.approx(truth["b"], rel=0.15)
    assert it.final.k_s == pytest.approx(truth["k_s"], rel=0.15)


def test_rejects_bad_times():
    tun = ekf.paper_tuning()
    with pytest.raises(EstimationError, match="increase"):
        ekf.iterate(np.array([0, 1, 1, 2, 3, 4.0]), np.zeros((6, 2)), 100.0, tun)
    with pytest.raises(EstimationError, match="at least 5"):
        ekf.iterate(np.array([0, 1.0]), np.zeros((2, 2)), 100.0, tun)


@pytest.mark.parametrize("measure", ["theta", "theta+omega"])
def test_compiled_pass_equals_filterpy_loop(measure):
    """The compiled pass (fused Joseph update) gives filterpy's numbers, gaps and half-missing rows included."""
    rng = np.random.default_rng(11)
    t = np.cumsum(rng.uniform(0.02, 0.06, 400))
    th, om = free_response(t - t[0], 0.1, 0.0, 146.7, 215.2, 100.0)
    y = np.column_stack([th, om]) + rng.normal(0, 0.002, (t.size, 2))
    y[100:130] = np.nan
    y[200, 1] = np.nan
    y[201, 0] = np.nan
    if measure == "theta":
        y = y[:, :1]
    tun = ekf.paper_tuning(measure)
    Q = np.diag([5.0, 0.1, 0.2])
    fast = ekf.run_pass(t, y, 100.0, tun.x0, tun.P0, Q, tun.R)
    slow = run_pass_filterpy(t, y, 100.0, tun.x0, tun.P0, Q, tun.R, propagator=ekf.propagate)
    np.testing.assert_allclose(fast.states, slow.states, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.P_diag, slow.P_diag, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(fast.P_final, slow.P_final, rtol=1e-9, atol=1e-14)
