import numpy as np
import pytest

from core.sim.lab import SubjectSpec, marker_positions
from core.errors import EstimationError
from core.sway.angle import sway_angle
from core.analysis.pendulum import damping_for_ratio, simulate_hold_release
from core.analysis.recoil import find_recoil


@pytest.mark.parametrize("sway_deg", [0.0, 30.0, 135.0, -60.0])
def test_sway_angle_in_any_direction(sway_deg):
    t = np.arange(0, 20, 1 / 30)
    states, truth = simulate_hold_release(t, mass_kg=70, h_m=0.95, k=900, b=damping_for_ratio(0.4, 900, 70, 0.95))
    ankle, cog = marker_positions(SubjectSpec(h_m=0.95, sway_deg=sway_deg), states[:, 0])
    sway = sway_angle(ankle, cog)
    np.testing.assert_allclose(sway.theta_rad, states[:, 0], atol=1e-9)
    assert sway.h_m == pytest.approx(0.95)
    rec = find_recoil(t, sway.theta_rad)
    assert rec.overshoot
    assert rec.t_release_s == pytest.approx(truth.t_release_s, abs=0.1)
    assert rec.t_start_s == pytest.approx(truth.t_recoil_s, abs=0.07)


def test_over_damped_recoil_starts_after_the_fastest_forward_motion():
    t = np.arange(0, 20, 1 / 30)
    states, truth = simulate_hold_release(t, mass_kg=70, h_m=0.95, k=900, b=damping_for_ratio(1.3, 900, 70, 0.95))
    rec = find_recoil(t, states[:, 0])
    assert not rec.overshoot
    assert rec.t_release_s == pytest.approx(truth.t_release_s, abs=0.1)
    assert truth.t_release_s + 0.2 < rec.t_start_s < truth.t_release_s + 1.5


def _trial(duration_s: float, zeta: float = 0.4):
    t = np.arange(0, duration_s, 1 / 30)
    states, truth = simulate_hold_release(t, mass_kg=70, h_m=0.95, k=900, b=damping_for_ratio(zeta, 900, 70, 0.95))
    noise = np.random.default_rng(7).normal(0.0, 0.0005, t.size)  # rad: a marker's pixel noise, about
    return t, states[:, 0] + noise, truth


def test_a_glitch_at_the_start_of_the_record_is_no_release():
    t, theta, truth = _trial(15.0)
    theta[:2] -= 0.08  # the first two frames from the scene before the trial (or mistracked): a jump forward
    rec = find_recoil(t, theta)
    assert rec.t_release_s == pytest.approx(truth.t_release_s, abs=0.15)
    assert rec.t_start_s == pytest.approx(truth.t_recoil_s, abs=0.07)


def test_a_short_record_that_moves_most_of_the_time_still_shows_its_release():
    t, theta, truth = _trial(7.5)
    rec = find_recoil(t, theta)  # the velocity's noise is not taken from a record that is mostly motion
    assert rec.t_release_s == pytest.approx(truth.t_release_s, abs=0.15)


def test_a_recording_stopped_during_the_recoil_is_refused_not_fitted():
    t, theta, truth = _trial(6.0)
    assert truth.t_release_s + 1.0 < t[-1] < truth.t_release_s + 2.0  # 1.5 s into the recoil
    with pytest.raises(EstimationError, match="still moving.*keep recording until the subject has settled"):
        find_recoil(t, theta)


def test_the_subjects_own_motion_at_the_end_of_a_long_record_does_not_matter():
    t, theta, truth = _trial(15.0)
    moving = t > 14.0
    theta[moving] += 0.05 * (t[moving] - 14.0)  # a slow lean of their own in the last second, 0.05 rad/s
    rec = find_recoil(t, theta)  # not refused as "still moving": the recoil was long over
    assert rec.t_release_s == pytest.approx(truth.t_release_s, abs=0.15)
    assert truth.t_release_s < rec.t_start_s <= truth.t_recoil_s + 0.07


def test_errors_name_the_problem():
    t = np.arange(0, 10, 0.1)
    with pytest.raises(EstimationError, match="no release"):
        find_recoil(t, np.zeros_like(t) + 0.01)
    ankle = np.zeros((50, 3))
    with pytest.raises(EstimationError, match="not a standing body"):
        sway_angle(ankle, ankle + [0, 0, 50.0])
    with pytest.raises(EstimationError, match="both markers"):
        sway_angle(np.full((50, 3), np.nan), ankle)
