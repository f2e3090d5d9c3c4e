import numpy as np
import pytest

from core.analysis.frequency import frequency_check, spectral_peak_hz
from core.analysis.pendulum import free_response


def test_peak_of_a_lightly_damped_record_is_the_natural_frequency():
    t = np.arange(0, 30, 0.1)
    th, _ = free_response(t, 0.1, 0.0, 10.0, 215.2, 100.0)
    peak, why = spectral_peak_hz(t, th)
    assert why == ""
    assert 2 * np.pi * peak == pytest.approx(np.sqrt(2.152), rel=0.01)


def test_k_freq_and_correction():
    t = np.arange(0, 30, 0.1)
    mass, h = 80.0, 1.0
    inertia = mass * h * h
    k_s = 215.2
    b = 2 * 0.3 * np.sqrt(inertia * k_s)
    th, _ = free_response(t, 0.1, 0.0, b, k_s, inertia)
    k_true = k_s + mass * 9.81 * h
    rng = np.random.default_rng(1)
    noisy = th + 0.02 + rng.normal(0, 0.002, t.size)
    plain = frequency_check(t, noisy, mass_kg=mass, h_m=h, zeta=0.3)
    assert plain.k_freq < k_true  # the damped peak biases the paper's figure low
    fc = frequency_check(t, noisy, mass_kg=mass, h_m=h, zeta=0.3, model_theta=th,
                         model_omega_n=np.sqrt(k_s / inertia))
    assert fc.k_freq == plain.k_freq
    assert abs(fc.k_freq_corrected - k_true) < 0.7 * abs(fc.k_freq - k_true)
    exact = frequency_check(t, th, mass_kg=mass, h_m=h, zeta=0.3, model_theta=th,
                            model_omega_n=np.sqrt(k_s / inertia))
    assert exact.k_freq_corrected == pytest.approx(k_true, abs=0.01)


def test_over_damped_gives_no_estimate_and_says_why():
    t = np.arange(0, 30, 0.1)
    th, _ = free_response(t, 0.1, 0.0, 600.0, 215.2, 80.0)
    fc = frequency_check(t, th, mass_kg=80.0, h_m=1.0, zeta=1.5)
    assert not fc.available and "over-damped" in fc.reason
    fc2 = frequency_check(t, th, mass_kg=80.0, h_m=1.0)
    assert not fc2.available and "no peak" in fc2.reason


def test_too_short():
    fc = frequency_check(np.arange(5.0), np.zeros(5), mass_kg=80, h_m=1)
    assert not fc.available and "16" in fc.reason
