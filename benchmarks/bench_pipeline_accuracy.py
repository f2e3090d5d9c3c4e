"""End-to-end accuracy on the virtual lab: rig images -> calibration -> two MJPG videos -> k, k_s, b.

Trials over damping ratios and sway directions (deg in world XY; 135 and 315 are side-on to both cameras, 225
faces them, which both cameras see end-on), each with the COG marker hidden from camera 0 for 0.2 s.
Prints error % and error in reported SEs. Run: .venv/bin/python benchmarks/bench_pipeline_accuracy.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from core.sim.lab import Faults, Hidden, SubjectSpec, VirtualLab, VirtualLabCamera, record_trial
from core.geometry.rig_calibration import calibrate_from_images
from core.analysis.video_analysis import analyse_videos

CASES = [(0.3, 135), (0.4, 160), (0.5, 200), (0.4, 225), (0.3, 250), (0.5, 290), (0.4, 315),
         (1.2, 135), (1.2, 225), (1.5, 290)]


def main(seed: int = 3) -> None:
    rig = VirtualLab(scene="rig", seed=seed)
    views = []
    for k in range(2):
        with VirtualLabCamera(rig, k) as cam:
            views.append([cam.read().image for _ in range(4)])
    calib = calibrate_from_images(views, rig.rig)
    print(f"calibration from rendered rig images: LOO {calib.loo.mean:.2f} mm")
    print(f"{'zeta':>5s} {'sway':>5s} | {'k %':>7s} {'k_s %':>7s} {'b %':>7s} | {'k SE':>6s} {'k_s SE':>6s} "
          f"{'b SE':>6s} | missing  warning")
    for i, (zeta, sway) in enumerate(CASES):
        lab = VirtualLab(subject=SubjectSpec(zeta=zeta, sway_deg=sway, duration_s=15.0), seed=seed + 10 + i,
                         faults=Faults(hidden=(Hidden(0, "cog", 8.0, 8.2),)))
        with tempfile.TemporaryDirectory() as d:
            videos, truth = record_trial(lab, Path(d))
            a = analyse_videos(calib.calibration, videos, mass_kg=75.0, plots=False)
        if a.result is None:
            print(f"{zeta:5.1f} {sway:5.0f} | no estimate: {a.error}")
            continue
        est, tr = a.summary(), truth.truth
        pct = [100 * (est[n] / getattr(tr, n) - 1) for n in ("k", "k_s", "b")]
        se = [(est[n] - getattr(tr, n)) / est[n + "_se"] for n in ("k", "k_s", "b")]
        print(f"{zeta:5.1f} {sway:5.0f} | {pct[0]:7.2f} {pct[1]:7.2f} {pct[2]:7.2f} | {se[0]:6.1f} {se[1]:6.1f} "
              f"{se[2]:6.1f} | {est['frames_missing']:4d}     {'end-on' if est['warnings'] else ''}", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
