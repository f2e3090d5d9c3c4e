"""An error tied to the angle itself (issue 37, the pixels' coverage): MJPG moves a marker's centroid by a function
of its place on the 8x8 / 16x16 block grid, which in a sway is a function of theta, so the error comes back
whenever the swing does. The release fit allows for it (core.analysis.release.ThetaDistortion) in its profiles
when the residuals show it, which only widens an interval; a record with white error does not switch it on."""

from dataclasses import replace

import numpy as np

from core.analysis.release import RELEASE_SEARCH_S, distortion_basis, fit_from_release, max_reaction_nm, \
    profile_interval
from core.analysis.video_analysis import analyse_tracks, track_frames

from independent_scenes import draw_scene, pixel_record


def _inside(interval, value) -> bool:
    return interval[0] <= value <= interval[1]


def test_a_rendered_mjpg_trial_called_well_determined_holds_the_truth():
    """Scene 100021 of the pixel benchmark (zeta 0.57, a ramp push; blur, noise and MJPG):
    the code before called it well determined with k_s 319 (312-326) N m/rad and b 150 (145-158) N m s/rad for a
    true 328 and 159, both missed. With the angle's distortion allowed for, both intervals (and k's) hold the
    truth and the trial is still well determined; the point estimates are the fit's own (not moved by it)."""
    scene = draw_scene(100021)
    cal, streams, mass, truth = pixel_record(scene)
    analysis = analyse_tracks(cal, [track_frames(f, k) for k, f in enumerate(streams)], mass_kg=mass)
    d = analysis.result.as_dict()
    for name in ("k", "k_s", "b"):
        assert _inside(d[f"{name}_ci95"], truth[name]), (name, d[f"{name}_ci95"], truth[name])
    assert d["theta_distortion"] is not None and 0 < d["theta_distortion"]["tau_mrad"] <= 1.0
    assert not d["poorly_determined"], d["poorly_determined"]
    assert abs(d["k_s"] - 319) < 3 and abs(d["b"] - 150) < 3, (d["k_s"], d["b"])

    # the distortion only widens: each used model's interval without it lies inside the reported one
    res = analysis.result
    t, theta = analysis.t_s, res.sway.theta_rad
    i_from = int(np.searchsorted(t, res.recoil.t_release_s - RELEASE_SEARCH_S))
    est = fit_from_release(t[i_from:res.recoil.i_end], theta[i_from:res.recoil.i_end], res.fit.inertia_kgm2,
                           t_release_s=res.recoil.t_release_s, max_reaction_nm=max_reaction_nm(mass))
    good = np.isfinite(est.t_s) & np.isfinite(theta[i_from:res.recoil.i_end])
    tt, th = est.t_s[good] - res.recoil.t_release_s, theta[i_from:res.recoil.i_end][good]
    window = (max(-RELEASE_SEARCH_S, float(tt[0])), min(RELEASE_SEARCH_S, float(tt[-1]) - 1.0))
    for m in est.used:
        fit = est.fits[m]
        assert fit.distortion is not None
        for name in ("b", "k_s"):
            lo, hi = profile_interval(tt, th, est.inertia_kgm2, replace(fit, distortion=None), name,
                                      release_range_s=window)
            assert est.ci95[name][0] <= lo * (1 + 1e-9) and hi * (1 - 1e-9) <= est.ci95[name][1], \
                (m, name, (lo, hi), est.ci95[name])


def test_a_record_with_white_error_leaves_the_distortion_off():
    """A free recoil (zeta 0.4) with 0.4 mrad of white error and no other: the restricted likelihood ratio stays
    under its 1 % point, so the fit is the white one's."""
    from core.analysis.pendulum import free_response

    rng = np.random.default_rng(37)
    inertia, k_s, b = 70.0, 300.0, 0.8 * np.sqrt(70.0 * 300.0)
    t = np.arange(-0.3, 6.0, 1 / 30) + rng.normal(0, 0.002, 189)
    since = np.maximum(t, 0.0)
    theta, _ = free_response(since, -0.06, 0.0, b, k_s, inertia, 0.01)
    theta = theta + rng.normal(0, 4e-4, t.size)
    est = fit_from_release(t, theta, inertia, t_release_s=0.0, max_reaction_nm=max_reaction_nm(70.0))
    assert est.distortion is None
    assert all(f.distortion is None for f in est.fits.values())
    assert _inside(est.ci95["k_s"], k_s) and _inside(est.ci95["b"], b)


def test_the_distortion_basis_leaves_out_the_smooth_part():
    """Over 4 degrees at 0.5-degree knots: 11 cubic B-splines less the polynomials to degree 5, each column
    orthogonal to them, 7 directions left (the cubics are the splines' own); over 0.4 degrees nothing is left."""
    theta = np.radians(np.linspace(-3.0, 1.0, 200))
    columns = distortion_basis(theta)
    assert columns.shape == (11, 200)
    x = (theta - theta.mean()) / np.ptp(theta)
    for j in range(6):
        assert np.allclose(columns @ x ** j, 0.0, atol=1e-9)
    assert np.linalg.matrix_rank(columns, tol=1e-9) == 11 - 4
    assert distortion_basis(np.radians(np.linspace(0.0, 0.4, 50))).shape == (0, 50)
