"""Before the release (issue 34, item 7): the live angle read as quiet, moving, held or released, how far back
the hold is and the marker jitter while still; and no target angle, which the evidence does not support
(docs/release-guidance.md)."""

import math

import numpy as np
import pytest

from core.analysis.hold_reading import STATES, HoldReading, angle_jitter_rad, hold_reading
from core.analysis.trial import analyse_markers
from core.sim.lab import PERSON_LIKE

from worlds import hold_release_trial

RATE_HZ = 30.0
TARGET_WORDS = ("needed", "push", "let go", "far enough", "guided")


def _held_record(hold_rad, noise_rad, *, seconds=4.0, seed=0, lean_rad=0.02):
    """A recording up to the hold: 1 s of quiet stance, a 1.5 s push back by hold_rad, then held; white noise."""
    t = np.arange(0.0, seconds, 1 / RATE_HZ)
    s = np.clip((t - 1.0) / 1.5, 0.0, 1.0)
    theta = lean_rad - hold_rad * s * s * (3 - 2 * s) + np.random.default_rng(seed).normal(0.0, noise_rad, t.size)
    return t, theta


def _released_record(hold_rad=0.05, noise_rad=0.0006, t_release_s=4.4, seconds=9.0):
    t, theta = _held_record(hold_rad, noise_rad, seconds=t_release_s)
    after = np.arange(t_release_s, seconds, 1 / RATE_HZ)  # a damped swing back to the lean, then still
    swing = 0.02 - hold_rad * np.exp(-(after - t_release_s) / 0.6) * np.cos(3.0 * (after - t_release_s))
    return np.concatenate([t, after]), np.concatenate([theta, swing])


def test_a_hold_reads_how_far_back_it_is_and_the_jitter_without_a_target():
    noise = 0.002
    t, theta = _held_record(0.03, noise)
    r = hold_reading(t, theta, t_start_s=0.0)
    assert r.state == "held"
    assert r.hold_rad == pytest.approx(0.03, abs=0.002)
    assert r.noise_rad == pytest.approx(noise, rel=0.25)
    assert r.text() == f"held {math.degrees(r.hold_rad):.1f} deg back from the quiet stance; marker jitter " \
                       f"{math.degrees(r.noise_rad):.3f} deg"
    assert not any(word in r.text() for word in TARGET_WORDS)
    assert set(HoldReading.__dataclass_fields__) == {"state", "hold_rad", "noise_rad"}  # no target figure


def test_before_the_push_it_reads_quiet_and_while_moving_gives_no_hold():
    t, theta = _held_record(0.05, 0.0006)
    quiet = hold_reading(t[t < 0.95], theta[t < 0.95], t_start_s=0.0)
    assert quiet.state == "quiet" and math.isnan(quiet.hold_rad) and quiet.text().startswith("quiet stance (")
    moving = hold_reading(t[t < 2.0], theta[t < 2.0], t_start_s=0.0)
    assert moving.state == "moving" and math.isnan(moving.hold_rad) and moving.text().startswith("moving")
    waiting = hold_reading(t[:5], theta[:5])
    assert waiting.state == "waiting" and math.isnan(waiting.noise_rad)
    assert waiting.text() == "hold: waiting for the angle"


def test_the_jitter_follows_the_marker_noise():
    quiet = [hold_reading(*_held_record(0.05, noise, seed=3), t_start_s=0.0) for noise in (0.0004, 0.0012)]
    assert quiet[1].noise_rad / quiet[0].noise_rad == pytest.approx(3.0, rel=0.2)
    t, theta = _held_record(0.05, 0.0012, seed=3)
    assert angle_jitter_rad(t, theta) == pytest.approx(quiet[1].noise_rad)
    assert math.isnan(angle_jitter_rad(t[:4], theta[:4]))


def test_without_a_quiet_stance_from_the_start_the_hold_angle_is_not_guessed():
    t, theta = _held_record(0.05, 0.0006)
    late = t > 2.6  # the plane of sway was found only during the push: the first angles are the hold's
    r = hold_reading(t[late], theta[late], t_start_s=0.0)
    assert r.state == "held" and math.isnan(r.hold_rad)
    assert "the quiet stance was not seen" in r.text()


def test_after_the_release_it_reads_released_from_the_last_hold():
    t_all, theta_all = _released_record()
    assert hold_reading(t_all[t_all < 4.4], theta_all[t_all < 4.4], t_start_s=0.0).state == "held"
    for cut in (5.0, 9.0):  # while it swings, and once it has settled
        r = hold_reading(t_all[t_all < cut], theta_all[t_all < cut], t_start_s=0.0)
        assert r.state == "released" and r.hold_rad == pytest.approx(0.05, abs=0.003), cut
        assert r.text() == f"released from {math.degrees(r.hold_rad):.1f} deg back from the quiet stance"
    late = t_all > 2.6  # no quiet stance seen: a hold, then motion, is still a release
    r = hold_reading(t_all[late], theta_all[late], t_start_s=0.0)
    assert r.state == "released" and math.isnan(r.hold_rad) and r.text() == "released"


def test_no_state_says_how_far_to_push():
    t_all, theta_all = _released_record()
    seen = set()
    for cut in np.arange(0.1, 9.0, 0.1):
        r = hold_reading(t_all[t_all < cut], theta_all[t_all < cut], t_start_s=0.0)
        seen.add(r.state)
        assert not any(word in r.text() for word in TARGET_WORDS), (cut, r.text())
    assert seen == set(STATES)
    assert "No target" in HoldReading.details()


def _width(zeta, push, k_s):
    t, ankle, cog, mass, _ = hold_release_trial(11, zeta=zeta, reaction_nm=0.0, push=push, noise_rad=0.002, k_s=k_s)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    return max((d[f"{key}_ci95"][1] - d[f"{key}_ci95"][0]) / 2 / d[key] for key in ("b", "k_s"))  # inf when open


def test_why_no_target_pushing_further_widens_the_interval_when_stiffness_falls_with_amplitude():
    """The finding behind showing no target (docs/release-guidance.md): a subject at zeta 0.7 pushed twice as far,
    k falling with the amplitude as the virtual lab's PERSON_LIKE has it (k ~ push^-0.15) and b the same: k_s =
    k - m g h falls by a third, zeta rises to 0.87 and the interval widens (w 0.80 -> 2.4 with this seed), where
    the guidance's model (w = C sigma / A) said it would halve."""
    mgh = 72.0 * 9.81 * 0.97  # hold_release_trial's subject
    k_s = 260.0
    k_s_far = (k_s + mgh) * 2.0 ** PERSON_LIKE.k_amplitude_exponent - mgh
    zeta_far = 0.7 * math.sqrt(k_s / k_s_far)  # the same b
    near, far = _width(0.7, 0.04, k_s), _width(zeta_far, 0.08, k_s_far)
    assert zeta_far == pytest.approx(0.87, abs=0.01)
    assert far > 2.0 * near, (near, far)
