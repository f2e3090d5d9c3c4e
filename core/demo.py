"""`anklecam demo`: the whole pipeline headless on the virtual lab, with true against estimated values.

This version works at the level of image points: the virtual cameras project the rig's corners and the
markers' centres (with pixel noise and missing frames); calibration, triangulation, theta, recoil and the
fit then run exactly as on real data. (Rendering full 640x480 frames and detecting the markers in them is
the images-to-stiffness work.)
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from core import calibration_io, dlt
from core.errors import InputError
from core.jsonutil import jsonable
from core.pendulum import damping_for_ratio, simulate_hold_release
from core.rig import load_rig
from core.trial import analyse_markers
from core.virtual_lab import paper_cameras

ANKLE_MM = np.array([60.0, 60.0, 80.0])


def subject_markers(theta: np.ndarray, h_m: float, sway_deg: float, ankle_mm=ANKLE_MM):
    """Ankle and COG marker centres (N, 3) mm for sway angle theta (N,) in the vertical plane at sway_deg."""
    d = np.radians(sway_deg)
    u = np.array([np.cos(d), np.sin(d)])
    ankle = np.tile(np.asarray(ankle_mm, float), (len(theta), 1))
    r = 1000.0 * h_m
    cog = ankle + np.column_stack([r * np.sin(theta) * u[0], r * np.sin(theta) * u[1], r * np.cos(theta)])
    return ankle, cog


def run_demo(out_dir: str | Path, *, seed: int = 1, mass_kg: float = 75.0, h_m: float = 1.0, k: float = 1000.0,
             zeta: float = 0.4, sway_deg: float = 30.0, rate_hz: float = 30.0, duration_s: float = 25.0,
             pixel_noise: float = 0.15) -> dict:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder {out}: {exc.strerror or exc}") from exc
    rng = np.random.default_rng(seed)
    cams = paper_cameras()
    rig = load_rig()
    X, ids = rig.corners()
    obs = [c.project(X) + rng.normal(0, 0.1, (len(X), 2)) for c in cams]
    fits = [dlt.fit_dlt(X, o, ids=ids, image_size=c.image_size) for c, o in zip(cams, obs)]
    loo = dlt.leave_one_out([X, X], obs, [ids, ids])
    cal = calibration_io.Calibration(cameras=[f.camera for f in fits], rms_px=[f.rms_px for f in fits],
                                     n_points=[len(X)] * 2, loo=loo.as_dict(), rig=rig.as_dict(),
                                     source="anklecam demo (virtual lab)")
    calibration_io.save_calibration(cal, out / "calibration.json")

    b = damping_for_ratio(zeta, k, mass_kg, h_m)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    states, truth = simulate_hold_release(t, mass_kg=mass_kg, h_m=h_m, k=k, b=b)
    ankle, cog = subject_markers(states[:, 0], h_m, sway_deg)
    pts2d = np.stack([np.stack([c.project(ankle), c.project(cog)], axis=1) for c in cams])  # (C, N, 2, 2)
    pts2d = pts2d + rng.normal(0, pixel_noise, pts2d.shape)
    hidden = rng.choice(len(t), size=max(1, len(t) // 100), replace=False)
    pts2d[0, hidden, 1] = np.nan  # the COG marker hidden from camera 0 in a few frames
    tri_a = dlt.triangulate(cal.cameras, pts2d[:, :, 0])
    tri_c = dlt.triangulate(cal.cameras, pts2d[:, :, 1])
    result = analyse_markers(t, tri_a.points_3d, tri_c.points_3d, mass_kg=mass_kg)

    with open(out / "frames.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "cam0_ankle_x", "cam0_ankle_y", "cam0_cog_x", "cam0_cog_y", "cam1_ankle_x",
                    "cam1_ankle_y", "cam1_cog_x", "cam1_cog_y", "ankle_X", "ankle_Y", "ankle_Z", "cog_X", "cog_Y",
                    "cog_Z", "theta_rad", "in_recoil"])
        for i in range(len(t)):
            row = [t[i], *pts2d[0, i].ravel(), *pts2d[1, i].ravel(), *tri_a.points_3d[i], *tri_c.points_3d[i],
                   result.sway.theta_rad[i], int(result.recoil.i_start <= i < result.recoil.i_end)]
            w.writerow(["" if not np.isfinite(v) else f"{v:.6g}" for v in row])
    report = {"truth": truth.as_dict(), "estimate": result.as_dict(),
              "calibration": {"loo_mean_mm": loo.mean, "loo_sd_mm": loo.sd, "loo_max_mm": loo.max,
                              "rms_px": [f.rms_px for f in fits]},
              "errors_percent": {"k": 100 * (result.k - truth.k) / truth.k,
                                 "k_s": 100 * (result.fit.k_s - truth.k_s) / truth.k_s,
                                 "b": 100 * (result.fit.b - truth.b) / truth.b},
              "simulated": True, "out": str(out)}
    (out / "result.json").write_text(json.dumps(jsonable(report), indent=2), encoding="utf-8")
    return report


def demo_text(report: dict) -> str:
    tr, est, cal = report["truth"], report["estimate"], report["calibration"]
    lines = ["AnkleCam demo on the SIMULATED virtual lab",
             f"calibration: RMS {cal['rms_px'][0]:.3f} / {cal['rms_px'][1]:.3f} px, leave-one-out 3D error "
             f"{cal['loo_mean_mm']:.2f} +- {cal['loo_sd_mm']:.2f} mm (max {cal['loo_max_mm']:.2f})",
             f"{'':8s}{'true':>10s}{'estimated':>12s}{'SE':>8s}"]
    for key, se in (("k", "k_se"), ("k_s", "k_s_se"), ("b", "b_se")):
        lines.append(f"{key:8s}{tr[key]:10.1f}{est[key]:12.1f}{est[se]:8.1f}")
    lines.append(f"{'h_m':8s}{tr['h_m']:10.3f}{est['h_m']:12.3f}")
    lines.append(f"{'zeta':8s}{tr['zeta']:10.3f}{(est['zeta'] or float('nan')):12.3f}")
    kf = est["k_freq"]
    lines.append(f"k_freq {kf:.1f} (corrected {est['k_freq_corrected']:.1f})" if np.isfinite(kf) else
                 f"k_freq: none ({est['k_freq_reason']})")
    lines.append(f"recoil from t = {est['t_recoil_s']:.2f} s (true {tr['t_recoil_s']:.2f} s); files in "
                 f"{report['out']}")
    return "\n".join(lines)
