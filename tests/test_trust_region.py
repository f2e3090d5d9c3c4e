"""core.analysis.trust_region is scipy's Trust Region Reflective (least_squares(method="trf", x_scale="jac")) with
its linear algebra compiled: the same iterates, so the same evaluations, the same ends and the same termination,
on problems whose ends lie inside the bounds, on them, and where a step is reflected off them; and on the release
model's own fits."""

import numpy as np
import pytest
import scipy.optimize

from core.analysis import trust_region


def _two_exponentials(rng):
    t = np.linspace(0.0, 3.0, 200)
    y = rng.uniform(0.5, 2) * np.exp(-rng.uniform(0.5, 3) * t) + rng.uniform(-1, 1) * np.exp(-rng.uniform(3, 8) * t)
    y = y + 0.01 * rng.standard_normal(t.size)

    def residuals(q):
        return q[0] * np.exp(-q[1] * t) + q[2] * np.exp(-q[3] * t) - y

    def jacobian(q):
        e1, e2 = np.exp(-q[1] * t), np.exp(-q[3] * t)
        return np.column_stack([e1, -q[0] * t * e1, e2, -q[2] * t * e2])

    # tight enough that many ends lie on a bound (the amplitudes' especially)
    lb, ub = np.array([0.0, 0.1, -0.3, 2.0]), np.array([1.5, 10.0, 0.5, 20.0])
    return residuals, jacobian, lb, ub


@pytest.mark.parametrize("tolerances", [{}, {"ftol": 1e-6, "xtol": 1e-6, "max_nfev": 25}])
def test_the_same_iterates_as_scipys_trf(tolerances):
    rng = np.random.default_rng(7)
    on_a_bound = 0
    for _ in range(60):
        residuals, jacobian, lb, ub = _two_exponentials(rng)
        x0 = np.clip(rng.uniform(lb, ub), lb + 1e-3, ub - 1e-3)
        ours = trust_region.least_squares(residuals, jacobian, x0, lb, ub, **tolerances)
        ref = scipy.optimize.least_squares(residuals, x0, jac=jacobian, bounds=(lb, ub), method="trf",
                                           x_scale="jac", **tolerances)
        assert (ours.nfev, ours.njev, ours.status, ours.success) == (ref.nfev, ref.njev, ref.status, ref.success)
        np.testing.assert_allclose(ours.x, ref.x, rtol=1e-10, atol=1e-12)
        assert ours.cost == pytest.approx(ref.cost, rel=1e-10)
        np.testing.assert_allclose(ours.fun, ref.fun, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(ours.jac, ref.jac, rtol=1e-8, atol=1e-12)
        on_a_bound += bool(np.any(ref.active_mask))
    assert on_a_bound >= 10  # the bounds were met, not only the interior


def test_residuals_that_fail_on_a_step_shrink_the_region_as_scipy_does():
    """Residuals that are not finite past q = 2 (a model that fails there): the step is refused and the region
    shrunk, without counting as a reduction; and residuals not finite at the start are refused by name."""
    t = np.linspace(0.0, 1.0, 30)
    y = np.exp(1.9 * t)

    def residuals(q):
        return np.exp(q[0] * t) - y if q[0] < 2.0 else np.full(t.size, np.nan)

    def jacobian(q):
        return (t * np.exp(q[0] * t))[:, None]

    lb, ub = np.array([-5.0]), np.array([5.0])
    ours = trust_region.least_squares(residuals, jacobian, np.array([0.0]), lb, ub)
    ref = scipy.optimize.least_squares(residuals, np.array([0.0]), jac=jacobian, bounds=(lb, ub), method="trf",
                                       x_scale="jac")
    assert (ours.nfev, ours.status) == (ref.nfev, ref.status)
    assert ours.x[0] == pytest.approx(1.9, rel=1e-6) and ours.x[0] == pytest.approx(ref.x[0], rel=1e-10)
    with pytest.raises(ValueError, match="not finite in the initial point"):
        trust_region.least_squares(residuals, jacobian, np.array([3.0]), lb, ub)
    with pytest.raises(ValueError, match="outside of provided bounds"):
        trust_region.least_squares(residuals, jacobian, np.array([6.0]), lb, ub)


def test_the_release_models_fits_and_profile_steps_end_where_scipys_do(monkeypatch):
    """Every bounded fit three trials' analyses make (each model's starts and valleys, every profile step of b
    and k_s) given to scipy's trf too. The two use different BLAS builds (numba's, numpy's), so their last bits
    differ, and in an ill-conditioned fit (a reaction whose hold and fade trade against each other) that can
    end a walk one evaluation sooner or later, on either side: here 8 of 133 fits, the cost of the worst 0.13 %
    apart (a profile step that scipy ended on its 25 evaluations and this one on ftol). The rest take scipy's
    steps exactly."""
    from core.analysis.trial import analyse_markers

    from worlds import hold_release_trial

    own = trust_region.least_squares
    compared = []

    def both(fun, jac, x0, lb, ub, **options):
        ours = own(fun, jac, x0, lb, ub, **options)
        ref = scipy.optimize.least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                                           **options)
        compared.append((ours.nfev == ref.nfev, ours.cost / ref.cost - 1.0))
        return ours

    monkeypatch.setattr(trust_region, "least_squares", both)
    for seed, zeta in ((4, 0.5), (5, 0.3), (6, 0.9)):
        t, ankle, cog, mass, truth = hold_release_trial(seed, zeta=zeta, reaction_nm=15.0)
        analyse_markers(t, ankle, cog, mass_kg=mass)
    assert len(compared) > 100
    same = sum(s for s, _ in compared)
    assert same >= 0.9 * len(compared), f"{same} of {len(compared)} took scipy's number of evaluations"
    gaps = np.abs([c for _, c in compared])
    assert np.median(gaps) < 1e-9 and np.max(gaps) < 5e-3, (np.median(gaps), np.max(gaps))
