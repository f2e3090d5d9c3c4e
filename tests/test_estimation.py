import numpy as np
import pytest

from core.errors import EstimationError, InputError
from core.analysis.estimation import fit_record, output_error_fit, total_stiffness
from oracles import paper_synthetic_record


def _errors(noise, n_seeds, **kw):
    rows = []
    measure = kw.pop("measure", "theta+omega")
    for seed in range(n_seeds):
        t, y, truth = paper_synthetic_record(seed, noise, **kw)
        r = fit_record(t, y if measure == "theta+omega" else y[:, 0], truth["inertia"], measure=measure)
        rows.append((r.b - truth["b"], r.k_s - truth["k_s"], r.b_se, r.k_s_se, r.theta_f - truth["theta_f"]))
    return np.array(rows), truth


@pytest.mark.slow
def test_default_method_on_the_paper_synthetic_test():
    errs, truth = _errors(0.02, 40)
    rel_b = np.abs(errs[:, 0]) / truth["b"]
    rel_k = np.abs(errs[:, 1]) / truth["k_s"]
    # READING-NOTES: the best achievable at this noise is about 12 % / 10 %
    assert rel_b.mean() < 0.14 and rel_k.mean() < 0.12


@pytest.mark.slow
def test_default_method_is_as_good_as_the_least_squares_reference():
    """Within 1.3x of an LS fit of the exact free response started at the truth (theta_f known)."""
    ours, ref = [], []
    for seed in range(25):
        t, y, truth = paper_synthetic_record(seed, 0.02)
        r = fit_record(t, y, truth["inertia"], measure="theta+omega")
        p, _, _ = output_error_fit(t, y, truth["inertia"], starts=[(truth["b"], truth["k_s"])], theta_f=0.0)
        ours.append((abs(r.b - truth["b"]), abs(r.k_s - truth["k_s"])))
        ref.append((abs(p[2] - truth["b"]), abs(p[3] - truth["k_s"])))
    ratio = np.mean(ours, axis=0) / np.mean(ref, axis=0)
    assert np.all(ratio < 1.3), ratio


@pytest.mark.slow
def test_standard_errors_are_honest():
    """|error| < 2 SE in 90-98 % of runs (nominal 95.4 %)."""
    errs, _ = _errors(0.02, 100)
    cover_b = np.mean(np.abs(errs[:, 0]) < 2 * errs[:, 2])
    cover_k = np.mean(np.abs(errs[:, 1]) < 2 * errs[:, 3])
    assert 0.88 <= cover_b <= 0.99 and 0.88 <= cover_k <= 0.99, (cover_b, cover_k)


@pytest.mark.parametrize("zeta", [1.0, 1.5])
def test_over_damped(zeta):
    errs, truth = _errors(0.002, 15, zeta=zeta)
    assert np.mean(np.abs(errs[:, 0])) / truth["b"] < 0.08
    assert np.mean(np.abs(errs[:, 1])) / truth["k_s"] < 0.08
    assert np.mean(np.abs(errs[:, 0]) < 3 * errs[:, 2]) >= 0.9


def test_theta_only_with_equilibrium_offset():
    errs, truth = _errors(0.002, 15, measure="theta", theta_f=0.03)
    assert np.mean(np.abs(errs[:, 0])) / truth["b"] < 0.05
    assert np.mean(np.abs(errs[:, 1])) / truth["k_s"] < 0.06
    assert np.max(np.abs(errs[:, 4])) < 0.003


def test_paper_method_reproduces_section_II_F():
    t, y, truth = paper_synthetic_record(2, 0.02)
    r = fit_record(t, y, truth["inertia"], method="paper", measure="theta+omega")
    assert r.converged
    assert abs(r.b - truth["b"]) / truth["b"] < 0.2
    assert abs(r.k_s - truth["k_s"]) / truth["k_s"] < 0.2
    assert len(r.pass_history) == r.iterations


def test_missing_samples_and_uneven_times():
    t, y, truth = paper_synthetic_record(4, 0.002)
    keep = np.ones(t.size, bool)
    keep[::7] = False  # uneven sampling
    t, y = t[keep], y[keep].copy()
    y[100:110, 0] = np.nan
    r = fit_record(t, y[:, 0], truth["inertia"], measure="theta")
    assert abs(r.b - truth["b"]) < 3 * r.b_se and r.b_se < 0.05 * truth["b"]
    assert abs(r.k_s - truth["k_s"]) < 3 * r.k_s_se and r.k_s_se < 0.05 * truth["k_s"]


def test_stiffness_and_frequency_summary():
    t, y, truth = paper_synthetic_record(5, 0.002)
    r = fit_record(t, y, truth["inertia"], measure="theta+omega")
    s = total_stiffness(r, truth["mass_kg"], truth["h_m"])
    assert s.k == pytest.approx(truth["k"], rel=0.01)
    assert r.zeta == pytest.approx(0.5, rel=0.05)
    assert r.omega_n == pytest.approx(np.sqrt(truth["k_s"] / truth["inertia"]), rel=0.02)


@pytest.mark.parametrize("t, y, err, match", [
    ([0, 1, 1, 2] + list(range(3, 20)), np.zeros(21), InputError, "does not increase"),
    (np.arange(20.0), np.r_[np.zeros(19), np.inf], InputError, "infinity"),
    (np.arange(20.0), np.r_[np.zeros(8), np.full(12, np.nan)], EstimationError, "valid theta"),
    (np.r_[np.arange(19.0), np.nan], np.zeros(20), InputError, "time column"),
])
def test_bad_records(t, y, err, match):
    with pytest.raises(err, match=match):
        fit_record(np.asarray(t, float), y, 100.0)


def test_bad_arguments():
    t, y, _ = paper_synthetic_record(0, 0.01)
    with pytest.raises(InputError, match="method"):
        fit_record(t, y, 100.0, method="magic")
    with pytest.raises(InputError, match="inertia"):
        fit_record(t, y, -1.0)
    with pytest.raises(InputError, match="omega"):
        fit_record(t, y[:, 0], 100.0, measure="theta+omega")


def test_missing_theta_samples_are_said_not_silent():
    t = np.arange(300) * 0.1
    rng = np.random.default_rng(4)
    theta = 0.1 * np.exp(-t / 5) * np.cos(2 * t) + rng.normal(0, 1e-4, t.size)
    theta[50:55] = np.nan
    fit = fit_record(t, theta, 100.0)
    assert any("5 of 300 theta samples are missing" in n for n in fit.notes)
    assert np.isfinite(fit.b) and np.isfinite(fit.k_s)



def test_the_batched_transition_terms_are_the_single_systems():
    """The fit's start grid ranks hundreds of systems at once (under-, over- and critically damped): each row is
    what the one-system formula gives."""
    from core.analysis.pendulum import transition_terms, transition_terms_many

    t = np.linspace(0.0, 12.0, 361)
    a = np.array([4.0, 4.0, 1.0, 0.3, 9.0, 1e-4])
    c = np.array([0.5, 4.0 + 1e-7, 8.0, 40.0, 6.0, 0.0])  # under-damped, critical, over, far apart, ...
    ec, es = transition_terms_many(t, a, c)
    for g in range(len(a)):
        one_ec, one_es = transition_terms(t, a[g], c[g])
        np.testing.assert_allclose(ec[g], one_ec, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(es[g], one_es, rtol=1e-9, atol=1e-12)


def test_a_covariance_that_is_not_positive_gives_no_standard_error_and_says_so(b_variance_negative):
    """A record that cannot tell b from k_s can leave a negative variance in the fit's covariance: its SE is
    none (NaN, without numpy's warning on stderr) and the fit says why, rather than a number from nowhere."""
    import warnings
    t, y, truth = paper_synthetic_record(0, 0.002)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        fit = fit_record(t, y[:, 0], truth["inertia"])
    assert np.isnan(fit.b_se) and np.isfinite(fit.k_s_se)
    assert any("no standard error" in note for note in fit.notes)
