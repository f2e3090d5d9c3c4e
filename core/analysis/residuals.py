"""Is the model a fair description of the trial? The residuals of the reported fit, measured minus model: their
RMS (deg) and their autocorrelation at 1 s. White measurement noise gives an autocorrelation near 0; a model
that misses part of the motion (a reaction it has no shape for, the subject's own sway) leaves residuals that
still correlate a second later."""

from __future__ import annotations

import numpy as np

AUTOCORRELATION_LAG_S = 1.0
MIN_SAMPLES = 20


def residual_diagnostics(t_s: np.ndarray, theta_rad: np.ndarray, theta_model_rad: np.ndarray) -> dict:
    """t_s: (N,) s; theta_rad, theta_model_rad: (N,) rad, NaN where there is none. Returns {residual_rms_deg,
    residual_autocorrelation_1s, residual_samples} over the samples that have both (None when under
    MIN_SAMPLES, or when the record is shorter than the lag)."""
    t_s = np.asarray(t_s, float)
    r = np.asarray(theta_rad, float) - np.asarray(theta_model_rad, float)
    ok = np.isfinite(r)
    out = {"residual_rms_deg": None, "residual_autocorrelation_1s": None, "residual_samples": int(ok.sum())}
    if ok.sum() < MIN_SAMPLES:
        return out
    t, r = t_s[ok], r[ok]
    out["residual_rms_deg"] = float(np.degrees(np.sqrt(np.mean(r * r))))
    dt = float(np.median(np.diff(t)))
    lag = int(round(AUTOCORRELATION_LAG_S / dt)) if dt > 0 else 0
    r = r - r.mean()
    if 0 < lag < len(r) - MIN_SAMPLES // 2 and r @ r > 0:
        out["residual_autocorrelation_1s"] = float((r[lag:] @ r[:-lag]) / len(r) / ((r @ r) / len(r)))
    return out
