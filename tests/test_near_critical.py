"""Numbers that hold near critical damping (issue 37), on a scene from the second, independent generator
(tests/independent_scenes.py): a fading push after the release and a stiffer, more damped body can explain one
record equally well, so the release fit searches the reaction's hold and fade globally, the intervals span every
valley the data do not exclude, and a trial is called well determined only when they exclude the others. And the
slowly varying error model, switched on by the residuals, never narrows an interval below the white model's."""

import numpy as np

from core.analysis.trial import analyse_markers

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
