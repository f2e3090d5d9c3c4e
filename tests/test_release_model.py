"""The release modelled, and intervals that hold (issue 13), on trials written here, not by the virtual lab: the
nonlinear pendulum (sin theta) from a prescribed still hold, a reaction torque after the release that fades
exponentially (a shape the estimator's held-then-fading model only approximates when it is not held), marker
noise (white, or partly varying slowly: the error model that the release fit then adds is tested at the end)."""

import numpy as np
import pytest

import core.analysis.release as release_module
from core.analysis.trial import analyse_markers
from core.errors import EstimationError

from independent_scenes import angle_record, draw_scene
from worlds import hold_release_trial as _trial


def _inside(d, truth, name):
    lo, hi = d[f"{name}_ci95"]
    return lo <= truth[name] <= hi


@pytest.mark.parametrize("reaction_nm", [0.0, 20.0])
def test_under_damped_trials_keep_k_within_one_percent_and_inside_the_interval(reaction_nm):
    t, ankle, cog, mass, truth = _trial(1, zeta=0.35, reaction_nm=reaction_nm)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert abs(d["k"] / truth["k"] - 1) < 0.01
    for name in ("k", "k_s", "b"):
        assert _inside(d, truth, name), (name, d[f"{name}_ci95"], truth[name])
    assert d["poorly_determined"] is None
    # the model the data asked for: a reaction of 20 N m is seen, none is not invented
    assert d["release_model"] == ("reaction" if reaction_nm else "free")
    # the reaction model, which holds the free one, always; the free model beside it only when it is preferred
    assert d["release_models_used"] == (["reaction"] if reaction_nm else ["free", "reaction"])
    assert any(("over the reaction model;" if reaction_nm else "over the free and reaction models;") in note
               for note in d["notes"])


def test_the_free_models_value_stays_out_when_the_data_prefer_the_reaction_model():
    """At the paper's noise, a 15 N m fading reaction: the AICc prefers the reaction model, but the free one is
    only 3 behind and, taking the reaction for stiffness, puts k_s at 11 times the truth. Its value is not
    averaged into the estimate, which lies inside its own interval with the truth. The interval reaches the free
    model's value only because the reaction model itself has a valley there (a stiffer, more damped body with a
    push) that the data do not exclude: then the trial is poorly determined and says so, with both readings."""
    t, ankle, cog, mass, truth = _trial(17, zeta=0.6, reaction_nm=15.0, noise_rad=0.02)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["release_model"] == "reaction" and d["release_models_used"] == ["reaction"]
    assert d["release_model_weights"]["free"] > 0.1
    lo, hi = d["k_s_ci95"]
    free_k_s = d["release_model_estimates"]["free"]["k_s"]
    assert lo <= truth["k_s"] <= hi and lo <= d["k_s"] <= hi
    assert d["k_s"] == d["release_model_estimates"]["reaction"]["k_s"]
    if lo <= free_k_s <= hi:
        assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
        assert "a push after the release and a stiffer, more damped body explain the record equally well" in \
            d["poorly_determined_advice"]


@pytest.mark.parametrize("seed", [10, 34])
@pytest.mark.slow
def test_a_fit_along_the_over_damped_ridge_is_followed_to_an_open_interval_not_refused(seed):
    """Near critical damping at the paper's noise the data say little more than a first-order return, and the
    fit walks the ridge where b and k_s grow together; scipy's default 100 evaluations per parameter ended
    that walk unconverged and the trial was refused. Followed further, it converges, and the answer is the
    honest one: both intervals open, poorly determined, over-damped, and what helps."""
    t, ankle, cog, mass, truth = _trial(seed, zeta=0.9, reaction_nm=15.0, noise_rad=0.02)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["converged"]
    assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
    assert all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
    assert "over-damped" in d["poorly_determined_advice"] and "larger push" in d["poorly_determined_advice"]


@pytest.mark.slow
def test_an_unconverged_model_that_is_not_preferred_is_left_out_and_the_trial_kept():
    """Over-damped (zeta 1.6) without a reaction: the free model is preferred and converges, the reaction
    model's search runs out along the b-k_s ridge. The numbers come from the free model alone, say so, and
    hold; the trial is not refused (an over-damped patient's every trial would be)."""
    t, ankle, cog, mass, truth = _trial(751, zeta=1.6, reaction_nm=0.0, noise_rad=0.01, push=0.1,
                                        direction_deg=30.0)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["release_model"] == "free" and d["release_models_used"] == ["free"] and d["converged"]
    assert all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
    assert d["poorly_determined"] and "over-damped" in d["poorly_determined_advice"]


@pytest.mark.slow
def test_a_fit_that_does_not_converge_gives_no_estimate_and_says_what_to_do(monkeypatch):
    """Near critical damping at the paper's noise a release model's search can walk the ridge where b and k_s
    grow together for longer than it may; the numbers would come from it, so the trial gets none, and the reason
    says what to look at. (Seed 22 did so until the fit searched back to where the velocity last rose from rest:
    it converges now, tests/test_near_critical.py. Here the search's budget is cut so that it cannot, the first
    fit's and the one searched further back alike.)"""
    monkeypatch.setattr(release_module, "FIT_EVALUATIONS_PER_PARAMETER", 1)
    t, ankle, cog, mass, _ = _trial(22, zeta=0.9, reaction_nm=15.0, noise_rad=0.02)
    with pytest.raises(EstimationError, match="the fit of the free release model did not converge.*look at "
                                              "the theta plot.*record the trial again"):
        analyse_markers(t, ankle, cog, mass_kg=mass)


@pytest.mark.slow
def test_an_over_damped_subject_with_a_reaction_is_never_wrong_and_tight():
    """Over-damped (zeta 1.3) with a reaction at the release: the old rule (start 0.2 s after the fastest
    motion) gave k_s -73 % with a 5 % SE. Now each trial's interval contains the truth, or the trial is marked
    poorly determined and says why."""
    for seed in range(4):
        t, ankle, cog, mass, truth = _trial(10 + seed, zeta=1.3, reaction_nm=15.0)
        result = analyse_markers(t, ankle, cog, mass_kg=mass)
        d = result.as_dict()
        covered = all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
        assert covered or d["poorly_determined"], (seed, d["k_s"], d["k_s_ci95"], truth)
        if d["poorly_determined"]:
            assert "over-damped" in d["poorly_determined_advice"] and "larger push" in d["poorly_determined_advice"]


def test_the_release_amplitude_and_peak_velocity_are_reported():
    t, ankle, cog, mass, _ = _trial(3, zeta=0.4, reaction_nm=0.0)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["release_amplitude_deg"] == pytest.approx(np.degrees(0.08), rel=0.05)
    assert 1.0 < d["peak_velocity_deg_s"] < 30.0
    assert d["t_release_s"] == pytest.approx(3.3, abs=0.05)


def _resonant_cases():
    """(b, k_s, hold_s, fade_s) where the fade rate 1/T equals a pole of the 70 kg m^2 system, where closed
    forms divide 0 by 0: the slow and the fast pole of an over-damped one, the double pole of a critically
    damped one (exactly and within 1e-3), and a near-critical system beside its double pole."""
    inertia, b, k_s = 70.0, 300.0, 100.0
    c, a = b / inertia, k_s / inertia
    slow, fast = -c / 2 + np.sqrt(c * c / 4 - a), -c / 2 - np.sqrt(c * c / 4 - a)
    critical = 2 * np.sqrt(inertia * 200.0)
    return [(b, k_s, 0.1, -1 / slow), (b, k_s, 0.0, -1 / fast), (critical, 200.0, 0.2, 2 * inertia / critical),
            (critical, 200.0, 0.05, 2 * inertia / critical * (1 + 1e-3)),
            (critical * (1 + 1e-9), 200.0, 0.05, 2 * inertia / critical), (critical * 1.001, 200.0, 0.05, 0.3)]


@pytest.mark.parametrize("b, k_s, hold_s, fade_s", [(60.0, 300.0, 0.1, 0.2), (250.0, 120.0, 0.3, 0.05),
                                                    (20.0, 600.0, 0.0, 1.4), (140.0, 45.0, 0.6, 0.4),
                                                    (40.0, 200.0, 0.6, 0.01), *_resonant_cases()])
def test_reaction_response_is_the_solution_of_the_forced_pendulum(b, k_s, hold_s, fade_s):
    """The closed form against scipy's solve_ivp of I theta'' + b theta' + k_s theta = u(t) from rest (to
    1e-10 of the response), integrated in two pieces so the integrator does not step across the end of the
    hold; also where the fade rate meets a pole (1e-7 at the double pole, where the closed forms are
    extrapolated from nearby rates)."""
    from scipy.integrate import solve_ivp

    from core.analysis.release import reaction_response

    inertia = 70.0
    t_s = np.concatenate([[0.0, 1e-4], np.sort(np.random.default_rng(1).uniform(0.0, 12.0, 300))])

    def rhs(t, x):
        u = 1.0 if t < hold_s else np.exp(-(t - hold_s) / fade_s)
        return [x[1], (u - b * x[1] - k_s * x[0]) / inertia]

    truth = np.empty_like(t_s)
    start = np.zeros(2)
    if hold_s > 0:
        held = solve_ivp(rhs, (0.0, hold_s), start, rtol=1e-12, atol=1e-15, dense_output=True)
        start = held.y[:, -1]
        truth[t_s < hold_s] = held.sol(t_s[t_s < hold_s])[0]
    after = solve_ivp(rhs, (hold_s, t_s.max()), start, rtol=1e-12, atol=1e-15, dense_output=True)
    truth[t_s >= hold_s] = after.sol(t_s[t_s >= hold_s])[0]
    got = reaction_response(t_s, b, k_s, inertia, hold_s, fade_s)
    double_pole = abs(b * b - 4 * inertia * k_s) < 1e-6 * b * b and abs(fade_s * b / (2 * inertia) - 1) < 2e-3
    np.testing.assert_allclose(got, truth, rtol=0, atol=(1e-7 if double_pole else 1e-10) * np.max(np.abs(truth)))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("zeta, tau_s", [(0.8, 0.15), (1.0, 0.2)])
@pytest.mark.slow
def test_an_exponentially_fading_reaction_near_critical_damping_stays_inside_the_interval(seed, zeta, tau_s):
    """A 28 N m reaction that fades over 0.15-0.2 s looks, near critical damping, much like a stiffer and more
    damped subject: the reaction model has a second valley there. Fitted from one start and profiled along one
    valley, 4 of these 6 trials had an interval miss the truth; now none does."""
    t, ankle, cog, mass, truth = _trial(seed, zeta=zeta, reaction_nm=28.0, tau_s=tau_s)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    for name in ("k", "k_s", "b"):
        assert _inside(d, truth, name), (name, d[name], d[f"{name}_ci95"], truth[name])


def test_the_reported_estimate_comes_from_the_release_model_and_nothing_is_computed_then_overwritten(monkeypatch):
    """A trial runs the release model for its reported numbers and the paper's EKF beside it as the named
    cross-check, and no output-error fit of the recoil window whose numbers the release model would overwrite:
    the run does not call it, the reported b and k_s are the release model's, and the window's figures are the
    EKF's own."""
    from core.analysis import estimation

    def not_run(*args, **kwargs):
        raise AssertionError("the recoil window's output-error fit ran in a trial's analysis")

    monkeypatch.setattr(estimation, "output_error_fit", not_run)
    t, ankle, cog, mass, truth = _trial(3, zeta=0.4, reaction_nm=0.0)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["method"] == "best" and d["estimator"] == "release model"
    used = d["release_models_used"]
    total = sum(d["release_model_weights"][m] for m in used)
    weights = {m: d["release_model_weights"][m] / total for m in used}
    assert d["b"] == pytest.approx(sum(w * d["release_model_estimates"][m]["b"] for m, w in weights.items()))
    assert d["k_s"] == pytest.approx(sum(w * d["release_model_estimates"][m]["k_s"] for m, w in weights.items()))
    assert np.isfinite(d["b_se"]) and np.isfinite(d["k_s_se"])
    assert d["recoil_window_fit"]["b"] == d["ekf_cross_check"]["b"]
    assert d["recoil_window_fit"]["k_s"] == d["ekf_cross_check"]["k_s"]
    assert d["iterations"] == d["ekf_cross_check"]["passes"]
    assert not any(note == estimation.NO_STANDARD_ERROR_NOTE for note in d["notes"])


def _slow_plus_white(rng, n, *, tau_s, slow_fraction, rate_hz=30.0):
    """(n,) unit-variance error: white plus a first-order Gauss-Markov part of time constant tau_s."""
    rho = np.exp(-1.0 / (rate_hz * tau_s))
    slow = np.empty(n)
    slow[0] = rng.normal()
    drive = rng.normal(0.0, np.sqrt(1 - rho * rho), n)
    for i in range(1, n):
        slow[i] = rho * slow[i - 1] + drive[i]
    return np.sqrt(slow_fraction) * slow + np.sqrt(1 - slow_fraction) * rng.normal(size=n)


def test_whitening_undoes_the_arma_error_and_the_slow_error_model_is_its_arma():
    from core.analysis.release import SlowError, whiten
    rng = np.random.default_rng(21)
    e = rng.normal(size=400)
    x = np.empty_like(e)
    for i in range(len(e)):  # x_i = phi x_{i-1} + e_i + psi e_{i-1}
        x[i] = e[i] + (0.8 * x[i - 1] - 0.4 * e[i - 1] if i else 0.0)
    np.testing.assert_allclose(whiten(x, (0.8, -0.4)), e, atol=1e-12)
    np.testing.assert_allclose(whiten(np.column_stack([x, 2 * x]), (0.8, -0.4)), np.column_stack([e, 2 * e]),
                               atol=1e-12)
    # white plus slow written as an ARMA(1,1): whitening by it leaves no correlation at any lag
    error = SlowError(rho=float(np.exp(-1 / 15)), slow_fraction=0.6, dt_s=1 / 30)
    u = whiten(_slow_plus_white(rng, 20000, tau_s=0.5, slow_fraction=0.6), error.arma)[100:]
    u = u - u.mean()
    for lag in (1, 2, 5, 15, 30):
        assert abs(u[lag:] @ u[:-lag] / (u @ u)) < 3 / np.sqrt(len(u)), lag
    assert error.time_constant_s == pytest.approx(0.5)


def test_a_slowly_varying_error_is_found_and_none_is_invented():
    from core.analysis.release import slow_error
    rng = np.random.default_rng(22)
    found = slow_error(_slow_plus_white(rng, 3000, tau_s=0.5, slow_fraction=0.6), 1 / 30)
    assert found is not None
    assert found.time_constant_s == pytest.approx(0.5, rel=0.3)  # its sampling spread over 100 s: +-0.1 s
    assert found.slow_fraction == pytest.approx(0.6, abs=0.1)
    # white noise: the 1 % test calls none of 20 records slowly varying
    assert sum(slow_error(rng.normal(size=300), 1 / 30) is not None for _ in range(20)) == 0
    # residuals that look anti-persistent (a model that absorbed slow error leaves them) are not modelled: an
    # error model fitted to them would weight the slow part of the motion many times over
    e = rng.normal(size=600)
    assert slow_error(e[1:] - 0.9 * e[:-1], 1 / 30) is None


@pytest.mark.slow
def test_intervals_hold_when_most_of_the_marker_error_varies_slowly():
    """70 % of the marker error a first-order process of 0.6 s (twice the benchmark's time constant, most of
    its variance), under-damped subjects with a reaction: fitted as if the error were white, the intervals for
    k, k_s and b all held in 2 of these 8 trials (b's error up to 3.5 half-widths, k_s's 3.9); with the slow
    error fitted and profiled with the model, in 7."""
    covered = 0
    for seed in range(8):
        t, ankle, cog, mass, truth = _trial(seed, zeta=0.3 + 0.1 * (seed % 4), reaction_nm=10.0, noise_rad=0.003,
                                            slow_fraction=0.7, slow_tau_s=0.6, direction_deg=40.0 * seed)
        d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
        assert d["slow_error"] is not None and 0.2 < d["slow_error"]["slow_fraction"] < 1.0
        covered += all(_inside(d, truth, name) for name in ("k", "k_s", "b"))
    assert covered >= 7


def test_the_reactions_held_part_is_the_pendulum_driven_by_the_hold_alone():
    """reaction_parts' first part against solve_ivp with u = 1 N m for s < d and nothing after (1e-10 of the
    response); the second is the rest of reaction_response (the fade from d on)."""
    from scipy.integrate import solve_ivp

    from core.analysis.release import reaction_parts, reaction_response

    inertia, b, k_s, hold_s, fade_s = 70.0, 60.0, 300.0, 0.2, 0.15
    t_s = np.sort(np.random.default_rng(2).uniform(0.0, 8.0, 200))

    def rhs(t, x):
        return [x[1], ((1.0 if t < hold_s else 0.0) - b * x[1] - k_s * x[0]) / inertia]

    held_ivp = solve_ivp(rhs, (0.0, hold_s), np.zeros(2), rtol=1e-12, atol=1e-15, dense_output=True)
    after = solve_ivp(rhs, (hold_s, t_s.max()), held_ivp.y[:, -1], rtol=1e-12, atol=1e-15, dense_output=True)
    truth = np.where(t_s < hold_s, held_ivp.sol(np.minimum(t_s, hold_s))[0], after.sol(np.maximum(t_s, hold_s))[0])
    held, faded = reaction_parts(t_s, b, k_s, inertia, hold_s, fade_s)
    np.testing.assert_allclose(held, truth, rtol=0, atol=1e-10 * np.max(np.abs(truth)))
    assert np.all(faded[t_s < hold_s] == 0.0)
    np.testing.assert_allclose(held + faded, reaction_response(t_s, b, k_s, inertia, hold_s, fade_s), rtol=0,
                               atol=1e-14)


def test_a_push_followed_by_a_pull_does_not_bias_the_stiffness_of_a_well_determined_trial():
    """Scene 54 of the independent generator (zeta 0.64; a 22 N m push held 0.24 s, then a pull of 0.4 of it for
    as long, then fading: tests/independent_scenes.py's biphasic). With the fade's amplitude tied to the held
    push the pull read as extra damping and a softer body: well determined with k_s 196 (171-223) for a true 285,
    missed by more than the interval's width. The fade's own amplitude (either sign) fits the pull: the
    intervals hold the truth."""
    scene = draw_scene(54)
    assert scene.push == "biphasic" and 0.5 <= scene.zeta < 0.85
    t, ankle, cog, mass, truth = angle_record(scene)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    for name in ("k", "k_s", "b"):
        assert _inside(d, truth, name), (name, d[f"{name}_ci95"], truth[name])
    assert d["release_model"] == "reaction_freed" and d["reaction_fade_nm"] * d["reaction_nm"] < 0


def test_a_kick_at_the_largest_torque_is_not_taken_for_a_pull_after_the_push():
    """Over-damped (zeta 1.2) at the paper's noise, no reaction (a trial of test_subject_stats' over-damped subject).
    The fade with its own amplitude, searched over every hold, fade and release, improves the tied fade's fit of
    such records beyond the nominal 5 % point in 30-40 % of them; weighed by its AICc it read this one as a kick at
    the subject's largest torque (212 N m) and a body 3.4 times too stiff with a sixtieth of its damping (k_s 879,
    b 5 for a true 260 and 319), became the reported model and moved the subject's pooled b to 3.2 times the
    truth. It is weighed only where the data rule the tied fade out (10 AICc): here they do not, and the
    numbers and intervals are the free and tied models', which hold the truth."""
    t, ankle, cog, mass, truth = _trial(6, zeta=1.2, reaction_nm=0.0, noise_rad=0.02)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    assert d["reaction_fade_nm"] is None  # the reported model's fade is not one of its own
    assert d["release_model_weights"]["reaction_freed"] == 0.0
    assert "reaction_freed" not in d["release_models_used"] and d["release_model"] in ("free", "reaction")
    for name in ("k", "k_s", "b"):
        assert _inside(d, truth, name), (name, d[f"{name}_ci95"], truth[name])
