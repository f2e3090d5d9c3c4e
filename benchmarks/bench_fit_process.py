"""`anklecam fit` as a whole process (interpreter start, imports, reading the CSV, the default fit, the FFT
cross-check, printing) on a 30 s record at 30 Hz. Target: under 1.5 s.

The figure is an absolute time, so it is printed beside `python -c "import numpy"` from the same run: on a
loaded machine both grow.

    python benchmarks/bench_fit_process.py [--runs 9]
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=9)
    args = parser.parse_args()
    anklecam = Path(sys.executable).with_name("anklecam")
    with tempfile.TemporaryDirectory() as tmp:
        record = Path(tmp) / "recoil.csv"
        t, y, _ = paper_synthetic_record(0, 0.02, rate_hz=30.0)
        np.savetxt(record, np.column_stack([t, y[:, 0]]), delimiter=",", header="t_s,theta_rad", comments="")
        fit_cmd = [str(anklecam), "fit", str(record), "--mass", "70", "--h-m", "0.95"]
        wall_s(fit_cmd)  # the first run may compile and cache the EKF kernel
        fits, numpys = [], []
        for _ in range(args.runs):
            fits.append(wall_s(fit_cmd))
            numpys.append(wall_s([sys.executable, "-c", "import numpy"]))
    print(f"anklecam fit, 30 s at 30 Hz, whole process: median {statistics.median(fits):.2f} s, "
          f"min {min(fits):.2f}, max {max(fits):.2f} over {args.runs} runs (target < 1.5 s)")
    print(f"python -c 'import numpy' in the same run: median {statistics.median(numpys):.2f} s")


if __name__ == "__main__":
    main()
