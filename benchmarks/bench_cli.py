"""The command line as a user meets it: whole processes, start-up included (issue 12's targets: `anklecam --help`
<= 0.25 s; `anklecam fit` on a 30 s record <= 0.5 s; `anklecam analyze` of a 24 s two-camera trial >= 400 frame
pairs per second).

Absolute times on a shared VM drift by tens of percent between minutes, so each figure is printed beside
`python -c pass` and `python -c "import numpy"` measured in the same run, interleaved; the ratios are what
compares across machines. `--skip-analyze` leaves out the (slow to prepare) analysis figure.

    python benchmarks/bench_cli.py [--runs 7] [--skip-analyze]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the references: tests/oracles.py

from oracles import paper_synthetic_record  # noqa: E402


def wall_s(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _line(name: str, times: list[float], ref: list[float], ref_name: str, target: str) -> str:
    med, ref_med = statistics.median(times), statistics.median(ref)
    return (f"{name:<34s} median {med:6.2f} s (min {min(times):.2f}, max {max(times):.2f}), "
            f"{med / ref_med:5.1f}x {ref_name} ({ref_med:.2f} s); target {target}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--skip-analyze", action="store_true")
    args = parser.parse_args()
    anklecam = str(Path(sys.executable).with_name("anklecam"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        record = tmp / "recoil.csv"
        t, y, _ = paper_synthetic_record(0, 0.02, rate_hz=30.0)
        np.savetxt(record, np.column_stack([t, y[:, 0]]), delimiter=",", header="t_s,theta_rad", comments="")
        help_cmd = [anklecam, "--help"]
        fit_cmd = [anklecam, "fit", str(record), "--mass", "70", "--h-m", "0.95"]
        wall_s(fit_cmd)  # the first run may compile and cache the EKF kernel
        helps, fits, passes, numpys = [], [], [], []
        for _ in range(args.runs):
            helps.append(wall_s(help_cmd))
            passes.append(wall_s([sys.executable, "-c", "pass"]))
            fits.append(wall_s(fit_cmd))
            numpys.append(wall_s([sys.executable, "-c", "import numpy"]))
        print(_line("anklecam --help", helps, passes, "python -c pass", "<= 0.25 s"))
        print(_line("anklecam fit (30 s at 30 Hz)", fits, numpys, "import numpy", "<= 0.5 s"))
        if args.skip_analyze:
            return
        from core.geometry.calibration_io import save_calibration
        from core.geometry.rig_calibration import calibrate_from_images
        from core.sim.lab import SubjectSpec, VirtualLab, VirtualLabCamera, record_trial

        rig_lab = VirtualLab(scene="rig", seed=3)
        views = []
        for k in range(2):
            with VirtualLabCamera(rig_lab, k) as cam:
                views.append([cam.read().image for _ in range(4)])
        cal = calibrate_from_images(views, rig_lab.rig).calibration
        save_calibration(cal, tmp / "cal.json")
        lab = VirtualLab(subject=SubjectSpec(duration_s=24.0), seed=1)
        videos, _ = record_trial(lab, tmp)
        pairs = 24.0 * 30.0
        analyze_cmd = [anklecam, "analyze", "--calibration", str(tmp / "cal.json"), "--mass", "75",
                       *sum((["--video", str(v)] for v in videos), [])]
        wall_s(analyze_cmd)
        analyses, numpys = [], []
        for _ in range(max(3, args.runs // 2)):
            analyses.append(wall_s(analyze_cmd))
            numpys.append(wall_s([sys.executable, "-c", "import numpy"]))
        med = statistics.median(analyses)
        print(_line("anklecam analyze (24 s, 2 cameras)", analyses, numpys, "import numpy", ">= 400 pairs/s")
              + f"; {pairs / med:.0f} frame pairs/s")


if __name__ == "__main__":
    main()
