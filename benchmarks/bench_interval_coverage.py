"""Do the 95 % intervals of k, k_s and b hold on trials we did not write? (issue 13)

An independent trial generator, not the virtual lab: the nonlinear inverted pendulum of eq. 6 (with sin theta)
integrated by scipy from a held posture that is prescribed, not simulated (quiet stance, a smooth push back, a
perfectly still hold), a reaction torque after the release of a shape the estimator does not assume (none; a
step then a linear ramp; an exponential decay), reaction times 0-0.3 s and sizes 0-30 N m, zeta 0.2-1.6,
subjects of 50-110 kg and 0.85-1.15 m, sway in any direction, and white marker noise at the paper's level
(0.02 rad) and 10x less; two more worlds have part of the noise varying slowly, as video errors do: half of it
over 0.3 s (AR(1)), and 70 % over 0.6 s (a world added after the slow-error model was built). Markers are given
as 3D points,
so the plane and sign of sway are found by the pipeline itself (core.analysis.trial.analyse_markers).

Prints, per world, how often each interval covers the truth (target 90-98 %) with that share's exact 95 %
interval (coverage_text), how many trials were marked poorly determined, and the coverage among those that were
not; then the figures outside the target, those whose coverage the trials show to differ from 95 %, and how
often the truth lies beyond each closed end of the intervals (2.5 % each is right: an open side cannot miss).
Each world runs seeds until --trials of them are analysed (at the paper's noise the release of many trials
cannot be found; they are counted as refused). The default, 300 a world (about 12 min on 2 cores), measures a
coverage to about +-2.5 points; 50 (about 6 min) to +-6, too coarse to tell 95 % from 98 %.

    .venv/bin/python benchmarks/bench_interval_coverage.py [--trials 300] [--jobs 2] [--world TEXT ...]

--world keeps the worlds whose name contains TEXT (a world's seeds are the same as in the whole table).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import scipy.stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

G = 9.81
RATE_HZ = 30.0
# name: (reaction shape, marker noise rad, fraction of its variance that varies slowly[, its time constant s])
WORLDS = {
    "no reaction, paper noise": ("none", 0.02, 0.0),
    "step then ramp, paper noise": ("step_ramp", 0.02, 0.0),
    "exponential, paper noise": ("exponential", 0.02, 0.0),
    "no reaction, noise / 10": ("none", 0.002, 0.0),
    "step then ramp, noise / 10": ("step_ramp", 0.002, 0.0),
    "exponential, noise / 10": ("exponential", 0.002, 0.0),
    "step then ramp, noise / 10, half slowly varying": ("step_ramp", 0.002, 0.5),
    "exponential, noise / 10, 70 % varying over 0.6 s": ("exponential", 0.002, 0.7, 0.6),
}


def reaction_torque(shape: str, size_nm: float, time_s: float, ramp_s: float):
    if shape == "none" or size_nm == 0:
        return lambda t: 0.0
    if shape == "step_ramp":
        return lambda t: size_nm if t < time_s else size_nm * max(0.0, 1.0 - (t - time_s) / ramp_s)
    tau = max(time_s, 0.02)
    return lambda t: size_nm * np.exp(-t / tau)


def draw_subject(rng) -> dict:
    """A subject's body and ankle: mass kg, h m, k_s N m/rad, zeta."""
    return {"mass": rng.uniform(50, 110), "h": rng.uniform(0.85, 1.15), "k_s": rng.uniform(150, 450),
            "zeta": rng.uniform(0.2, 1.6)}


def make_trial(world: str, seed: int, subject: dict | None = None):
    """(t_s (N,), ankle_mm (N, 3), cog_mm (N, 3), mass_kg, truth dict). subject: the body and ankle to use
    (draw_subject), else one drawn from the seed."""
    from scipy.integrate import solve_ivp

    shape, noise_rad, slow_fraction, *slow_tau = WORLDS[world]
    slow_tau_s = slow_tau[0] if slow_tau else 0.3
    rng = np.random.default_rng(seed)
    drawn = draw_subject(rng)
    mass, h, k_s, zeta = (subject or drawn)["mass"], (subject or drawn)["h"], (subject or drawn)["k_s"], \
        (subject or drawn)["zeta"]
    inertia = mass * h * h
    mgh = mass * G * h
    k = k_s + mgh
    b = 2 * zeta * np.sqrt(inertia * k_s)
    lean = rng.uniform(0.0, 0.03)
    push = rng.uniform(0.05, 0.10)
    size = rng.uniform(0, 30) if shape != "none" else 0.0
    react_s = rng.uniform(0.0, 0.3)
    torque = reaction_torque(shape, size, react_s, rng.uniform(0.08, 0.2))
    theta_ref = lean - mgh * np.sin(lean) / k  # the set-point that makes the lean an equilibrium
    t_quiet, t_push, t_release, t_end = 1.0, 1.0, 1.5 + rng.uniform(0, 1), 8.0 + rng.uniform(0, 4)
    t_rel = t_quiet + t_push + t_release
    t = np.arange(0, t_rel + t_end, 1 / RATE_HZ) + rng.uniform(0, 1 / RATE_HZ)
    theta = np.empty_like(t)
    hold = lean - push
    before = t < t_rel
    s = np.clip((t[before] - t_quiet) / t_push, 0, 1)
    theta[before] = lean - push * (s * s * (3 - 2 * s))  # smooth push back, then still

    def rhs(tt, x):
        return [x[1], (-b * x[1] - k * (x[0] - theta_ref) + mgh * np.sin(x[0]) + torque(tt - t_rel)) / inertia]

    after = ~before
    sol = solve_ivp(rhs, (t_rel, t[-1] + 1e-9), [hold, 0.0], t_eval=t[after], rtol=1e-9, atol=1e-12,
                    max_step=0.01)
    theta[after] = sol.y[0]
    # marker noise: half white, half slowly varying, per coordinate (mm at the COG marker)
    sd_mm = noise_rad * h * 1000.0
    white = rng.normal(0, sd_mm * np.sqrt(1 - slow_fraction), (len(t), 3))
    phi = np.exp(-1 / (RATE_HZ * slow_tau_s))
    slow = np.zeros((len(t), 3))
    e = rng.normal(0, sd_mm * np.sqrt(slow_fraction) * np.sqrt(1 - phi * phi), (len(t), 3))
    for i in range(1, len(t)):
        slow[i] = phi * slow[i - 1] + e[i]
    direction = rng.uniform(0, 2 * np.pi)
    fwd = np.array([np.cos(direction), np.sin(direction), 0.0])
    ankle = np.tile([rng.uniform(-200, 200), rng.uniform(-200, 200), 80.0], (len(t), 1))
    cog = ankle + h * 1000.0 * (np.sin(theta)[:, None] * fwd + np.cos(theta)[:, None] * [0, 0, 1])
    cog = cog + white + slow
    ankle = ankle + rng.normal(0, 0.3, ankle.shape)
    return t, ankle, cog, mass, {"k": k, "k_s": k_s, "b": b, "zeta": zeta}


def run_one(job):
    from core.analysis.trial import analyse_markers
    from core.errors import AnkleCamError

    world, seed = job
    t, ankle, cog, mass, truth = make_trial(world, seed)
    t0 = time.perf_counter()
    try:
        d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
    except AnkleCamError as exc:
        return world, truth, None, str(exc)
    print(f"{world} seed {seed}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return world, truth, {key: d.get(key) for key in ("k", "k_s", "b", "k_ci95", "k_s_ci95", "b_ci95",
                                                      "poorly_determined")}, ""


def _analysed_per_world(args) -> tuple[list, int]:
    """Run seeds of every world until `trials` of them are analysed (a refused trial, one whose release cannot
    be found in the noise, is counted, not covered), at most max_factor x trials seeds per world.
    Returns (results of the seeds used, in seed order, and how many trials were run)."""
    chosen = [w for w in WORLDS if not args.world or any(text in w for text in args.world)]
    results: dict[str, list] = {w: [] for w in chosen}
    next_seed = {w: 0 for w in chosen}
    cap = args.max_factor * args.trials
    run = 0
    with ProcessPoolExecutor(args.jobs) as pool:
        while True:
            jobs = []
            for i, world in enumerate(WORLDS):
                if world not in chosen:
                    continue
                ok = sum(r[2] is not None for r in results[world])
                tried = next_seed[world]
                if ok >= args.trials or tried >= cap:
                    continue
                rate = max(ok / tried, 0.3) if tried else 1.0
                n = min(math.ceil((args.trials - ok) / rate), cap - tried)
                jobs += [(world, 1000 * i + seed) for seed in range(tried, tried + n)]
                next_seed[world] += n
            if not jobs:
                break
            run += len(jobs)
            for r in pool.map(run_one, jobs, chunksize=4):
                results[r[0]].append(r)
    used = []
    for world in chosen:
        rows, ok = [], 0
        for r in results[world]:  # pool.map keeps the seed order
            if ok >= args.trials:
                break
            rows.append(r)
            ok += r[2] is not None
        used += rows
    return used, run


def coverage_text(hits) -> str:
    """'96 % (86-100)': the share of the intervals that covered the truth, with its exact (Clopper-Pearson) 95 %
    interval, so a figure is read with its own uncertainty: over 50 trials an interval of exactly 95 % coverage
    lands in 90-98 % only 89 % of the time (50 of 50 covered: 7.7 %; 44 or fewer: 3.8 %). '-' when there are
    no trials."""
    hits = [bool(h) for h in hits]
    if not hits:
        return "-"
    ci = _coverage_interval(hits)
    return f"{100 * sum(hits) / len(hits):.0f} % ({100 * ci.low:.0f}-{100 * ci.high:.0f})"


def _coverage_interval(hits: list[bool]):
    """The exact (Clopper-Pearson) 95 % interval of the share of True in hits (not empty)."""
    return scipy.stats.binomtest(sum(hits), len(hits)).proportion_ci(0.95, method="exact")


def miscalibrated(hits) -> str | None:
    """'under' or 'over' when the exact 95 % interval of the coverage of hits excludes 95 %, else None."""
    hits = [bool(h) for h in hits]
    if not hits:
        return None
    ci = _coverage_interval(hits)
    return "under" if ci.high < 0.95 else "over" if ci.low > 0.95 else None


TARGET_COVERAGE = (0.90, 0.98)  # issue 13: each interval covers the truth in 90-98 % of a world's trials


def print_coverage_verdicts(figures: list[tuple[str, str, list]]) -> None:
    """figures: (world, quantity, hits); prints those outside the target (as the table rounds them) and those
    whose coverage is shown to differ from 95 %."""
    shown = [(world, quantity, f"{100 * np.mean(hits):.0f}") for world, quantity, hits in figures if hits]
    outside = [f"{world}: {quantity} {percent} %" for world, quantity, percent in shown
               if not 100 * TARGET_COVERAGE[0] <= int(percent) <= 100 * TARGET_COVERAGE[1]]
    print(f"\nfigures outside the {100 * TARGET_COVERAGE[0]:.0f}-{100 * TARGET_COVERAGE[1]:.0f} % target: "
          + ("; ".join(outside) if outside else f"none of {len(shown)}"))
    flagged = [f"{world}: {quantity} {verdict}-covers" for world, quantity, hits in figures
               if (verdict := miscalibrated(hits))]
    print("coverage shown to differ from 95 % (its exact 95 % interval excludes 95 %): "
          + ("; ".join(flagged) if flagged else "none"))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=300, help="analysed trials per world")
    parser.add_argument("--max-factor", type=int, default=3, help="at most this many x trials seeds per world")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--world", action="append", default=[], metavar="TEXT",
                        help="only the worlds whose name contains TEXT (repeatable)")
    args = parser.parse_args()
    unknown = [text for text in args.world if not any(text in w for w in WORLDS)]
    if unknown:
        parser.error(f"no world's name contains {', '.join(map(repr, unknown))}; the worlds are: "
                     + "; ".join(WORLDS))
    t0 = time.perf_counter()
    results, run = _analysed_per_world(args)
    print(f"{run} trials in {time.perf_counter() - t0:.0f} s\n")
    print("| world | trials | k covered | k_s covered | b covered | poorly determined | well determined: k, k_s, b "
          "covered | median error k, k_s, b |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    figures = []
    for world in dict.fromkeys(r[0] for r in results):
        rows = [r for r in results if r[0] == world]
        ok = [r for r in rows if r[2] is not None]

        def hits(items, key):
            return [r[2][f"{key}_ci95"][0] <= r[1][key] <= r[2][f"{key}_ci95"][1] for r in items]

        def share(items, key):
            return f"{100 * np.mean(hits(items, key)):.0f} %" if items else "-"

        well = [r for r in ok if not r[2]["poorly_determined"]]
        figures += [(world, key, hits(ok, key)) for key in ("k", "k_s", "b")]
        errors = [f"{100 * np.median([abs(r[2][key] / r[1][key] - 1) for r in ok]):.1f} %" for key in ("k", "k_s", "b")]
        print(f"| {world} | {len(ok)}{f' (+{len(rows) - len(ok)} refused)' if len(ok) < len(rows) else ''} | "
              f"{coverage_text(hits(ok, 'k'))} | {coverage_text(hits(ok, 'k_s'))} | {coverage_text(hits(ok, 'b'))} | "
              f"{len(ok) - len(well)} | {share(well, 'k')}, {share(well, 'k_s')}, {share(well, 'b')} | "
              f"{', '.join(errors)} |")
    refused = [r[3] for r in results if r[2] is None]
    for reason in sorted(set(refused)):
        print(f"refused ({refused.count(reason)}): {reason}")
    print_coverage_verdicts(figures)
    print_closed_ends([(r[0], {key: (r[1][key], *r[2][f"{key}_ci95"]) for key in ("b", "k_s")})
                       for r in results if r[2] is not None])


def print_closed_ends(rows: list[tuple[str, dict]]) -> None:
    """How often the truth lies beyond each closed end of the intervals (target 2.5 % each): an interval open on
    a side cannot miss there, so a world whose trials say little covers more than 95 % even when every end the
    data do close is where it should be. rows: (world, {"b": (truth, lo, hi), "k_s": ...}), one per estimate;
    lo 0 and hi infinite are open ends."""
    print("\n| world | b: truth below a closed lower end | b: above a closed upper end | k_s: below | k_s: above |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for world in dict.fromkeys(w for w, _ in rows):
        ends = [e for w, e in rows if w == world]
        cells = []
        for key in ("b", "k_s"):
            lower = [e[key] for e in ends if e[key][1] > 0]
            upper = [e[key] for e in ends if math.isfinite(e[key][2])]
            below = sum(truth < lo for truth, lo, _ in lower)
            above = sum(truth > hi for truth, _, hi in upper)
            cells += [f"{below} of {len(lower)}" + (f" ({100 * below / len(lower):.1f} %)" if lower else ""),
                      f"{above} of {len(upper)}" + (f" ({100 * above / len(upper):.1f} %)" if upper else "")]
        print(f"| {world} | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
