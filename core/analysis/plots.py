"""PNG plots of a trial for the report: theta measured vs estimated with the recoil phase marked, and b and
k_s over the filter passes. Matplotlib's Agg canvas only (no GUI toolkit is loaded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from core.errors import InputError


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise InputError(f"cannot write the plot {path}: {exc.strerror or exc}") from exc
    return path


def plot_theta(path: str | Path, t_s: np.ndarray, theta_rad: np.ndarray, fit_t_s: np.ndarray,
               fit_theta_rad: np.ndarray, *, t_recoil_s: float, t_release_s: float, title: str = "") -> Path:
    """t_s, theta_rad: (N,) the whole trial; fit_t_s, fit_theta_rad: (M,) the estimate over the recoil."""
    fig = Figure(figsize=(8, 3.6))
    ax = fig.add_subplot(111)
    ax.plot(t_s, np.degrees(theta_rad), ".", ms=2.5, color="0.45", label="measured")
    ax.plot(fit_t_s, np.degrees(fit_theta_rad), "-", lw=1.6, color="tab:red", label="estimated")
    ax.axvspan(t_recoil_s, fit_t_s[-1] if len(fit_t_s) else t_recoil_s, color="tab:orange", alpha=0.12,
               label="recoil phase")
    ax.axvline(t_release_s, color="tab:blue", lw=0.8, ls="--", label="release")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("theta (deg, forward +)")
    ax.set_title(title or "sway angle")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, Path(path))


def plot_passes(path: str | Path, pass_history: np.ndarray, *, b: float, k_s: float, b_ci95, k_s_ci95) -> Path:
    """pass_history: (P, 2) b and k_s after each pass of the paper's iterated EKF (the cross-check); b, k_s
    and their 95 % intervals (low, high; an open end None or infinite): the reported estimate (the release
    model), so the two methods are seen together, each named."""
    hist = np.asarray(pass_history, float).reshape(-1, 2)
    fig = Figure(figsize=(8, 3.6))
    for col, (name, value, ci, unit) in enumerate((("b", b, b_ci95, "N m s/rad"), ("k_s", k_s, k_s_ci95, "N m/rad"))):
        ax = fig.add_subplot(1, 2, col + 1)
        passes = np.arange(1, len(hist) + 1)
        if len(hist):
            ax.plot(passes, hist[:, col], "o-", ms=3, label=f"paper's EKF passes (last {hist[-1, col]:.4g})")
        ax.axhline(value, color="tab:red", ls="--", label=f"reported, release model ({value:.4g})")
        if ci:
            lo, hi = ci
            ax.axhspan(lo if lo is not None else ax.get_ylim()[0], hi if hi is not None and np.isfinite(hi)
                       else ax.get_ylim()[1], color="tab:red", alpha=0.15, label="reported 95 % CI")
        ax.set_xlabel("filter pass")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, Path(path))


def plot_residuals(path: str | Path, t_s: np.ndarray, residual_rad: np.ndarray, *, rms_deg: float | None,
                   autocorrelation_1s: float | None) -> Path:
    """t_s, residual_rad: (N,) the fitted samples' measured minus model angle."""
    fig = Figure(figsize=(8, 2.8))
    ax = fig.add_subplot(111)
    ax.plot(t_s, np.degrees(residual_rad), ".-", ms=2.5, lw=0.6, color="0.3")
    ax.axhline(0.0, color="tab:red", lw=0.8)
    said = [f"RMS {rms_deg:.3f} deg" if rms_deg is not None else None,
            f"autocorrelation at 1 s {autocorrelation_1s:+.2f}" if autocorrelation_1s is not None else None]
    ax.set_title("residual of the fit (measured - model): " + ", ".join(s for s in said if s), fontsize=9)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("residual (deg)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, Path(path))


def plot_timestamps(path: str | Path, times_s: list[np.ndarray], pair_t_s: np.ndarray, skew_s: np.ndarray, *,
                    drift_ms_per_min: float) -> Path:
    """The recording's timing: each camera's frame intervals (ms) over time, and the skew (ms) of the frame
    pairs, with the drift between the cameras' real frame rates. times_s: per camera (N_c,) s; pair_t_s,
    skew_s: (P,) s."""
    fig = Figure(figsize=(8, 4.6))
    ax = fig.add_subplot(2, 1, 1)
    t0 = min(float(t[0]) for t in times_s if len(t)) if any(len(t) for t in times_s) else 0.0
    for k, t in enumerate(times_s):
        if len(t) > 1:
            ax.plot(np.asarray(t[1:]) - t0, 1000.0 * np.diff(t), ".", ms=2.5, label=f"camera {k}")
    ax.set_ylabel("frame interval (ms)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("frame timing" + (f": camera 1 drifts {drift_ms_per_min:+.1f} ms per minute against camera 0"
                                   if np.isfinite(drift_ms_per_min) else ""), fontsize=9)
    ax = fig.add_subplot(2, 1, 2)
    ax.plot(np.asarray(pair_t_s) - t0, 1000.0 * np.asarray(skew_s), ".", ms=2.5, color="tab:purple")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pair skew (ms)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, Path(path))
