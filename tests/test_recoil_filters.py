"""The recoil finder's two filters are scipy's, written out so that a command need not import scipy.signal and
scipy.ndimage: held equal to them here."""

import numpy as np
import pytest
from scipy.ndimage import median_filter
from scipy.signal import savgol_coeffs, savgol_filter

from core.analysis.recoil import median_smooth, savgol_velocity


@pytest.mark.parametrize("n, size", [(20, 3), (200, 7), (901, 5)])
def test_median_smooth_is_scipys_mirrored_median_filter(n, size):
    x = np.random.default_rng(n).normal(size=n).cumsum()
    x[n // 3] += 40.0  # a spike
    np.testing.assert_array_equal(median_smooth(x, size), median_filter(x, size=size, mode="mirror"))


@pytest.mark.parametrize("n, window, dt", [(20, 5, 1 / 30), (200, 15, 1 / 30), (901, 31, 0.01), (11, 11, 0.1)])
def test_savgol_velocity_is_scipys_savgol_derivative(n, window, dt):
    x = np.sin(np.arange(n) * dt * 2.0) + np.random.default_rng(window).normal(0, 0.01, n)
    velocity, norm = savgol_velocity(x, window, dt)
    np.testing.assert_allclose(velocity, savgol_filter(x, window, 2, deriv=1, delta=dt), rtol=1e-9, atol=1e-9)
    assert norm == pytest.approx(float(np.linalg.norm(savgol_coeffs(window, 2, deriv=1, delta=dt))), rel=1e-12)
