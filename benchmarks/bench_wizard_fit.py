"""The calibration wizard's fit (issue 11: at most 8 s on this 2-core machine), stage by stage, on the virtual
lab's rendered rig (4 still frames per camera, as the wizard averages): finding and naming the boards of each
camera (the cameras side by side), then the leave-one-out check. The stages are timed by the progress the fit
reports, as the wizard shows it; the total is given beside the time of one numpy matrix product loop from the
same run (a loaded machine slows both). --distortion: a wide-angle lens (k1 -0.25, k2 0.08) fitted with its
distortion, whose leave-one-out check refits DLT, k1 and k2 without each corner.

    .venv/bin/python benchmarks/bench_wizard_fit.py [--runs 3] [--distortion]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.geometry.rig_calibration import calibrate_from_images  # noqa: E402
from core.sim.lab import VirtualLab, VirtualLabCamera  # noqa: E402
from core.sim.virtual_lab import paper_cameras  # noqa: E402

TARGET_S = 8.0


def reference_s() -> float:
    a = np.random.default_rng(0).normal(size=(300, 300))
    t0 = time.perf_counter()
    for _ in range(50):
        a = a @ a / 300.0
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--distortion", action="store_true")
    args = parser.parse_args()
    wide_angle = {"cameras": paper_cameras(k1=-0.25, k2=0.08)} if args.distortion else {}
    lab = VirtualLab(scene="rig", seed=3, **wide_angle)
    views = []
    for k in range(2):
        with VirtualLabCamera(lab, k) as cam:
            views.append([cam.read().image for _ in range(4)])
    totals, stage_times = [], {}
    for _ in range(args.runs):
        marks = []
        t0 = time.perf_counter()
        calibrate_from_images(views, lab.rig, distortion=args.distortion,
                              progress=lambda text: marks.append((time.perf_counter(), text)))
        end = time.perf_counter()
        totals.append(end - t0)
        # the cameras' boards are found side by side, so that stage runs from the start to the check
        t_loo = next(t for t, text in marks if "leave-one-out" in text)
        stage_times.setdefault("boards of both cameras, side by side", []).append(t_loo - t0)
        stage_times.setdefault("leave-one-out check", []).append(end - t_loo)
    print(f"wizard fit{' with lens distortion' if args.distortion else ''}: median {statistics.median(totals):.1f} s "
          f"over {args.runs} runs (target {TARGET_S:g} s); "
          f"reference numpy loop {reference_s():.2f} s")
    for text, times in stage_times.items():
        print(f"  {text}: {statistics.median(times):.1f} s")


if __name__ == "__main__":
    main()
