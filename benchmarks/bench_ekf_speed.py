"""Speed of the iterated hybrid EKF on a 30 s record at 10 Hz and 30 Hz.

Ours (exact-transition propagation) against a straightforward implementation that calls solve_ivp on the
20 states of eq. 12 at every step, both with filterpy's update, measured in the same run on the same passes
(ratio); then the whole paper iteration and the default method end to end.

    python benchmarks/bench_ekf_speed.py [--passes 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core import ekf  # noqa: E402
from core.estimation import fit_record  # noqa: E402
from core.pendulum import paper_synthetic_record  # noqa: E402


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
    parser.add_argument("--passes", type=int, default=5, help="passes timed for the per-pass ratio")
    args = parser.parse_args()
    tuning = ekf.paper_tuning()
    for rate in (10.0, 30.0):
        t, y, truth = paper_synthetic_record(0, 0.02, rate_hz=rate)
        n = args.passes
        ours, r1 = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=n, tol=-1), repeat=3)
        ref, r2 = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=n, tol=-1,
                                            propagator=ekf.propagate_reference))
        diff = np.max(np.abs(r1.history - r2.history))
        full, it = timed(lambda: ekf.iterate(t, y, 100.0, tuning, max_passes=1000))
        best, fit = timed(lambda: fit_record(t, y, 100.0, measure="theta+omega"), repeat=3)
        steps = t.size * n
        print(f"{rate:4.0f} Hz, {t.size} samples: per step ours {ours / steps * 1e6:6.1f} us, solve_ivp "
              f"{ref / steps * 1e6:6.1f} us, ratio {ref / ours:5.1f}x (same {n} passes, max |diff b,k_s| "
              f"{diff:.1e})")
        print(f"      paper iteration to convergence: {it.iterations} passes in {full:.2f} s "
              f"(solve_ivp would take ~{full * ref / ours:.0f} s); default method: {best:.3f} s "
              f"({fit.iterations} EKF passes + output-error refinement)")


if __name__ == "__main__":
    main()
