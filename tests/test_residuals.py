"""Residual diagnostics (issue 13): a poor model fit is visible as its RMS and its autocorrelation at 1 s."""

import numpy as np

from core.analysis.residuals import residual_diagnostics
from core.analysis.trial import analyse_markers

from worlds import hold_release_trial


def test_white_noise_has_no_autocorrelation_and_its_own_rms():
    rng = np.random.default_rng(5)
    t = np.arange(0, 10, 1 / 30)
    model = 0.05 * np.exp(-t) * np.cos(3 * t)
    d = residual_diagnostics(t, model + rng.normal(0, np.radians(0.1), len(t)), model)
    assert abs(d["residual_rms_deg"] - 0.1) < 0.01
    assert abs(d["residual_autocorrelation_1s"]) < 0.15
    assert d["residual_samples"] == len(t)


def test_a_motion_the_model_misses_shows_as_autocorrelation():
    rng = np.random.default_rng(6)
    t = np.arange(0, 10, 1 / 30)
    missed = np.radians(0.3) * np.sin(2 * np.pi * t / 8.0)  # a slow drift the model has no term for
    d = residual_diagnostics(t, missed + rng.normal(0, np.radians(0.05), len(t)), np.zeros_like(t))
    assert d["residual_autocorrelation_1s"] > 0.6


def test_too_few_samples_give_no_figures_rather_than_noise():
    t = np.arange(10) / 30
    d = residual_diagnostics(t, np.zeros(10), np.full(10, np.nan))
    assert d == {"residual_rms_deg": None, "residual_autocorrelation_1s": None, "residual_samples": 0}


def test_every_trial_result_carries_its_residual_figures():
    t, ankle, cog, mass, _ = hold_release_trial(3, zeta=0.4, reaction_nm=0.0, noise_rad=0.002)
    d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    # marker noise of 0.002 rad per coordinate: the angle's residual is about that, white
    assert 0.05 < d["residual_rms_deg"] < 0.2
    assert abs(d["residual_autocorrelation_1s"]) < 0.2
