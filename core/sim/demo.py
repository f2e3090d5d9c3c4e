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


# ---- a simulated study over two days, through the app's own trial flow ------------------------------------------
# id, mass kg, height m, COG height above the ankles m, k N m/rad, zeta
DEMO_SUBJECTS = (("V01", 72.0, 1.74, 0.98, 980.0, 0.35), ("V02", 84.0, 1.81, 1.04, 1180.0, 0.45))
WRITER_ROOM = 10  # frames fed to a recording while its writer's queue has fewer than its capacity minus this


def record_service_trial(service, lab: VirtualLab, duration_s: float):
    """One trial of the lab's subject through the app's TrialService, as the capture threads and the GUI thread
    drive it: armed by the caller, both cameras' frames fed in capture order to the recording's sinks and the
    live processing for duration_s, stopped, analysed and filed, accepted when it has an estimate. Returns the
    filed trial (core.study.records.FiledTrial)."""
    from core.sim.lab import CLOCK_BASE_S
    from core.study.session import State

    service.auto_stop, service.max_record_s = False, None  # the whole trial, as long as asked
    lab.start_trial(0.0)  # the offline cameras expose from scene time 0
    sinks = service.start_recording([(lab.cameras[k].image_size, lab.timing[k].fps) for k in range(2)],
                                    start_s=CLOCK_BASE_S)
    cams = [VirtualLabCamera(lab, k, duration_s=duration_s) for k in range(2)]
    for cam in cams:
        cam.open()
    try:
        pending = [cam.read() for cam in cams]
        while any(f is not None for f in pending):
            slot = min((k for k in range(2) if pending[k] is not None), key=lambda k: pending[k].t_capture_s)
            frame = pending[slot]
            while sinks[slot].queue.qsize() > sinks[slot].queue.maxsize - WRITER_ROOM:
                time.sleep(0.005)  # a real writer keeps up with 30 frames a second; offline frames come faster
            fix = service.live.detect(slot, frame.image)
            sinks[slot].put(frame, fix)
            service.add_fix(slot, fix, frame.t_capture_s)
            pending[slot] = cams[slot].read()
    finally:
        for cam in cams:
            cam.close()
    request = service.stop_recording()
    trial = service.analysis_finished(request, request.run(plots=False))
    if service.state == State.DONE:
        service.review(True, "simulated")
    return service.study.trial(trial.id)


def run_demo_study(folder: str | Path, *, days: int = 2, trials_per_day: int = 2, duration_s: float = 11.0,
                   fps: float = 15.0, seed: int = 1, subjects=DEMO_SUBJECTS) -> dict:
    """A SIMULATED study in `folder`: each of `subjects` (a person-like virtual subject: core.sim.lab's
    PERSON_LIKE) measured on `days` days (`VirtualLab.next_day`, the trials stamped a day apart), trials_per_day
    trials a day, each recorded, analysed, filed and accepted through the app's own TrialService; then the
    study's report figures from those data: per subject n, mean, SD, CV and the pooled estimate, and the study's
    test-retest reliability (core.study.report.subject_report). Returns {"subjects": {id: summary}, "retest",
    "retest_note", "trials", "folder"}."""
    from dataclasses import replace as _replace

    from core.geometry.calibration_io import Calibration
    from core.sim.lab import DEFAULT_TIMING, PERSON_LIKE
    from core.study.report import subject_report
    from core.study.store import Study
    from core.study.trials import TrialService

    timing = tuple(_replace(t, fps=fps) for t in DEFAULT_TIMING)
    study = Study(folder)
    try:
        service = TrialService(study, simulated=True)
        filed = []
        for n, (subject_id, mass_kg, height_m, h_m, k, zeta) in enumerate(subjects):
            spec = SubjectSpec(mass_kg=mass_kg, h_m=h_m, k=k, zeta=zeta, duration_s=duration_s)
            lab = VirtualLab(subject=spec, seed=seed + n, variation=PERSON_LIKE, timing=timing)
            if service.calibration is None:
                service.set_calibration(Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras],
                                                    source="anklecam demo study (SIMULATED virtual lab)"))
            if subject_id not in {s.id for s in study.subjects()}:
                study.add_subject(subject_id, mass_kg, height_m, notes="SIMULATED virtual subject")
            for day in range(days):
                if day:
                    lab.next_day()
                service.simulated_days_later = day
                for _ in range(trials_per_day):
                    service.arm(subject_id)
                    filed.append(record_service_trial(service, lab, duration_s).row_json())
        summaries = {s.id: subject_report(study, s.id)[1].as_dict() for s in study.subjects()}
        first = next(iter(summaries.values()))
        return {"subjects": summaries, "retest": first["retest"], "retest_note": first["retest_note"],
                "trials": filed, "folder": str(study.folder)}
    finally:
        study.close()


def demo_study_text(report: dict) -> str:
    """run_demo_study's figures in words: per subject the trials, k's mean, SD and CV and the pooled k_s and b;
    the study's test-retest of k."""
    from core.study.formatting import show_spread

    lines = [f"AnkleCam demo study on the SIMULATED virtual lab, in {report['folder']}"]
    for subject, s in report["subjects"].items():
        k, pooled = s["k"], s.get("pooled")
        spread = (f"k {show_spread(k['mean'], k['sd'], k['cv_percent']).text()} N m/rad" if k["mean"] is not None
                  else "no k")
        pooled_text = (f"pooled k_s {pooled['k_s']:.0f}, b {pooled['b']:.0f}" if pooled else
                       f"no pooled estimate ({s.get('pooled_note')})")
        lines.append(f"{subject}: {s['accepted']} of {s['trials']} trials accepted on {len(s['dates'])} days; "
                     f"{spread}; {pooled_text}")
    r = (report.get("retest") or {}).get("k")
    lines.append(f"test-retest of k: ICC(3,1) {r['icc']:.2f} ({r['icc_ci95'][0]:.2f} to {r['icc_ci95'][1]:.2f}), SEM "
                 f"{r['sem']:.1f}, MDC95 {r['mdc95']:.1f} N m/rad over {r['n_subjects']} subjects" if r else
                 f"test-retest: {report.get('retest_note') or 'none'}")
    return "\n".join(lines)
