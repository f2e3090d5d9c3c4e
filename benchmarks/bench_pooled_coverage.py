"""Does a subject's pooled 95 % interval hold? (issue 13)

Subjects from bench_interval_coverage's independent generator (nonlinear pendulum, prescribed hold, reaction
shapes the estimator does not assume, sway in any direction), each with its own body, k_s and zeta, recorded
4 times with another push, lean, reaction and noise each time. Each trial is analysed as a recording is
(core.analysis.trial.analyse_markers); the pooled fit (core.analysis.pooled) then uses the samples each trial
was fitted to, as the study does from frames.csv. Prints per world how often the pooled interval covers the
truth (with that share's exact 95 % interval), how many pooled intervals are closed on both sides, the spread of
the errors in pooled SEs (1 = the SEs are right), and how much narrower the pooled interval is than one trial's;
then the figures outside the 90-98 % target and those whose coverage the subjects show to differ from
95 %, and how often the truth lies beyond each closed end of the pooled intervals.

    .venv/bin/python benchmarks/bench_pooled_coverage.py [--subjects 30] [--jobs 2] [--world TEXT ...]

--world keeps the worlds whose name contains TEXT (a world's seeds are the same as in the whole table).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_interval_coverage import coverage_text, draw_subject, make_trial, print_closed_ends, \
    print_coverage_verdicts  # noqa: E402

TRIALS_PER_SUBJECT = 4
WORLDS = ["no reaction, noise / 10", "step then ramp, noise / 10", "step then ramp, paper noise",
          "step then ramp, noise / 10, half slowly varying"]


def run_subject(job):
    from core.analysis.pooled import TrialRecord, pooled_fit
    from core.analysis.release import max_reaction_nm
    from core.analysis.trial import analyse_markers
    from core.analysis.video_analysis import fitted_columns
    from core.errors import AnkleCamError

    world, seed = job
    subject = draw_subject(np.random.default_rng(seed))
    records, single_widths, truth = [], [], None
    for j in range(TRIALS_PER_SUBJECT):
        t, ankle, cog, mass, truth = make_trial(world, seed * 10 + j, subject)
        try:
            res = analyse_markers(t, ankle, cog, mass_kg=mass)
        except AnkleCamError:
            continue
        d = res.as_dict()
        _, use = fitted_columns(res, t)
        use &= np.isfinite(res.sway.theta_rad)
        records.append(TrialRecord(t_s=t[use] - d["t_release_s"], theta_rad=res.sway.theta_rad[use],
                                   inertia_kgm2=d["inertia_kgm2"], model=d["release_model"], b=d["b"],
                                   b_se=d["b_se"], k_s=d["k_s"], k_s_se=d["k_s_se"],
                                   max_reaction_nm=max_reaction_nm(mass),
                                   hold_s=d.get("reaction_hold_s") or 0.1, fade_s=d.get("reaction_fade_s") or 0.2))
        single_widths.append({q: d[f"{q}_ci95"][1] - d[f"{q}_ci95"][0] for q in ("b", "k_s")})
    if len(records) < 2:
        return world, None
    pooled = pooled_fit(records)
    out = {}
    for q in ("b", "k_s"):
        lo, hi = pooled.ci95[q]
        single = np.median([w[q] for w in single_widths])
        ratio = (hi - lo) / single if np.isfinite(hi - lo) and np.isfinite(single) and single > 0 else np.nan
        # width_ratio NaN: the pooled or the trials' typical interval is open
        out[q] = {"covered": lo <= truth[q] <= hi, "z": (getattr(pooled, q) - truth[q]) / pooled.se[q],
                  "width_ratio": ratio, "closed": bool(lo > 0 and np.isfinite(hi)), "ends": (truth[q], lo, hi)}
    return world, out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--world", action="append", default=[])
    args = parser.parse_args()
    chosen = [w for w in WORLDS if not args.world or any(text in w for text in args.world)]
    jobs = [(w, 5000 + 100 * i + n) for i, w in enumerate(WORLDS) if w in chosen for n in range(args.subjects)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run_subject, jobs))
    print(f"{len(jobs)} subjects x {TRIALS_PER_SUBJECT} trials in {time.perf_counter() - t0:.0f} s\n")
    print("| world | subjects | b covered | k_s covered | closed on both sides: b, k_s | SD of error / SE: b, k_s | "
          "pooled width / one trial's: b, k_s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    figures = []
    for world in chosen:
        rows = [r for w, r in results if w == world and r is not None]
        figures += [(world, q, [r[q]["covered"] for r in rows]) for q in ("b", "k_s")]
        cov = [coverage_text([r[q]["covered"] for r in rows]) for q in ("b", "k_s")]
        sd = [f"{np.std([r[q]['z'] for r in rows]):.2f}" for q in ("b", "k_s")]
        ratios = [np.array([r[q]["width_ratio"] for r in rows]) for q in ("b", "k_s")]
        ratio = [f"{np.median(x[np.isfinite(x)]):.2f}" if np.isfinite(x).any() else "open" for x in ratios]
        opened = max(int(np.sum(~np.isfinite(x))) for x in ratios)
        closed = [str(sum(r[q]["closed"] for r in rows)) for q in ("b", "k_s")]
        print(f"| {world} | {len(rows)} | {cov[0]} | {cov[1]} | {', '.join(closed)} | {', '.join(sd)} | "
              f"{', '.join(ratio)}{f' (over the {len(rows) - opened} with closed intervals)' if opened else ''} |")
    print_coverage_verdicts(figures)
    print_closed_ends([(w, {q: r[q]["ends"] for q in ("b", "k_s")}) for w, r in results if r is not None])


if __name__ == "__main__":
    main()
