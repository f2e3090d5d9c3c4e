"""Analysing one trial: 3D markers -> theta -> recoil phase -> EKF fit -> FFT check -> result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.analysis.estimation import EkfCrossCheck, FitResult, data_tuned_ekf, fit_record, total_stiffness
from core.analysis.inference import log_interval
from core.errors import EstimationError
from core.analysis.frequency import FrequencyCheck, frequency_check
from core.sway.angle import SwayAngle, sway_angle
from core.analysis.pendulum import G_M_S2, damping_ratio, inertia_from_mass
from core.analysis.release import ReleaseEstimate, fit_from_release, max_reaction_nm, release_search_from
from core.analysis.recoil import RecoilPhase, find_recoil, recoil_from_first_sample
from core.analysis.residuals import residual_diagnostics
from core.analysis.terms import check_mass

# the result's JSON (result.json, --json, the study's stored summary): docs/result-schema.md
RESULT_SCHEMA = "anklecam-result/1"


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
        return {"schema": RESULT_SCHEMA,
                "estimator": {"best": "release model", "paper": "paper EKF"}.get(f.method, f.method),
                "k": self.k, "k_se": self.k_se, "k_s": f.k_s, "k_s_se": f.k_s_se, "b": f.b, "b_se": f.b_se,
                "h_m": self.sway.h_m, "sway_direction_xy": self.sway.direction.tolist(),
                "inertia_kgm2": f.inertia_kgm2, "mass_kg": self.mass_kg,
                "theta_f": f.theta_f, "zeta": f.zeta if np.isfinite(f.zeta) else None,
                "omega_n": f.omega_n if np.isfinite(f.omega_n) else None, "k_over_mgh": self.k_over_mgh,
                "k_freq": self.freq.k_freq, "k_freq_corrected": self.freq.k_freq_corrected,
                "k_freq_reason": self.freq.reason or None, "t_release_s": self.recoil.t_release_s,
                "t_recoil_s": self.recoil.t_start_s, "recoil_overshoot": self.recoil.overshoot,
                "frames": self.frames, "frames_missing": self.frames_missing, "method": f.method,
                "iterations": f.iterations, "converged": f.converged, "notes": list(f.notes), **self.extra}


def analyse_markers(t_s: np.ndarray, ankle_mm: np.ndarray, cog_mm: np.ndarray, *, mass_kg: float,
                    method: str = "best") -> TrialResult:
    """t_s: (N,) s; ankle_mm, cog_mm: (N, 3) world mm, NaN = not triangulated in that frame."""
    return analyse_angle(t_s, sway_angle(ankle_mm, cog_mm), mass_kg=mass_kg, method=method,
                         release_may_start_it=False)


def angle_only(theta_rad: np.ndarray, h_m: float) -> SwayAngle:
    """A sway angle record without its markers (an angle CSV): theta_rad (N,) rad, h_m the COG height in m;
    the plane of sway is unknown (NaN)."""
    theta = np.asarray(theta_rad, float)
    return SwayAngle(theta_rad=theta, h_m=float(h_m), direction=np.full(2, np.nan), out_of_plane_rad=np.zeros(len(theta)))


def analyse_angle(t_s: np.ndarray, sway: SwayAngle, *, mass_kg: float, method: str = "best",
                  inertia_kgm2: float | None = None, release_may_start_it: bool = True) -> TrialResult:
    """The one estimator of a trial, from its sway angle: t_s (N,) s; sway.theta_rad (N,) rad (NaN = not
    measured), from before the release (the hold) to the end. The release model's b and k_s are the reported
    estimate (method "best"); the paper's EKF runs over the recoil as a named cross-check (extra
    "ekf_cross_check"); method "paper" reports the paper's II.F itself."""
    mass_kg = check_mass(mass_kg)
    # an angle record cut at the release (no standing and hold before it) is a release at its first sample
    recoil = (recoil_from_first_sample(t_s, sway.theta_rad) if release_may_start_it else None) or \
        find_recoil(t_s, sway.theta_rad)
    sl = slice(recoil.i_start, recoil.i_end)
    t_rec, th_rec = t_s[sl], sway.theta_rad[sl]
    inertia = inertia_from_mass(mass_kg, sway.h_m) if inertia_kgm2 is None else float(inertia_kgm2)
    if method == "best":  # the release modelled: b and k_s from the release on (core.analysis.release)
        # the paper's EKF over the recoil, the named cross-check beside the reported estimate
        ekf = data_tuned_ekf(t_rec, th_rec, inertia)
        # from a little before the release the velocity shows: the fit places the release itself
        i_from = int(np.searchsorted(t_s, release_search_from(recoil.t_release_s)))
        release = fit_from_release(t_s[i_from:recoil.i_end], sway.theta_rad[i_from:recoil.i_end], inertia,
                                   t_release_s=recoil.t_release_s, max_reaction_nm=max_reaction_nm(mass_kg))
        # a release the fit put at the first sample it may (the search's edge) wants to be earlier, and a fit that
        # did not converge may have been looking in the wrong place: the velocity can stand out of the noise 0.4 s
        # after a slow release. Then fitted again, searched back to where the velocity last rose from rest (in the
        # free model: fit_from_release); a trial whose release is found inside the search is not touched
        reach_back = release_search_from(recoil.t_release_s, recoil.t_at_rest_s)
        first = release.t_s[np.isfinite(sway.theta_rad[i_from:recoil.i_end])][0]
        at_edge = release.t_release_s <= first + 0.5 * float(np.median(np.diff(t_s)))
        if reach_back < t_s[i_from] and (at_edge or not all(release.fits[m].converged for m in release.used)):
            i_from = int(np.searchsorted(t_s, reach_back))
            release = fit_from_release(t_s[i_from:recoil.i_end], sway.theta_rad[i_from:recoil.i_end], inertia,
                                       t_release_s=recoil.t_release_s, max_reaction_nm=max_reaction_nm(mass_kg),
                                       search_from_s=reach_back)
        # "converged" means the reported numbers did: every model they come from (fit_from_release leaves out
        # an unconverged one unless it is the preferred one), else none is reported
        unconverged = [m for m in release.used if not release.fits[m].converged]
        if unconverged:
            raise EstimationError(f"the fit of the {unconverged[0]} release model did not converge, so it "
                                  "gives no estimate; look at the theta plot (a clean release, a still hold?) and "
                                  "record the trial again")
        missing_rec = int(np.sum(~np.isfinite(th_rec)))
        fit = release_fit_result(release, ekf, missing_note=(
            f"{missing_rec} of {len(th_rec)} theta samples are missing (NaN); the estimate rests on the other "
            "samples") if missing_rec else "")
        model_on_recoil = release.theta_model[recoil.i_start - i_from:]
        mgh = mass_kg * G_M_S2 * sway.h_m
        extra = {"ekf_cross_check": ekf.as_dict(), **release.as_dict(),
                 "k_ci95": [v + mgh for v in release.ci95["k_s"]],
                 "release_fit_from_s": float(t_s[i_from]),
                 "poorly_determined_advice": poorly_determined_advice(release) if release.poorly_determined else None,
                 # the EKF's final estimate over the recoil window, with the filter's own SDs
                 "recoil_window_fit": {"b": ekf.b, "b_se": ekf.b_sd, "k_s": ekf.k_s, "k_s_se": ekf.k_s_sd,
                                       "t_start_s": recoil.t_start_s}}
    else:  # the paper's II.F itself
        fit = fit_record(t_rec, th_rec, inertia, method=method, measure="theta")
        extra = {"ekf_cross_check": fit.ekf_cross_check()}
        model_on_recoil = fit.theta_est
    stiff = total_stiffness(fit, mass_kg, sway.h_m)
    freq = frequency_check(t_rec, th_rec, mass_kg=mass_kg, h_m=sway.h_m, zeta=fit.zeta, inertia_kgm2=inertia,
                           model_theta=model_on_recoil, model_omega_n=fit.omega_n)
    missing = int(np.sum(~np.isfinite(sway.theta_rad)))
    extra.update(release_amplitude(t_s, sway.theta_rad, recoil, fit.theta_f))
    fitted = np.minimum(np.searchsorted(t_s, fit.t_s), len(t_s) - 1)  # the fit's samples are the trial's
    extra.update(residual_diagnostics(fit.t_s, sway.theta_rad[fitted], fit.theta_est))
    return TrialResult(fit=fit, sway=sway, recoil=recoil, freq=freq, mass_kg=mass_kg, k=stiff.k,
                       k_se=stiff.k_se, k_over_mgh=stiff.k_over_mgh, frames=len(t_s), frames_missing=missing,
                       t_s=np.asarray(t_s, float), extra=extra)


@dataclass(frozen=True)
class RecordFit:
    """An angle record fitted as `anklecam fit` reports it. estimator: 'release model' (the one estimator of a
    trial, analyse_angle), 'paper EKF' (II.F) or 'free-recoil output-error' (no mass: no reaction bound, so not
    the release model); fit: the FitResult the figures come from; summary: the result's JSON (for the release
    model TrialResult.as_dict(); else the fit's, with its 95 % intervals, and k and the FFT cross-check when the
    mass is known); mass_known: whether k and the cross-checks are in it; notes: how it was fitted (the
    summary's "notes" too)."""

    estimator: str
    fit: FitResult
    summary: dict
    mass_known: bool
    notes: tuple[str, ...]


def fit_angle_record(t_s: np.ndarray, y: np.ndarray, *, measure: str, method: str = "best",
                     mass_kg: float | None = None, h_m: float | None = None,
                     inertia_kgm2: float | None = None) -> RecordFit:
    """t_s: (N,) s; y: (N,) theta or (N, 2) [theta, omega] in rad and rad/s (NaN = missing); measure: 'theta'
    or 'theta+omega' (what y holds and the paper's EKF measures). With mass_kg and h_m (m) and method 'best':
    the release model (the record may start at the release or hold it first); else the paper's II.F (method
    'paper') or, with only inertia_kgm2 (kg m^2), the free-recoil output-error fit from the first sample."""
    y = np.asarray(y, float)
    theta = y if y.ndim == 1 else y[:, 0]
    if method == "best" and mass_kg is not None:
        result = analyse_angle(t_s, angle_only(theta, h_m), mass_kg=mass_kg, method="best",
                               inertia_kgm2=inertia_kgm2)
        summary = result.as_dict()
        summary["estimator"] = "release model"
        if measure == "theta+omega":
            summary["notes"] = list(summary["notes"]) + [
                "the release model fits theta; the record's omega_rad_s was not used (--method paper uses it)"]
        return RecordFit("release model", result.fit, summary, True, tuple(summary["notes"]))
    inertia = inertia_kgm2 if inertia_kgm2 is not None else inertia_from_mass(mass_kg, h_m)
    fit = fit_record(t_s, y, inertia, method=method, measure=measure)
    summary = fit.as_dict()
    summary.update({"b_ci95": list(log_interval(fit.b, fit.b_se)),
                    "k_s_ci95": list(log_interval(fit.k_s, fit.k_s_se)),
                    "estimator": "paper EKF" if method == "paper" else "free-recoil output-error"})
    if mass_kg is not None:  # the paper's method with the subject's mass: k and the FFT cross-check
        stiff = total_stiffness(fit, mass_kg, h_m)
        fc = frequency_check(t_s, theta, mass_kg=mass_kg, h_m=h_m, zeta=fit.zeta, inertia_kgm2=inertia,
                             model_theta=fit.theta_est, model_omega_n=fit.omega_n)
        summary.update({"k": stiff.k, "k_se": stiff.k_se, "k_ci95": [v + stiff.mgh for v in summary["k_s_ci95"]],
                        "k_over_mgh": stiff.k_over_mgh, "h_m": h_m, "k_freq": fc.k_freq,
                        "k_freq_corrected": fc.k_freq_corrected, "freq_peak_hz": fc.peak_hz,
                        "k_freq_reason": fc.reason or None})
    return RecordFit(summary["estimator"], fit, summary, mass_kg is not None, tuple(fit.notes))


def release_fit_result(release: ReleaseEstimate, ekf: EkfCrossCheck, *, missing_note: str = "") -> FitResult:
    """The reported fit, from the release models alone: b, k_s, theta_f, their SEs and the model's angle over
    the fitted samples; the EKF's passes and track (over the recoil) ride along for its convergence plot and the
    cross-check, under their own names (iterations, pass_history, ekf_track)."""
    good = np.isfinite(release.theta_model)
    t, theta = release.t_s[good], release.theta_model[good]
    chosen = release.chosen
    used = [m.replace("reaction_freed", "freed-fade reaction") for m in release.used]
    notes = [note for note in (missing_note,) if note] + list(ekf.notes) + [
        f"b and k_s from the release on, {chosen.model.replace('reaction_freed', 'freed-fade reaction')} model "
        f"(Akaike weight {release.weights[chosen.model]:.2f}); "
        f"estimates and intervals over the {', '.join(used[:-1])}{' and ' if len(used) > 1 else ''}{used[-1]} "
        f"model{'s' if len(used) > 1 else ''}; "
        "SEs model-averaged, widened for correlated residuals"]
    return FitResult(method="best", measure="theta", inertia_kgm2=release.inertia_kgm2, b=release.b,
                     b_se=release.se["b"], k_s=release.k_s, k_s_se=release.se["k_s"], theta_f=release.theta_f,
                     theta_f_se=release.se["theta_f"], iterations=ekf.iterations,
                     converged=all(release.fits[m].converged for m in release.used), t_s=t, theta_est=theta,
                     omega_est=np.gradient(theta, t), pass_history=ekf.pass_history, notes=tuple(notes),
                     ekf_track=ekf.track)


def poorly_determined_advice(release: ReleaseEstimate) -> str:
    """Why a trial's b or k_s is poorly determined, and what helps."""
    what = " and ".join(release.poorly_determined)
    zeta = damping_ratio(release.b, release.k_s, release.inertia_kgm2)
    if np.isfinite(zeta) and zeta >= 0.9:
        reason = (f"over-damped (zeta {zeta:.2f}): the motion after the release dies out without a swing back, so "
                  "little of it tells damping from stiffness")
    else:
        reason = "the motion after the release is small or short against the noise"
    if release.ambiguity:  # the readings the data allow, then what made the record say so little
        said = "; ".join(r for r in (release.ambiguity, release.reaction_at_limit) if r)
        return (f"poorly determined ({what}): {said}; {reason}. A larger push, the subject relaxed into "
                "the hold and not pushing back after the release, and recording until the subject has settled help")
    if release.reaction_at_limit:  # the subject's own torque, not the record's size, is what the fit could not read
        return (f"poorly determined ({what}): {release.reaction_at_limit}. The subject relaxed into the hold and "
                "neither pushing nor pulling after the release, and recording until the subject has settled help")
    return (f"poorly determined: the 95 % interval of {what} is wider than ±25 % of the value; {reason}. A "
            "larger push, a longer hold (the subject relaxed into it) and recording until the subject has settled "
            "help")


def release_amplitude(t_s, theta, recoil: RecoilPhase, theta_f: float) -> dict:
    """The release's size (deg from the final equilibrium) and the peak forward velocity after it (deg/s):
    stiffness depends on sway amplitude, so a result is read with them."""
    theta = np.asarray(theta, float)
    i = recoil.i_release
    held = theta[max(0, i - 3):i + 1]
    held = held[np.isfinite(held)]
    after = slice(i, recoil.i_end)
    tt, th = np.asarray(t_s, float)[after], theta[after]
    ok = np.isfinite(th)
    velocity = np.gradient(th[ok], tt[ok]) if ok.sum() > 2 else np.array([np.nan])
    return {"release_amplitude_deg": float(np.degrees(abs(np.mean(held) - theta_f))) if held.size else None,
            "peak_velocity_deg_s": float(np.degrees(np.nanmax(np.abs(velocity))))}
