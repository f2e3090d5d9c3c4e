"""The frequency cross-check of section III (eq. 15): k = m g h + m h^2 w^2 from the FFT peak of theta.

The spectral peak of a damped free response sits near the damped frequency w_d = w_n sqrt(1 - zeta^2), not
w_n, so the paper's k_freq is biased low for damped subjects; `k_freq_corrected` uses w_n = w_d /
sqrt(1 - zeta^2) with zeta from the EKF. Over-damped records have no oscillation: no estimate, and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.analysis.pendulum import G_M_S2

MIN_PAD = 1 << 16


@dataclass(frozen=True)
class FrequencyCheck:
    """peak_hz: interpolated spectral peak (Hz), NaN when none; k_freq, k_freq_corrected in N m/rad, NaN when
    no estimate; reason says why not."""

    peak_hz: float
    k_freq: float
    k_freq_corrected: float
    reason: str = ""

    @property
    def available(self) -> bool:
        return np.isfinite(self.k_freq)

    def as_dict(self) -> dict:
        f = (lambda v: float(v) if np.isfinite(v) else None)
        return {"peak_hz": f(self.peak_hz), "k_freq": f(self.k_freq),
                "k_freq_corrected": f(self.k_freq_corrected), "reason": self.reason or None}


def spectral_peak_hz(t_s: np.ndarray, theta: np.ndarray) -> tuple[float, str]:
    """Peak of the zero-padded amplitude spectrum of theta minus its mean, refined by a parabola through the
    three bins around it. Uneven or gappy records are resampled to their median step first."""
    t_s = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta, dtype=float)
    good = np.isfinite(theta)
    if good.sum() < 16:
        return float("nan"), "fewer than 16 valid samples: too short for a spectrum"
    tt, th = t_s[good], theta[good]
    dt = float(np.median(np.diff(tt)))
    grid = np.arange(tt[0], tt[-1] + 0.5 * dt, dt)
    x = np.interp(grid, tt, th)
    x = x - x.mean()
    n_fft = max(MIN_PAD, 1 << int(np.ceil(np.log2(8 * x.size))))
    spec = np.abs(np.fft.rfft(x, n_fft))
    freqs = np.fft.rfftfreq(n_fft, dt)
    i = int(np.argmax(spec[1:])) + 1
    # a peak that is merely the low-frequency end of a decaying (non-oscillating) spectrum is no peak
    resolution = 1.0 / (grid[-1] - grid[0] + dt)
    if freqs[i] < resolution or i >= spec.size - 1:
        return float("nan"), "the spectrum has no peak away from 0 Hz: the record does not oscillate"
    a, b, c = spec[i - 1], spec[i], spec[i + 1]
    denom = a - 2 * b + c
    shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
    return float(freqs[i] + shift * (freqs[1] - freqs[0])), ""


def frequency_check(t_s, theta, *, mass_kg: float, h_m: float, zeta: float | None = None,
                    inertia_kgm2: float | None = None, model_theta=None,
                    model_omega_n: float | None = None) -> FrequencyCheck:
    """k_freq (eq. 15 with the FFT peak as the natural frequency: k = m g h + I_h w^2, I_h = m h^2 unless
    given) and the damping-corrected k_freq.

    The correction: the spectral peak of a damped free response lies near w_d = w_n sqrt(1 - zeta^2), but
    exactly where depends on the initial state and the record's length. Given the fitted model's response
    over the same samples (model_theta) and its w_n, the peak ratio is measured on the model's own spectrum
    and divided out; otherwise w_n = w_peak / sqrt(1 - zeta^2)."""
    nan = float("nan")
    mgh = mass_kg * G_M_S2 * h_m
    inertia = mass_kg * h_m ** 2 if inertia_kgm2 is None else inertia_kgm2
    if zeta is not None and np.isfinite(zeta) and zeta >= 1.0:
        return FrequencyCheck(nan, nan, nan, reason=f"over-damped (zeta = {zeta:.2f}): the record does not "
                              "oscillate, so there is no natural frequency to read from its spectrum; the "
                              "EKF estimate stands alone")
    peak, why = spectral_peak_hz(t_s, theta)
    if not np.isfinite(peak):
        return FrequencyCheck(nan, nan, nan, reason=why)
    w = 2 * np.pi * peak
    k_freq = mgh + inertia * w ** 2
    if zeta is None or not np.isfinite(zeta):
        return FrequencyCheck(peak, k_freq, nan, reason="no damping ratio to correct with")
    ratio = np.sqrt(1.0 - zeta ** 2)
    if model_theta is not None and model_omega_n is not None and np.isfinite(model_omega_n):
        model_peak, _ = spectral_peak_hz(t_s, model_theta)
        if np.isfinite(model_peak) and model_peak > 0:
            ratio = 2 * np.pi * model_peak / model_omega_n
    w_n = w / ratio
    return FrequencyCheck(peak, k_freq, mgh + inertia * w_n ** 2)
