"""Accuracy of b and k_s on the paper's synthetic test (II.F) over many seeds.

For each scenario: mean and SD of |relative error| for method="paper", the default method ("best"), and a
least-squares fit of the exact free response started at the truth (the reference for the best achievable),
plus how often the default's |error| < 2 SE (should be 90-98 %).

    python benchmarks/bench_ekf_accuracy.py [--seeds 100] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the references: tests/oracles.py

from core.analysis.estimation import fit_record, output_error_fit  # noqa: E402
from oracles import paper_synthetic_record  # noqa: E402

SCENARIOS = [
    # name, noise SD, zeta (None = paper's 0.5), measure, theta_f offset
    ("paper 0.02 theta+omega", 0.02, None, "theta+omega", 0.0),
    ("paper 0.002 theta+omega", 0.002, None, "theta+omega", 0.0),
    ("over-damped z1.0 0.002", 0.002, 1.0, "theta+omega", 0.0),
    ("over-damped z1.5 0.002", 0.002, 1.5, "theta+omega", 0.0),
    ("over-damped z1.0 0.02", 0.02, 1.0, "theta+omega", 0.0),
    ("theta-only offset 0.03, 0.002", 0.002, None, "theta", 0.03),
    ("theta-only offset 0.03, 0.02", 0.02, None, "theta", 0.03),
]


def reference_fit(t, y, truth, measure):
    """LS of the exact free response, started at the truth, theta_f known: the best achievable."""
    yy = y if measure == "theta+omega" else y[:, :1]
    params, _, _ = output_error_fit(t - t[0], yy, truth["inertia"], starts=[(truth["b"], truth["k_s"])],
                                    theta_f=truth["theta_f"])
    return params[2], params[3]


def run(seeds: int, methods=("paper", "best")) -> None:
    print(f"{'scenario':34s} {'method':10s} {'|err b| mean':>12s} {'SD':>7s} {'|err k_s| mean':>14s} {'SD':>7s}"
          f" {'cover b':>8s} {'cover k':>8s} {'s/fit':>7s}")
    for name, noise, zeta, measure, offset in SCENARIOS:
        rows = {m: [] for m in (*methods, "reference")}
        for seed in range(seeds):
            t, y, truth = paper_synthetic_record(seed, noise, zeta=zeta, theta_f=offset)
            yy = y if measure == "theta+omega" else y[:, 0]
            for m in methods:
                t0 = time.perf_counter()
                r = fit_record(t, yy, truth["inertia"], method=m, measure=measure)
                dt = time.perf_counter() - t0
                rows[m].append((r.b, r.k_s, r.b_se, r.k_s_se, dt))
            t0 = time.perf_counter()
            b, k = reference_fit(t, y, truth, measure)
            rows["reference"].append((b, k, np.nan, np.nan, time.perf_counter() - t0))
        for m, vals in rows.items():
            v = np.array(vals)
            eb = np.abs(v[:, 0] - truth["b"]) / truth["b"] * 100
            ek = np.abs(v[:, 1] - truth["k_s"]) / truth["k_s"] * 100
            cb = np.mean(np.abs(v[:, 0] - truth["b"]) < 2 * v[:, 2]) * 100
            ck = np.mean(np.abs(v[:, 1] - truth["k_s"]) < 2 * v[:, 3]) * 100
            cover = f"{cb:7.0f}% {ck:7.0f}%" if m == "best" else f"{'':8s} {'':8s}"
            print(f"{name:34s} {m:10s} {eb.mean():11.2f}% {eb.std():6.2f}% {ek.mean():13.2f}% {ek.std():6.2f}%"
                  f" {cover} {v[:, 4].mean():7.3f}")
        ref = np.array(rows["reference"])
        best = np.array(rows["best"])
        rb = np.mean(np.abs(best[:, 0] - truth["b"])) / np.mean(np.abs(ref[:, 0] - truth["b"]))
        rk = np.mean(np.abs(best[:, 1] - truth["k_s"])) / np.mean(np.abs(ref[:, 1] - truth["k_s"]))
        print(f"{'':34s} default / reference mean |error|: b {rb:.2f}x, k_s {rk:.2f}x")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--no-paper", action="store_true", help="skip the slow paper method")
    args = parser.parse_args()
    run(args.seeds, methods=("best",) if args.no_paper else ("paper", "best"))
