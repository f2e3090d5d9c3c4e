"""Coverage of the 95 % intervals of k, k_s and b by damping ratio and by the "well determined" label (issue 37),
on scenes from the second, independent generator (tests/independent_scenes.py: its own pendulum, pushes
beyond the release model's family, zeta 0.2-1.3), from angle records (3D markers with white noise: many trials)
and from pixels (two cameras, blur, noise, MJPG: fewer).

Prints and writes (docs/benchmarks/coverage-by-zeta.txt, dated), per zeta band (0.2-0.5, 0.5-0.85, 0.85-1.05,
over 1.05) and with or without a push: trials, how many are called well determined, the coverage of k, k_s, b over
all trials and among the well-determined (target 90-98 %), with each share's exact 95 % interval; how many
well-determined trials miss the truth by more than their interval's own width; how often the slow-error model is
switched on (every world here has white pixel noise) and whether it ever narrowed an interval below the white
model's (it must not: core.analysis.release keeps the white model's interval inside the reported one); how often
the angle's distortion (an error tied to theta, core.analysis.release.ThetaDistortion) is allowed for.

    python benchmarks/bench_coverage_by_zeta.py [--trials 200] [--pixel-trials 24] [--jobs 1] [--out FILE]
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_interval_coverage import coverage_text  # noqa: E402
from independent_scenes import angle_record, draw_scene, pixel_record  # noqa: E402

BANDS = ((0.2, 0.5), (0.5, 0.85), (0.85, 1.05), (1.05, 1.31))
QUANTITIES = ("k", "k_s", "b")


def band_name(lo: float, hi: float) -> str:
    return f"zeta {lo:g}-{hi:g}" if hi < 1.3 else f"zeta over {lo:g}"


def run_one(job):
    """job: (source "angle" or "pixel", seed). Returns a row dict (result None when the trial was refused)."""
    from core.analysis.trial import analyse_markers
    from core.analysis.video_analysis import analyse_tracks, track_frames
    from core.errors import AnkleCamError

    source, seed = job
    scene = draw_scene(seed)
    row = {"source": source, "seed": seed, "zeta": scene.zeta, "push": scene.push != "none", "shape": scene.push}
    try:
        if source == "angle":
            t, ankle, cog, mass, truth = angle_record(scene)
            t0 = time.perf_counter()
            d = analyse_markers(t, ankle, cog, mass_kg=mass).as_dict()
        else:
            cal, streams, mass, truth = pixel_record(scene)
            t0 = time.perf_counter()
            analysis = analyse_tracks(cal, [track_frames(f, k) for k, f in enumerate(streams)], mass_kg=mass)
            if analysis.result is None:
                raise AnkleCamError(analysis.error)
            d = analysis.result.as_dict()
    except AnkleCamError as exc:
        return {**row, "result": None, "reason": str(exc)}
    elapsed = time.perf_counter() - t0
    intervals = {q: tuple(d[f"{q}_ci95"]) for q in QUANTITIES}
    white, slow = d.get("white_error_ci95") or {}, d.get("slow_error_ci95") or {}

    def narrower(inner: dict) -> list:
        """The quantities whose interval in inner is narrower than the white model's at either end."""
        return [q for q, (lo, hi) in white.items() if inner[q][0] > lo * (1 + 1e-9) or inner[q][1] < hi * (1 - 1e-9)]

    narrowed = narrower(intervals)  # the reported intervals: must be none
    slow_narrower = narrower(slow) if slow else []  # the slow-error model's own, before the white one is held
    print(f"{source} {seed}: zeta {scene.zeta:.2f} {scene.push}, {elapsed:.1f} s", file=sys.stderr, flush=True)
    return {**row, "result": {q: d[q] for q in QUANTITIES}, "truth": {q: truth[q] for q in QUANTITIES},
            "ci": intervals, "well": not d["poorly_determined"], "slow": d.get("slow_error") is not None,
            "distortion": d.get("theta_distortion") is not None,
            "narrowed": narrowed, "slow_narrower": slow_narrower, "seconds": elapsed}


def covered(row, q) -> bool:
    lo, hi = row["ci"][q]
    return lo <= row["truth"][q] <= hi


def gross_miss(row) -> bool:
    """The truth outside the interval by more than the interval's own width (in any of k, k_s, b)."""
    for q in QUANTITIES:
        lo, hi = row["ci"][q]
        truth, width = row["truth"][q], hi - lo
        if truth < lo - width or truth > hi + width:
            return True
    return False


def table(rows: list, title: str) -> list[str]:
    ok = [r for r in rows if r["result"] is not None]
    lines = [f"## {title}: {len(ok)} trials analysed, {len(rows) - len(ok)} refused", "",
             "| zeta band | push | trials | well determined | all: k, k_s, b covered | well determined: k, k_s, b "
             "covered | well determined, missed by over the width |", "| --- | --- | ---: | ---: | --- | --- | ---: |"]
    groups = [(band_name(lo, hi), push, [r for r in ok if lo <= r["zeta"] < hi and r["push"] == push])
              for lo, hi in BANDS for push in (False, True)]
    groups += [(band_name(lo, hi), "either", [r for r in ok if lo <= r["zeta"] < hi]) for lo, hi in BANDS]
    groups.append(("all", "either", ok))
    for name, push, items in groups:
        well = [r for r in items if r["well"]]
        lines.append(f"| {name} | {push if isinstance(push, str) else ('push' if push else 'none')} | {len(items)} | "
                     f"{len(well)} | " + ", ".join(coverage_text([covered(r, q) for r in items]) for q in QUANTITIES)
                     + " | " + ", ".join(coverage_text([covered(r, q) for r in well]) for q in QUANTITIES)
                     + f" | {sum(gross_miss(r) for r in well)} |")
    slow = [r for r in ok if r["slow"]]
    narrowed = [r for r in ok if r["narrowed"]]
    slow_narrower = [r for r in ok if r.get("slow_narrower")]
    lines += ["", f"slow-error model switched on in {len(slow)} of {len(ok)} trials "
                  f"({100 * len(slow) / max(len(ok), 1):.0f} %; every world here has white noise); its own interval "
                  f"narrower than the white model's in {len(slow_narrower)} of them; a reported interval narrower "
                  f"than the white model's in {len(narrowed)}",
              f"the angle's distortion (an error tied to theta) allowed for in {sum(r['distortion'] for r in ok)} of "
              f"{len(ok)} trials"]
    if ok:
        lines.append(f"analysis time per trial: median {np.median([r['seconds'] for r in ok]):.2f} s")
    reasons = [r["reason"] for r in rows if r["result"] is None]
    lines += [f"refused ({reasons.count(reason)}): {reason}" for reason in sorted(set(reasons))]
    return lines + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200, help="scenes analysed from angle records")
    parser.add_argument("--pixel-trials", type=int, default=24, help="scenes analysed from pixels")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "coverage-by-zeta.txt"))
    args = parser.parse_args()
    t0 = time.perf_counter()
    jobs = [("angle", seed) for seed in range(args.trials)] + \
        [("pixel", 100_000 + seed) for seed in range(args.pixel_trials)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(run_one, jobs, chunksize=2))
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = "?"
    lines = [f"# coverage by zeta band, {datetime.date.today().isoformat()}, code {commit}, "
             f"{len(jobs)} scenes of tests/independent_scenes.py in {time.perf_counter() - t0:.0f} s", ""]
    lines += table([r for r in rows if r["source"] == "angle"], "from angle records (3D markers, white noise)")
    if args.pixel_trials:
        lines += table([r for r in rows if r["source"] == "pixel"], "from pixels (two cameras, blur, noise, MJPG)")
    text = "\n".join(lines)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(out)


if __name__ == "__main__":
    main()
