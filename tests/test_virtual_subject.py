"""A virtual subject as variable as a person (issue 34, item 6): k and b vary from trial to trial by a few
percent, k falls with the release amplitude, a day later k has shifted, and the markers move on the body
(skin and clothing: tenths of a millimetre, partly slow). Without a variation every trial is the same."""

import pickle

import numpy as np

from core.sim.lab import PERSON_LIKE, SIM_RATE_HZ, VirtualLab


def _trials(lab, n, first_origin=30.0):
    truths, pushes = [], []
    for i in range(n):
        lab.start_trial(first_origin + 30.0 * i)
        truths.append(lab.truth)
        pushes.append(lab.latest_motion.spec.push_rad)
    return truths, np.array(pushes)


def test_k_and_b_vary_by_a_few_percent_and_k_falls_with_the_release_amplitude():
    truths, pushes = _trials(VirtualLab(seed=4, variation=PERSON_LIKE), 12)
    k = np.array([t.k for t in truths])
    b = np.array([t.b for t in truths])
    assert 0.02 < k.std() / k.mean() < 0.12 and 0.02 < b.std() / b.mean() < 0.12
    assert np.corrcoef(np.log(pushes), np.log(k))[0, 1] < -0.5  # larger releases, lower stiffness
    assert pushes.min() < 0.06 < 0.1 < pushes.max()  # some small releases: the poorly determined path
    metronome, _ = _trials(VirtualLab(seed=4), 3)
    assert len({t.k for t in metronome}) == 1 and len({t.b for t in metronome}) == 1


def test_another_day_shifts_k():
    lab = VirtualLab(seed=4, variation=PERSON_LIKE)
    day1, _ = _trials(lab, 6)
    lab.next_day()
    day2, _ = _trials(lab, 6, first_origin=400.0)
    shift = np.mean([t.k for t in day2]) / np.mean([t.k for t in day1]) - 1
    assert abs(shift) > 0.005, shift


def test_markers_move_on_the_body_by_tenths_of_a_millimetre_partly_slowly():
    lab = VirtualLab(seed=4, variation=PERSON_LIKE)
    lab.start_trial(30.0)
    t = 30.0 + np.arange(0.0, 15.0, 1.0 / 30.0)
    theta = lab.theta_at(t)
    ankle, cog = lab.markers_at(t)
    rigid = VirtualLab(seed=4, subject=lab.latest_motion.spec)
    rigid_ankle, rigid_cog = rigid.markers_at(t - 30.0)
    np.testing.assert_allclose(rigid.theta_at(t - 30.0), theta, atol=1e-12)
    moved = cog - rigid_cog
    sd = moved.std(axis=0)
    assert np.all((0.2 < sd) & (sd < 1.0)), sd  # several tenths of a mm on clothing
    assert np.all((ankle - rigid_ankle).std(axis=0) < sd)  # less at the ankle (skin, shoe)
    # a part that varies slowly: correlated over 0.2 s (expected 0.44 for the COG marker), on every axis
    noise = lab.latest_motion.marker_noise_mm[:, 1]
    step = int(0.2 * SIM_RATE_HZ)
    correlation = [np.corrcoef(noise[:-step, axis], noise[step:, axis])[0, 1] for axis in range(3)]
    assert 0.2 < np.mean(correlation) < 0.7, correlation


def test_a_rendering_copy_shows_the_trial_its_parent_started():
    lab = VirtualLab(seed=4, variation=PERSON_LIKE)
    copy = pickle.loads(pickle.dumps(lab))  # as a rendering process has it
    lab.add_listener(lambda name, *args: getattr(copy, name)(*args))
    lab.start_trial(20.0)
    t = np.array([21.0, 25.0, 28.0])
    np.testing.assert_array_equal(copy.theta_at(t), lab.theta_at(t))
    np.testing.assert_array_equal(copy.markers_at(t)[1], lab.markers_at(t)[1])
    assert copy.truth == lab.truth
    assert lab.latest_motion.marker_noise_mm.shape == (lab.latest_motion.t_s.size, 2, 3)
    assert lab.latest_motion.t_s[1] == 1.0 / SIM_RATE_HZ
