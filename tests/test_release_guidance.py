"""Guidance before the release (issue 34, item 7): the hold angle against the release amplitude a trial needs,
from the marker noise measured while the subject is still and the subject's earlier trials; and the model it
rests on (an interval's relative width = C x noise / amplitude), checked on the release fit itself."""

import math

import numpy as np
import pytest

from core.analysis.release_guidance import (DEFAULT_CONSTANT, MARGIN, OPEN_INTERVAL_HALF_WIDTH, EarlierTrial,
                                            angle_jitter_rad, constant_from, earlier_trial, guidance,
                                            needed_amplitude_rad, relative_half_width)
from core.analysis.trial import analyse_markers

from worlds import hold_release_trial

RATE_HZ = 30.0


def _held_record(hold_rad, noise_rad, *, seconds=4.0, seed=0, lean_rad=0.02):
    """A recording up to the hold: 1 s of quiet stance, a 1.5 s push back by hold_rad, then held; white noise."""
    t = np.arange(0.0, seconds, 1 / RATE_HZ)
    s = np.clip((t - 1.0) / 1.5, 0.0, 1.0)
    theta = lean_rad - hold_rad * s * s * (3 - 2 * s) + np.random.default_rng(seed).normal(0.0, noise_rad, t.size)
    return t, theta


def test_a_hold_short_of_the_needed_angle_says_push_further_and_one_beyond_it_says_let_go():
    noise = 0.002  # a webcam in dim light: the guided angle is then some 2.6 deg
    t, theta = _held_record(0.03, noise)
    g = guidance(t, theta, t_start_s=0.0)
    assert g.state == "held" and g.from_trials == 0 and g.constant == DEFAULT_CONSTANT
    assert g.noise_rad == pytest.approx(noise, rel=0.25)
    assert g.hold_rad == pytest.approx(0.03, abs=0.002)
    assert g.needed_rad == pytest.approx(needed_amplitude_rad(g.noise_rad, DEFAULT_CONSTANT))
    assert g.guided_rad == pytest.approx(MARGIN * g.needed_rad)
    assert g.enough is (0.03 >= g.guided_rad)
    short = guidance(*_held_record(0.5 * g.guided_rad, noise), t_start_s=0.0)
    assert short.enough is False and "push further before letting go" in short.text()
    far = guidance(*_held_record(1.5 * g.guided_rad, noise), t_start_s=0.0)
    assert far.enough is True and "far enough, let go" in far.text()
    assert f"{math.degrees(far.guided_rad):.1f} deg needed" in far.text()


def test_before_the_push_it_says_how_far_to_push_and_while_moving_gives_no_hold():
    t, theta = _held_record(0.05, 0.0006)
    quiet = guidance(t[t < 0.95], theta[t < 0.95], t_start_s=0.0)
    assert quiet.state == "quiet" and math.isnan(quiet.hold_rad)
    assert quiet.text().startswith("push the subject back at least")
    moving = guidance(t[t < 2.0], theta[t < 2.0], t_start_s=0.0)
    assert moving.state == "moving" and moving.enough is None
    assert guidance(t[:5], theta[:5]).state == "waiting"
    assert "measuring the marker noise" in guidance(t[:5], theta[:5]).text()


def test_a_noisier_marker_needs_a_larger_release_in_proportion():
    quiet = [guidance(*_held_record(0.05, noise, seed=3), t_start_s=0.0) for noise in (0.0004, 0.0012)]
    assert quiet[1].needed_rad / quiet[0].needed_rad == pytest.approx(3.0, rel=0.2)


def test_without_a_quiet_stance_from_the_start_the_hold_angle_is_not_guessed():
    t, theta = _held_record(0.05, 0.0006)
    late = t > 2.6  # the plane of sway was found only during the push: the first angles are the hold's
    g = guidance(t[late], theta[late], t_start_s=0.0)
    assert g.state == "held" and math.isnan(g.hold_rad) and g.enough is None
    assert "the quiet stance was not seen" in g.text()


def test_the_constant_comes_from_the_subjects_earlier_trials():
    earlier = [EarlierTrial(0.05, 0.0005, 0.2), EarlierTrial(0.08, 0.0005, 0.1), EarlierTrial(0.04, 0.0004, 0.3),
               EarlierTrial(0.05, float("nan"), 0.2)]  # the last has no noise: left out
    c, n = constant_from(earlier)
    assert n == 3 and c == pytest.approx(np.median([20.0, 16.0, 30.0]))
    assert constant_from([]) == (DEFAULT_CONSTANT, 0)
    t, theta = _held_record(0.05, 0.0005)
    g = guidance(t, theta, earlier, t_start_s=0.0)
    assert g.from_trials == 3 and g.constant == pytest.approx(c)
    assert "3 earlier trials" in g.details()


def test_an_earlier_trial_is_read_from_its_row_and_angle_record():
    t, theta = _held_record(0.05, 0.0005, seconds=6.0)
    row = {"release_amplitude_deg": math.degrees(0.05), "t_release_s": 4.5, "b": 200.0, "b_ci95": [150.0, 260.0],
           "k_s": 300.0, "k_s_ci95": [280.0, 330.0]}
    e = earlier_trial(row, t, theta)
    assert e.half_width == pytest.approx(0.275) and e.amplitude_rad == pytest.approx(0.05, abs=0.002)
    assert e.noise_rad == pytest.approx(0.0005, rel=0.3)
    assert earlier_trial({**row, "b": None}, t, theta) is None
    assert earlier_trial({**row, "t_release_s": None}, t, theta) is None
    late = t > 2.6  # no quiet stance in the record: the reported release amplitude stands in for the hold's
    assert earlier_trial({**row, "release_amplitude_deg": 4.0}, t[late], theta[late]).amplitude_rad == \
        pytest.approx(math.radians(4.0))
    assert earlier_trial({**row, "release_amplitude_deg": None}, t[late], theta[late]) is None
    assert relative_half_width({**row, "k_s_ci95": [280.0, math.inf]}) == math.inf
    assert earlier_trial({**row, "k_s_ci95": [280.0, math.inf]}, t, theta).half_width == OPEN_INTERVAL_HALF_WIDTH
    assert math.isnan(relative_half_width({**row, "k_s": None}))
    assert math.isnan(angle_jitter_rad(t[:4], theta[:4]))


def _width(push, noise_rad, seed=11):
    t, ankle, cog, mass, _ = hold_release_trial(seed, zeta=0.3, reaction_nm=0.0, push=push, noise_rad=noise_rad)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    return relative_half_width(d)


def test_the_models_scaling_holds_on_the_release_fit():
    """w = C sigma / A: the same noise, half the push, twice the relative width (and twice the noise, twice the
    width), within 25 %."""
    w = _width(0.08, 0.002)
    assert _width(0.04, 0.002) / w == pytest.approx(2.0, rel=0.25)
    assert _width(0.08, 0.004) / w == pytest.approx(2.0, rel=0.25)


def test_after_the_release_it_says_released_not_held():
    t, theta = _held_record(0.05, 0.0006, seconds=4.4)
    after = np.arange(4.4, 9.0, 1 / RATE_HZ)  # released at 4.4 s: a damped swing back to the lean, then still
    swing = 0.02 - 0.05 * np.exp(-(after - 4.4) / 0.6) * np.cos(3.0 * (after - 4.4))
    t_all, theta_all = np.concatenate([t, after]), np.concatenate([theta, swing])
    assert guidance(t, theta, t_start_s=0.0).state == "held"
    for cut in (5.0, 9.0):  # while it swings, and once it has settled
        g = guidance(t_all[t_all < cut], theta_all[t_all < cut], t_start_s=0.0)
        assert g.state == "released" and math.isnan(g.hold_rad) and g.text().startswith("released"), cut
    late = t_all > 2.6  # no quiet stance seen: a hold, then motion, is still a release
    assert guidance(t_all[late], theta_all[late], t_start_s=0.0).state == "released"
