"""Analysing one trial: 3D markers -> theta -> recoil phase -> EKF fit -> FFT check -> result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.analysis.estimation import FitResult, fit_record, total_stiffness
from core.errors import InputError
from core.analysis.frequency import FrequencyCheck, frequency_check
from core.sway.angle import SwayAngle, sway_angle
from core.analysis.pendulum import inertia_from_mass
from core.analysis.recoil import RecoilPhase, find_recoil

MASS_RANGE_KG = (20.0, 250.0)


@dataclass(frozen=True)
class TrialResult:
    fit: FitResult
    sway: SwayAngle
    recoil: RecoilPhase
    freq: FrequencyCheck
    mass_kg: float
    k: float
    k_se: float
    k_over_mgh: float
    frames: int
    frames_missing: int
    t_s: np.ndarray = field(repr=False)
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        f = self.fit
        return {"k": self.k, "k_se": self.k_se, "k_s": f.k_s, "k_s_se": f.k_s_se, "b": f.b, "b_se": f.b_se,
                "h_m": self.sway.h_m, "sway_direction_xy": self.sway.direction.tolist(),
                "inertia_kgm2": f.inertia_kgm2, "mass_kg": self.mass_kg,
                "theta_f": f.theta_f, "zeta": f.zeta if np.isfinite(f.zeta) else None,
                "omega_n": f.omega_n if np.isfinite(f.omega_n) else None, "k_over_mgh": self.k_over_mgh,
                "k_freq": self.freq.k_freq, "k_freq_corrected": self.freq.k_freq_corrected,
                "k_freq_reason": self.freq.reason or None, "t_release_s": self.recoil.t_release_s,
                "t_recoil_s": self.recoil.t_start_s, "recoil_overshoot": self.recoil.overshoot,
                "frames": self.frames, "frames_missing": self.frames_missing, "method": f.method,
                "iterations": f.iterations, "converged": f.converged, "notes": list(f.notes), **self.extra}


def check_mass(mass_kg: float) -> float:
    lo, hi = MASS_RANGE_KG
    if not (np.isfinite(mass_kg) and lo <= mass_kg <= hi):
        raise InputError(f"mass {mass_kg} kg is outside {lo:g}-{hi:g} kg; enter the subject's mass in kg")
    return float(mass_kg)


def analyse_markers(t_s: np.ndarray, ankle_mm: np.ndarray, cog_mm: np.ndarray, *, mass_kg: float,
                    method: str = "best") -> TrialResult:
    """t_s: (N,) s; ankle_mm, cog_mm: (N, 3) world mm, NaN = not triangulated in that frame."""
    mass_kg = check_mass(mass_kg)
    sway = sway_angle(ankle_mm, cog_mm)
    recoil = find_recoil(t_s, sway.theta_rad)
    sl = slice(recoil.i_start, recoil.i_end)
    t_rec, th_rec = t_s[sl], sway.theta_rad[sl]
    inertia = inertia_from_mass(mass_kg, sway.h_m)
    fit = fit_record(t_rec, th_rec, inertia, method=method, measure="theta")
    stiff = total_stiffness(fit, mass_kg, sway.h_m)
    freq = frequency_check(t_rec, th_rec, mass_kg=mass_kg, h_m=sway.h_m, zeta=fit.zeta, inertia_kgm2=inertia,
                           model_theta=fit.theta_est, model_omega_n=fit.omega_n)
    missing = int(np.sum(~np.isfinite(sway.theta_rad)))
    return TrialResult(fit=fit, sway=sway, recoil=recoil, freq=freq, mass_kg=mass_kg, k=stiff.k,
                       k_se=stiff.k_se, k_over_mgh=stiff.k_over_mgh, frames=len(t_s), frames_missing=missing,
                       t_s=np.asarray(t_s, float))
