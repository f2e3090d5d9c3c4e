"""The live sway angle is the analysis's angle: same plane, same sign, same value, and it never flips at the
release (issue 11, bug 3: the live trace jumped from -4.5 to +4.5 deg at the release and read -1.25 deg where
the analysis said +1.2)."""

import numpy as np
import pytest

from core.analysis.pendulum import simulate_hold_release
from core.sim.lab import SubjectSpec, marker_positions
from core.sway.angle import sway_angle
from core.sway.live import LiveSwayAngle

RATE_HZ = 30.0


def _trial(sway_deg: float, *, lean_rad: float = 0.02, push_rad: float = 0.10, midline_mm: float = 110.0,
           noise_mm: float = 0.0, seed: int = 0):
    """Ankle and COG markers (N, 3) mm of a hold-and-release trial with 3 s of quiet stance before the push."""
    t = np.arange(0.0, 16.0, 1.0 / RATE_HZ)
    states, _ = simulate_hold_release(t, mass_kg=75.0, h_m=1.0, k=1000.0, b=120.0, lean_rad=lean_rad,
                                      push_rad=push_rad, t_push_s=3.0, t_hold_s=4.5, t_release_s=6.5,
                                      active_nm=0.0)
    spec = SubjectSpec(sway_deg=sway_deg)
    ankle, cog = marker_positions(spec, states[:, 0], midline_mm=midline_mm)
    rng = np.random.default_rng(seed)
    return t, states[:, 0], ankle + rng.normal(0, noise_mm, ankle.shape), cog + rng.normal(0, noise_mm, cog.shape)


@pytest.mark.parametrize("sway_deg", [135.0, 0.0, 72.0, -100.0, 200.0])
def test_live_theta_is_the_analysis_theta_and_never_flips(sway_deg):
    t, truth, ankle, cog = _trial(sway_deg)
    live = LiveSwayAngle()
    theta_live = np.array([live.add(a, c)[0] for a, c in zip(ankle, cog)])
    analysed = sway_angle(ankle, cog).theta_rad
    known = np.isfinite(theta_live)
    # quiet stance shows no plane of sway (the ankle marker's lateral offset would read as a 6 degree lean)
    assert not known[t < 3.0].any()
    first = int(np.argmax(known))
    assert t[first] < 4.5, "the push shows the plane before the hold"
    assert known[first:].all()
    # the same angle as the analysis (up to the plane's refinement while the push is under way), positive
    # forward: the held posture is negative, the final lean positive, with no flip at the release (6.5 s)
    after_push = t >= 4.5
    np.testing.assert_allclose(theta_live[after_push], analysed[after_push], atol=np.radians(0.05))
    np.testing.assert_allclose(analysed, truth, atol=1e-9)
    assert theta_live[(t > 4.6) & (t < 6.4)].max() < 0 < theta_live[t > 14].min()


def test_a_held_direction_survives_a_contrary_motion_and_an_analysed_one_is_adopted():
    t, truth, ankle, cog = _trial(135.0, noise_mm=0.5, seed=3)
    live = LiveSwayAngle()
    for a, c in zip(ankle[t < 5.0], cog[t < 5.0]):
        live.add(a, c)
    held = live.direction.copy()
    assert live.direction_source == "motion"
    live.hold_direction(True)
    # a motion in another plane while recording (someone walks past) cannot turn the plane
    other = SubjectSpec(sway_deg=45.0)
    a2, c2 = marker_positions(other, np.linspace(-0.2, 0.2, 300))
    for a, c in zip(a2, c2):
        live.add(a, c)
    np.testing.assert_array_equal(live.direction, held)
    live.hold_direction(False)
    analysed = sway_angle(ankle, cog)
    live.adopt_direction(analysed.direction)
    assert live.direction_source == "trial"
    # adopted as a unit vector (normalised again, which may move the last bit)
    np.testing.assert_allclose(live.direction, analysed.direction, rtol=0, atol=1e-15)
    adopted = live.direction.copy()
    theta, h_m = live.add(ankle[-1], cog[-1])
    assert theta == pytest.approx(analysed.theta_rad[-1], abs=1e-12)
    assert h_m == pytest.approx(1.0, abs=0.002)
    live.adopt_direction([np.nan, 1.0])  # a damaged stored direction is ignored, not adopted
    np.testing.assert_array_equal(live.direction, adopted)
