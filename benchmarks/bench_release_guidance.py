"""Guidance before the release (issue 34, item 7): how much it lowers the share of poorly determined trials, on
the virtual lab (rendered frames, two MJPG videos, the app's analysis), with a person-like subject (PERSON_LIKE:
pushes from 0.35 to 1.3 times 0.1 rad, k falling with the amplitude, between-trial and marker-on-clothing
variation).

Each trial is recorded twice over: as the simulated experimenter pushes unguided (the push drawn), and guided:
the guidance (core.analysis.release_guidance) is read from that trial's angle while held, before the release
(the marker noise of its still windows, C from the subject's earlier guided trials, DEFAULT_CONSTANT before
any); when the hold is short of the guided angle the experimenter pushes further, to it (at most MAX_PUSH_RAD,
a push a clinician would still give), and that trial is recorded instead. Prints the share poorly determined
(b or k_s's 95 % interval wider than +-25 %) or without an estimate in each arm, with exact 95 % intervals,
and the model check: w against sigma / A over the unguided trials (the slope of log w on log(sigma / A), 1 in
the model) and C's spread.

    .venv/bin/python benchmarks/bench_release_guidance.py [--subjects 4] [--trials 6] [--jobs 2] [--world W]

Worlds: "person" (PERSON_LIKE as the app's virtual lab has it), "damped, noisier" (damping ratios 0.4-0.9, twice
its marker noise) and "stiff-damped, noisy" (0.6-1.2 and 4 x its marker noise: loose clothing, dim light), where
poorly determined trials are common.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DURATION_S = 12.0
MAX_PUSH_RAD = 0.16  # about 9 deg: a push a clinician still gives a standing adult
# world: (zeta range of the subjects, marker noise factor on PERSON_LIKE's)
WORLDS = {"person": ((0.25, 0.6), 1.0),
          "damped, noisier": ((0.4, 0.9), 2.0),
          "stiff-damped, noisy": ((0.6, 1.2), 4.0)}  # damping near critical, markers on loose clothing, dim light


def _variation(world: str):
    from core.sim.lab import PERSON_LIKE

    f = WORLDS[world][1]
    return replace(PERSON_LIKE, cog_white_mm=f * PERSON_LIKE.cog_white_mm, cog_slow_mm=f * PERSON_LIKE.cog_slow_mm,
                   ankle_white_mm=f * PERSON_LIKE.ankle_white_mm, ankle_slow_mm=f * PERSON_LIKE.ankle_slow_mm)


def _record_and_analyse(spec, seed: int, folder: Path, variation):
    from core.analysis.video_analysis import analyse_videos
    from core.geometry.calibration_io import Calibration
    from core.sim.lab import VirtualLab, record_trial

    lab = VirtualLab(subject=spec, seed=seed, variation=variation)
    calibration = Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras])
    folder.mkdir(parents=True, exist_ok=True)
    videos, _ = record_trial(lab, folder, duration_s=spec.duration_s)
    return analyse_videos(calibration, videos, mass_kg=spec.mass_kg, out_dir=folder, plots=False)


def _outcome(analysis) -> dict:
    """poorly: poorly determined or no estimate; w, A, the hold's record for the guidance."""
    from core.analysis.release_guidance import relative_half_width

    r = analysis.result
    if r is None:
        return {"poorly": True, "estimate": False, "w": math.nan, "A": math.nan}
    d = analysis.summary()
    trial = {"b": d.get("b"), "k_s": d.get("k_s"), "b_ci95": d.get("b_ci95"), "k_s_ci95": d.get("k_s_ci95")}
    return {"poorly": bool(d.get("poorly_determined")), "estimate": True, "w": relative_half_width(trial),
            "A": math.radians(d["release_amplitude_deg"]) if d.get("release_amplitude_deg") else math.nan,
            "t_release_s": d.get("t_release_s"), "k": d.get("k")}


def _held_record(analysis, t_release_s: float):
    """The angle up to just before the release, as the experimenter saw it live (t from the recording's start)."""
    t = np.asarray(analysis.t_s, float)
    theta = analysis.measured_theta_rad()
    if theta is None or not t.size:
        return np.array([]), np.array([]), float("nan")
    keep = t < t_release_s - 0.15
    return t[keep], np.asarray(theta, float)[keep], float(t[0])


def run_subject(subject: int, trials: int, work: str, world: str = "person") -> list[dict]:
    from core.analysis.release_guidance import EarlierTrial, earlier_trial, guidance
    from core.sim.lab import PERSON_LIKE, SubjectSpec, varied_subject

    rng = np.random.default_rng([2034, subject])
    base = SubjectSpec(mass_kg=float(rng.uniform(60, 90)), h_m=float(rng.uniform(0.9, 1.1)),
                       k=float(rng.uniform(900, 1300)), zeta=float(rng.uniform(*WORLDS[world][0])),
                       duration_s=DURATION_S)
    variation = _variation(world)
    earlier: list[EarlierTrial] = []
    rows = []
    for n in range(trials):
        spec = varied_subject(base, variation, np.random.default_rng([2034, subject, n]))
        seed = 100 * subject + n
        t0 = time.perf_counter()
        unguided = _record_and_analyse(spec, seed, Path(work) / f"s{subject}-t{n}-unguided", variation)
        u = _outcome(unguided)
        row = {"subject": subject, "trial": n, "push_rad": spec.push_rad, "unguided": u}
        t_rel = u.get("t_release_s") or (spec.t_release_s + float(unguided.t_s[0]) if len(unguided.t_s) else 0.0)
        t, theta, t_start = _held_record(unguided, t_rel)
        g = guidance(t, theta, earlier, t_start_s=t_start)
        row.update(noise_rad=g.noise_rad, hold_rad=g.hold_rad, guided_rad=g.guided_rad, state=g.state,
                   from_trials=g.from_trials)
        if g.state == "held" and math.isfinite(g.guided_rad) and g.hold_rad < g.guided_rad:
            factor = min(g.guided_rad, MAX_PUSH_RAD) / g.hold_rad
            if factor > 1.0:
                # pushed further: the same subject, k falling with the amplitude as PERSON_LIKE has it
                pushed = replace(spec, push_rad=spec.push_rad * factor,
                                 k=max(spec.k * factor ** PERSON_LIKE.k_amplitude_exponent,
                                       1.2 * spec.mass_kg * 9.81 * spec.h_m))
                guided = _record_and_analyse(pushed, seed, Path(work) / f"s{subject}-t{n}-guided", variation)
                row.update(pushed_further=True, capped=g.guided_rad > MAX_PUSH_RAD, guided=_outcome(guided))
            else:
                row.update(pushed_further=False, capped=True, guided=u)
                guided = unguided
        else:
            row.update(pushed_further=False, capped=False, guided=u)
            guided = unguided
        out = row["guided"]
        if out["estimate"]:  # as core.study.subject_stats.guidance_history has it
            learnt = earlier_trial(guided.summary(), guided.t_s, guided.measured_theta_rad())
            if learnt is not None:
                earlier.append(learnt)
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(f"subject {subject} trial {n}: push {math.degrees(spec.push_rad):.1f} deg, noise "
              f"{math.degrees(g.noise_rad):.3f} deg, guided {math.degrees(g.guided_rad):.1f} deg (C from "
              f"{g.from_trials}), unguided {'poorly' if u['poorly'] else 'well'} (w {u['w']:.2f}, A "
              f"{math.degrees(u['A']):.1f} deg), guided {'poorly' if out['poorly'] else 'well'} (w {out['w']:.2f}, "
              f"A {math.degrees(out['A']):.1f} deg){', pushed further' if row['pushed_further'] else ''} "
              f"[{row['seconds']:.0f} s]", flush=True)
    return rows


def share_text(k: int, n: int) -> str:
    lo = scipy.stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
    hi = scipy.stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return f"{k}/{n} = {100 * k / n:.0f} % (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=4)
    parser.add_argument("--trials", type=int, default=6)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--world", choices=sorted(WORLDS), default="person")
    args = parser.parse_args()
    from core.analysis.release_guidance import DEFAULT_CONSTANT, MARGIN

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as work, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = [r for rs in pool.map(run_subject, range(args.subjects), [args.trials] * args.subjects,
                                     [work] * args.subjects, [args.world] * args.subjects) for r in rs]
    n = len(rows)
    zetas, noise = WORLDS[args.world]
    print(f"\nworld '{args.world}': zeta {zetas[0]:g}-{zetas[1]:g}, marker noise {noise:g} x PERSON_LIKE's; "
          f"{args.subjects} virtual subjects x {args.trials} trials, {DURATION_S:g} s each, "
          f"guided angle = C sigma / 0.25 x {MARGIN} (DEFAULT_CONSTANT {DEFAULT_CONSTANT:g} before a subject's "
          f"first analysed trial), pushes at most {math.degrees(MAX_PUSH_RAD):.1f} deg; "
          f"{time.perf_counter() - t0:.0f} s")
    for arm in ("unguided", "guided"):
        poorly = sum(r[arm]["poorly"] for r in rows)
        none = sum(not r[arm]["estimate"] for r in rows)
        print(f"{arm:9s} poorly determined or no estimate: {share_text(poorly, n)}; of them without an estimate "
              f"{none}")
    pushed = sum(r["pushed_further"] for r in rows)
    capped = sum(r["capped"] for r in rows)
    print(f"guided: pushed further in {pushed} of {n} trials ({capped} of them short of the guided angle at the "
          f"{math.degrees(MAX_PUSH_RAD):.1f} deg limit)")
    fixed = sum(r["unguided"]["poorly"] and not r["guided"]["poorly"] for r in rows)
    spoilt = sum(not r["unguided"]["poorly"] and r["guided"]["poorly"] for r in rows)
    print(f"trials poorly determined unguided and well guided: {fixed}; the other way round: {spoilt}")
    # the model: w = C sigma / A
    pts = [(r["unguided"]["w"], r["noise_rad"] / r["unguided"]["A"]) for r in rows
           if r["unguided"]["estimate"] and all(math.isfinite(v) and v > 0 for v in
                                                (r["unguided"]["w"], r["noise_rad"], r["unguided"]["A"]))]
    pts += [(r["guided"]["w"], r["noise_rad"] / r["guided"]["A"]) for r in rows
            if r["pushed_further"] and r["guided"]["estimate"] and all(
                math.isfinite(v) and v > 0 for v in (r["guided"]["w"], r["noise_rad"], r["guided"]["A"]))]
    if len(pts) >= 3:
        w, x = np.log(np.array(pts)).T
        slope, intercept = np.polyfit(x, w, 1)
        c = np.exp(w - x)
        print(f"model check over {len(pts)} analysed trials: log w = {slope:.2f} log(sigma / A) + {intercept:.2f} "
              f"(the model: slope 1); C = w A / sigma median {np.median(c):.0f}, quartiles {np.percentile(c, 25):.0f}"
              f"-{np.percentile(c, 75):.0f}; Spearman rho of w and sigma / A "
              f"{scipy.stats.spearmanr(np.exp(w), np.exp(x))[0]:.2f}")


if __name__ == "__main__":
    main()
