"""Numbers that hold near critical damping (issue 37), on a scene from the second, independent generator
(tests/independent_scenes.py): a fading push after the release and a stiffer, more damped body can explain one
record equally well, so the release fit searches the reaction's hold and fade globally, the intervals span every
valley the data do not exclude, and a trial is called well determined only when they exclude the others. And the
slowly varying error model, switched on by the residuals, never narrows an interval below the white model's."""

import numpy as np

from core.analysis.recoil import find_recoil
from core.analysis.release import RELEASE_REACH_BACK_S, RELEASE_SEARCH_S
from core.analysis.trial import analyse_markers
from core.sway.angle import sway_angle

from independent_scenes import angle_record, draw_scene
from worlds import hold_release_trial


def _inside(d, truth, name):
    lo, hi = d[f"{name}_ci95"]
    return lo <= truth[name] <= hi


def test_a_near_critical_trial_with_a_push_holds_the_truth_or_says_why_it_cannot():
    """zeta 0.85 with a push after the release (a push, then a smaller pull: a shape beyond the model's). The
    walk from the optimum alone called it well determined with k_s 137 (117-159) and b 163 (148-180) for a true 193
    and 195; the global search finds the other reading, a stiffer, more damped body with a push, which the data
    do not exclude: the intervals span both and hold the truth, and the trial says it is poorly determined, why,
    and what helps."""
    scene = draw_scene(1)
    assert 0.85 <= scene.zeta <= 1.05 and scene.push != "none"
    t, ankle, cog, mass, truth = angle_record(scene)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    covered = all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
    assert covered or d["poorly_determined"], (d["k_s_ci95"], d["b_ci95"], truth)
    assert covered, (d["k_s_ci95"], d["b_ci95"], truth)
    assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
    assert "a push after the release and a stiffer, more damped body explain the record equally well" in \
        d["ambiguity"]
    advice = d["poorly_determined_advice"]
    assert d["ambiguity"] in advice and "larger push" in advice


def test_the_slow_error_model_never_narrows_an_interval_below_the_white_models():
    """70 % of the marker error varying over 0.6 s: the residuals switch the slow-error model on; the reported
    intervals hold the white model's (the same models fitted by ordinary least squares) at both ends."""
    t, ankle, cog, mass, truth = hold_release_trial(3, zeta=0.35, reaction_nm=10.0, slow_fraction=0.7,
                                                    slow_tau_s=0.6)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["slow_error"] is not None
    white = d["white_error_ci95"]
    for name in ("b", "k_s"):
        lo, hi = d[f"{name}_ci95"]
        assert lo <= white[name][0] and white[name][1] <= hi, (name, d[f"{name}_ci95"], white[name])
        slow_lo, slow_hi = d["slow_error_ci95"][name]
        assert np.isclose(lo, min(slow_lo, white[name][0])) and np.isclose(hi, max(slow_hi, white[name][1]))
    mgh = d["k"] - d["k_s"]
    assert np.allclose(d["k_ci95"], [v + mgh for v in d["k_s_ci95"]])


def test_a_release_detected_late_near_critical_damping_is_searched_for_back_to_where_the_body_was_at_rest():
    """zeta 0.9 with a 15 N m fading reaction at the paper's 20 mrad: the forward velocity stands out of the noise
    0.44 s after the true release (3.3 s), beyond the fit's search of RELEASE_SEARCH_S about it; the free model,
    looking for the release where it was not, walked the b-k_s ridge without converging and the trial was refused.
    The fit is searched again back to where the velocity last rose from rest: it converges, places the release
    near the true one, and the answer is the honest one: intervals that hold the truth, poorly determined, and
    why."""
    t, ankle, cog, mass, truth = hold_release_trial(22, zeta=0.9, reaction_nm=15.0, noise_rad=0.02)
    recoil = find_recoil(t, sway_angle(ankle, cog).theta_rad)
    assert recoil.t_release_s - RELEASE_SEARCH_S > 3.3  # the velocity's release: beyond the first search
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["release_fit_from_s"] < 3.3 < d["release_fit_from_s"] + RELEASE_REACH_BACK_S + RELEASE_SEARCH_S
    assert abs(d["t_release_s"] - 3.3) < 0.15
    assert d["converged"]
    for name in ("k", "k_s", "b"):
        assert _inside(d, truth, name), (name, d[f"{name}_ci95"], truth[name])
    assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
    assert d["ambiguity"] and d["ambiguity"] in d["poorly_determined_advice"]
    assert "larger push" in d["poorly_determined_advice"]


def test_a_push_read_as_a_kick_at_the_largest_torque_is_not_called_well_determined():
    """Scene 159 of the independent generator (zeta 0.77; a push of 11 N m held 0.17 s, then a pull of 0.4 of it
    for as long, then fading: a shape beyond both reaction families). The tied fade reads it as a kick at the
    largest torque a standing subject can add (218 N m for about a frame) and a softer body: k_s 164 (141-189)
    for a true 241, called well determined and missed by more than the interval's width. A reaction on its
    bound is a reading the assumed limit sets: the trial says it is poorly determined, and why."""
    scene = draw_scene(159)
    assert scene.push == "biphasic" and 0.5 <= scene.zeta < 0.85
    t, ankle, cog, mass, truth = angle_record(scene)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    covered = all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
    assert covered or d["poorly_determined"], (d["k_s_ci95"], d["b_ci95"], truth)
    assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
    assert "largest" in d["reaction_at_limit"] and d["reaction_at_limit"] in d["poorly_determined_advice"]
