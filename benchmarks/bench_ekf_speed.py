"""Speed of the iterated hybrid EKF on a 30 s record at 10 Hz and 30 Hz.

Three implementations of the same filter, measured in the same run on the same passes:
  compiled   - ours: exact-transition propagation and the fused Joseph update, one numba loop per pass;
  python     - the same exact propagation in Python around filterpy's ExtendedKalmanFilter.update;
  solve_ivp  - the straightforward one: solve_ivp on the 20 states of eq. 12 at every step, filterpy's update.
Then the paper's whole iteration (to the 0.01 change of II.F) compiled vs solve_ivp at 30 Hz, and the
default method end to end. Target: the iterated EKF at least 20x faster than solve_ivp per step.

    python benchmarks/bench_ekf_speed.py [--passes 5] [--skip-full-reference]
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the references: tests/oracles.py

from core.analysis import ekf  # noqa: E402
from core.analysis.estimation import fit_record  # noqa: E402
from oracles import paper_synthetic_record, propagate_reference, run_pass_filterpy  # noqa: E402


def timed(fn, repeat=1):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, default=5, help="passes timed for the per-step ratio")
    parser.add_argument("--skip-full-reference", action="store_true",
                        help="skip the ~30 s solve_ivp run of the whole paper iteration")
    args = parser.parse_args()
    tuning = ekf.paper_tuning()
    python_pass = functools.partial(run_pass_filterpy, propagator=ekf.propagate)
    solve_ivp_pass = functools.partial(run_pass_filterpy, propagator=propagate_reference)
    t, y, _ = paper_synthetic_record(0, 0.02, rate_hz=30.0)
    ekf.warm_up()  # load the compiled kernels before timing
    for rate in (10.0, 30.0):
        t, y, truth = paper_synthetic_record(0, 0.02, rate_hz=rate)
        n = args.passes
        steps = t.size * n
        fast, r_fast = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=n, tol=-1), repeat=5)
        py, r_py = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=n, tol=-1,
                                             pass_runner=python_pass))
        ref, r_ref = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=n, tol=-1,
                                               pass_runner=solve_ivp_pass))
        print(f"{rate:4.0f} Hz, {t.size} samples ({t[-1] - t[0]:.0f} s), {n} passes; per step: compiled "
              f"{fast / steps * 1e6:5.2f} us, python {py / steps * 1e6:5.1f} us, solve_ivp "
              f"{ref / steps * 1e6:5.1f} us")
        print(f"      ratio solve_ivp / compiled {ref / fast:6.0f}x (python / compiled {py / fast:4.0f}x); "
              f"max |diff b, k_s| vs solve_ivp {np.max(np.abs(r_fast.history - r_ref.history)):.1e}, "
              f"vs python {np.max(np.abs(r_fast.history - r_py.history)):.1e}")
        full, it = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=1000), repeat=3)
        best, fit = timed(lambda: fit_record(t, y, 100.0, measure="theta+omega"), repeat=3)
        print(f"      paper iteration to convergence: {it.iterations} passes in {full * 1e3:.0f} ms; "
              f"default method {best * 1e3:.0f} ms ({fit.iterations} EKF passes + output-error refinement)")
        if rate == 30.0 and not args.skip_full_reference:
            ref_full, it_ref = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=1000,
                                                         pass_runner=solve_ivp_pass))
            print(f"      same iteration by solve_ivp: {it_ref.iterations} passes in {ref_full:.1f} s, ratio "
                  f"{ref_full / full:.0f}x; b, k_s {it.final.b:.3f}, {it.final.k_s:.3f} vs "
                  f"{it_ref.final.b:.3f}, {it_ref.final.k_s:.3f}")


if __name__ == "__main__":
    main()
