"""`anklecam demo`: the whole pipeline headless on the SIMULATED virtual lab, with true against estimated
values. Rendered pixels all the way: the rig is rendered and calibrated from its images, a hold-and-release
trial is recorded to two MJPG videos with timestamps, and the videos are analysed exactly as real ones.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from core.geometry import calibration_io
from core.errors import InputError
from core.files import ensure_dir
from core.jsonutil import jsonable
from core.sim.lab import SIDE_ON_DEG, Faults, Hidden, SubjectSpec, VirtualLab, VirtualLabCamera, record_trial
from core.geometry.rig_calibration import calibrate_from_images
from core.analysis.video_analysis import analyse_videos

DEMO_SWAY_DEG = SIDE_ON_DEG


def run_demo(out_dir: str | Path, *, seed: int = 1, mass_kg: float = 75.0, h_m: float = 1.0, k: float = 1000.0,
             zeta: float = 0.4, sway_deg: float = DEMO_SWAY_DEG, duration_s: float = 15.0,
             rig_frames: int = 4) -> dict:
    out = ensure_dir(out_dir)
    timings = {}
    t0 = time.perf_counter()
    rig_lab = VirtualLab(scene="rig", seed=seed)
    views = []
    for c in range(len(rig_lab.cameras)):
        with VirtualLabCamera(rig_lab, c) as cam:
            views.append([cam.read().image for _ in range(rig_frames)])
    timings["render_rig_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    calib = calibrate_from_images(views, rig_lab.rig, source="anklecam demo (SIMULATED virtual lab)")
    calibration_io.save_calibration(calib.calibration, out / "calibration.json")
    timings["calibrate_s"] = time.perf_counter() - t0

    spec = SubjectSpec(mass_kg=mass_kg, h_m=h_m, k=k, zeta=zeta, sway_deg=sway_deg, duration_s=duration_s)
    faults = Faults(hidden=(Hidden(camera=0, marker="cog", t0_s=8.0, t1_s=8.15),))  # a hand passes in front
    lab = VirtualLab(subject=spec, faults=faults, seed=seed)
    t0 = time.perf_counter()
    videos, truth = record_trial(lab, out)
    timings["record_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    analysis = analyse_videos(calib.calibration, videos, mass_kg=mass_kg, out_dir=out)
    timings["analyse_s"] = time.perf_counter() - t0
    if analysis.result is None:
        raise InputError(f"the demo trial could not be analysed: {analysis.error}")
    est = analysis.summary()
    tr = truth.truth
    report = {"truth": truth.as_dict(), "estimate": est,
              "calibration": {"loo_mean_mm": calib.loo.mean, "loo_sd_mm": calib.loo.sd, "loo_max_mm": calib.loo.max,
                              "rms_px": calib.calibration.rms_px,
                              "boards_found": [len(d.boards_found) for d in calib.detections]},
              "errors_percent": {"k": 100 * (est["k"] - tr.k) / tr.k, "k_s": 100 * (est["k_s"] - tr.k_s) / tr.k_s,
                                 "b": 100 * (est["b"] - tr.b) / tr.b},
              "errors_in_se": {"k": (est["k"] - tr.k) / est["k_se"], "k_s": (est["k_s"] - tr.k_s) / est["k_s_se"],
                               "b": (est["b"] - tr.b) / est["b_se"]},
              "videos": [str(v) for v in videos], "files": analysis.files, "timings_s": timings,
              "simulated": True, "out": str(out)}
    (out / "demo.json").write_text(json.dumps(jsonable(report), indent=2), encoding="utf-8")
    return report


def demo_text(report: dict) -> str:
    tr, est, cal = report["truth"], report["estimate"], report["calibration"]
    lines = ["AnkleCam demo on the SIMULATED virtual lab (rendered frames, two MJPG videos)",
             f"calibration from rig images: {cal['boards_found'][0]} + {cal['boards_found'][1]} boards, RMS "
             f"{cal['rms_px'][0]:.3f} / {cal['rms_px'][1]:.3f} px, leave-one-out 3D error {cal['loo_mean_mm']:.2f} "
             f"+- {cal['loo_sd_mm']:.2f} mm (max {cal['loo_max_mm']:.2f})",
             f"{'':8s}{'true':>10s}{'estimated':>12s}{'SE':>8s}{'error':>9s}"]
    for key, se in (("k", "k_se"), ("k_s", "k_s_se"), ("b", "b_se")):
        lines.append(f"{key:8s}{tr[key]:10.1f}{est[key]:12.1f}{est[se]:8.1f}{report['errors_percent'][key]:8.2f}%")
    lines.append(f"{'h_m':8s}{tr['h_m']:10.3f}{est['h_m']:12.3f}")
    lines.append(f"{'zeta':8s}{tr['zeta']:10.3f}{(est['zeta'] or float('nan')):12.3f}")
    kf = est["k_freq"]
    lines.append(f"k_freq {kf:.1f} (corrected {est['k_freq_corrected']:.1f})" if kf is not None and np.isfinite(kf)
                 else f"k_freq: none ({est['k_freq_reason']})")
    sync = est["sync"]
    lines.append(f"frames {est['frames']} ({est['frames_missing']} without both markers in 3D); camera drops "
                 f"{sync['cameras'][0]['drops']} / {sync['cameras'][1]['drops']}, median skew "
                 f"{1000 * (sync['skew_median_s'] or 0):.1f} ms")
    lines.append(f"recoil from t = {est['t_recoil_s']:.2f} s (true {tr['t_recoil_s']:.2f} s); files in {report['out']}")
    return "\n".join(lines)
