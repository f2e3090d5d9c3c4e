"""Guidance before the release (issue 34, item 7): what makes a virtual-lab trial poorly determined, and whether
pushing further helps, on rendered trials (two MJPG videos, the app's own analysis).

Subjects are drawn with damping ratios across 0.3-1.1 (stratified, before the drawn push moves k) and marker
noise 1-2 x PERSON_LIKE's. Each is recorded at its drawn push (PERSON_LIKE's push factor), then pushed twice as
far (at most MAX_PUSH_RAD) with its stiffness following the amplitude as PERSON_LIKE has it (k ~ push^-0.15, b
unchanged: Loram et al. 2007), and pushed twice as far with k unchanged (a linear subject, the model's assumption). Prints per trial the true
zeta, the hold's jitter sigma (read live, core.analysis.hold_reading) and the release amplitude A, and the
larger relative 95 % half-width w of b and k_s; then how well log zeta and log(sigma / A) each explain log w (the
guidance's model said w = C sigma / A), and the share poorly determined (w > 0.25, an open interval or no
estimate) in each arm, with exact 95 % intervals.

    .venv/bin/python benchmarks/bench_release_guidance.py [--subjects 12] [--jobs 2]
    .venv/bin/python benchmarks/bench_release_guidance.py --angle-records 240

--angle-records N: the exploration, on N cheap trials (the virtual subject's angle and its markers' motion on
the body sampled at 30 fps, no rendering, the same analysis): every factor drawn at random (zeta 0.25-1.2, push
0.35-1.8 x 0.1 rad with k fixed, marker noise 1-4 x PERSON_LIKE's, the subject's own torque after the release
0-60 N m held 0.15-0.4 s, 8-20 s recorded), then how much of log w each explains, and the share poorly
determined by zeta.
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
ZETA_RANGE = (0.3, 1.1)
NOISE_RANGE = (1.0, 2.0)  # marker noise, times PERSON_LIKE's
ARMS = ("drawn push", "2 x, k falls", "2 x, k fixed")
POORLY = 0.25  # core.analysis.release.POORLY_DETERMINED_HALF_WIDTH


def relative_half_width(trial: dict) -> float:
    """The larger relative 95 % half-width of b and k_s of a trial's summary: inf when an interval is open, NaN
    when the trial has no estimate."""
    widths = []
    for key in ("b", "k_s"):
        value, ci = trial.get(key), trial.get(f"{key}_ci95")
        if value is None or not ci or not math.isfinite(value) or value <= 0 or any(math.isnan(v) for v in ci):
            return float("nan")
        widths.append((ci[1] - ci[0]) / 2 / value if all(math.isfinite(v) for v in ci) else math.inf)
    return max(widths)


def true_zeta(spec) -> float:
    from core.analysis.pendulum import inertia_from_mass

    k_s = spec.k - spec.mass_kg * 9.81 * spec.h_m
    return spec.damping() / (2 * math.sqrt(inertia_from_mass(spec.mass_kg, spec.h_m) * k_s))


def _variation(noise_factor: float):
    from core.sim.lab import PERSON_LIKE

    f = noise_factor
    return replace(PERSON_LIKE, cog_white_mm=f * PERSON_LIKE.cog_white_mm, cog_slow_mm=f * PERSON_LIKE.cog_slow_mm,
                   ankle_white_mm=f * PERSON_LIKE.ankle_white_mm, ankle_slow_mm=f * PERSON_LIKE.ankle_slow_mm)


def record_and_measure(spec, seed: int, folder: Path, variation) -> dict:
    """One rendered trial: w, poorly, A (rad) and the hold's jitter sigma (rad) read from the angle before the
    release as the live panel reads it."""
    from core.analysis.hold_reading import hold_reading
    from core.analysis.video_analysis import analyse_videos
    from core.geometry.calibration_io import Calibration
    from core.sim.lab import VirtualLab, record_trial

    lab = VirtualLab(subject=spec, seed=seed, variation=variation)
    calibration = Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras])
    folder.mkdir(parents=True, exist_ok=True)
    videos, _ = record_trial(lab, folder, duration_s=spec.duration_s)
    analysis = analyse_videos(calibration, videos, mass_kg=spec.mass_kg, out_dir=folder, plots=False)
    out = {"zeta": true_zeta(spec), "push_rad": spec.push_rad, "w": math.nan, "poorly": True, "A": math.nan,
           "sigma": math.nan}
    t = np.asarray(analysis.t_s, float)
    theta = analysis.measured_theta_rad()
    if theta is not None and t.size:
        before = t < t[0] + spec.t_release_s - 0.15
        out["sigma"] = hold_reading(t[before], np.asarray(theta, float)[before], t_start_s=float(t[0])).noise_rad
    if analysis.result is not None:
        d = analysis.summary()
        out.update(w=relative_half_width(d), poorly=bool(d.get("poorly_determined")),
                   A=math.radians(d["release_amplitude_deg"]) if d.get("release_amplitude_deg") else math.nan)
    return out


def run_subject(subject: int, n_subjects: int, work: str) -> dict:
    from core.sim.lab import PERSON_LIKE, SubjectSpec, varied_subject

    rng = np.random.default_rng([2034, 7, subject])
    lo, hi = ZETA_RANGE
    zeta = lo + (hi - lo) * (subject + rng.uniform()) / n_subjects  # stratified over the range
    noise = float(rng.uniform(*NOISE_RANGE))
    base = SubjectSpec(mass_kg=float(rng.uniform(60, 90)), h_m=float(rng.uniform(0.9, 1.1)),
                       k=float(rng.uniform(900, 1300)), zeta=zeta, duration_s=DURATION_S)
    variation = _variation(noise)
    spec = varied_subject(base, variation, rng)
    factor = min(2.0, MAX_PUSH_RAD / spec.push_rad)
    mgh = spec.mass_kg * 9.81 * spec.h_m
    specs = {"drawn push": spec,
             "2 x, k falls": replace(spec, push_rad=spec.push_rad * factor,
                                     k=max(spec.k * factor ** PERSON_LIKE.k_amplitude_exponent, 1.2 * mgh)),
             "2 x, k fixed": replace(spec, push_rad=spec.push_rad * factor)}
    t0 = time.perf_counter()
    row = {"subject": subject, "noise_factor": noise}
    for i, arm in enumerate(ARMS):
        row[arm] = record_and_measure(specs[arm], 100 * subject + 1, Path(work) / f"s{subject}-{i}", variation)
    row["seconds"] = time.perf_counter() - t0
    parts = [f"{arm}: push {math.degrees(r['push_rad']):.1f} deg, zeta {r['zeta']:.2f}, w {r['w']:.2f}"
             for arm, r in ((a, row[a]) for a in ARMS)]
    print(f"subject {subject} (noise {noise:.1f} x, sigma {math.degrees(row[ARMS[0]]['sigma']):.3f} deg): "
          f"{'; '.join(parts)} [{row['seconds']:.0f} s]", flush=True)
    return row


def share_text(k: int, n: int) -> str:
    lo = scipy.stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
    hi = scipy.stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return f"{k}/{n} = {100 * k / n:.0f} % (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"


def r_squared(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(R^2, slope) of the least-squares line of y on x."""
    slope, intercept = np.polyfit(x, y, 1)
    return 1.0 - np.var(y - slope * x - intercept) / np.var(y), float(slope)


def angle_record_trial(spec, variation, seed: int, fps: float = 30.0) -> dict:
    """A trial without rendering: the subject's angle (SubjectMotion) and the markers' motion on the body sampled
    at fps, analysed as a recording's markers are."""
    from core.analysis.hold_reading import hold_reading
    from core.analysis.trial import analyse_markers
    from core.errors import AnkleCamError
    from core.sim.lab import SIM_RATE_HZ, SubjectMotion, marker_positions
    from core.sway.angle import sway_angle

    motion = SubjectMotion(spec, seed=seed, variation=variation)
    t = np.arange(0.0, spec.duration_s, 1.0 / fps)
    ankle, cog = marker_positions(spec, motion.theta_at(t))
    i = np.clip(np.round(t * SIM_RATE_HZ).astype(int), 0, motion.t_s.size - 1)
    ankle, cog = ankle + motion.marker_noise_mm[i, 0], cog + motion.marker_noise_mm[i, 1]
    before = t < spec.t_release_s - 0.15
    sigma = hold_reading(t[before], sway_angle(ankle, cog).theta_rad[before], t_start_s=0.0).noise_rad
    try:
        d = analyse_markers(t, ankle, cog, mass_kg=spec.mass_kg).as_dict()
    except AnkleCamError:
        return {"w": math.inf, "poorly": True, "sigma": sigma}
    return {"w": relative_half_width(d), "poorly": bool(d.get("poorly_determined")), "sigma": sigma}


def explore_angle_records(n: int) -> None:
    from core.sim.lab import SubjectSpec

    rng = np.random.default_rng(34)
    rows = []
    t0 = time.perf_counter()
    for i in range(n):
        p = dict(zeta=rng.uniform(0.25, 1.2), push=0.1 * rng.uniform(0.35, 1.8),
                 noise=float(np.exp(rng.uniform(0, np.log(4)))), active=rng.uniform(0, 60),
                 reaction=rng.uniform(0.15, 0.4), duration=rng.uniform(8, 20), k=rng.uniform(900, 1300),
                 mass=rng.uniform(60, 90), h=rng.uniform(0.9, 1.1))
        spec = SubjectSpec(mass_kg=p["mass"], h_m=p["h"], k=p["k"], zeta=p["zeta"], push_rad=p["push"],
                           active_nm=p["active"], reaction_s=p["reaction"], duration_s=p["duration"])
        rows.append({**p, "zeta": true_zeta(spec), **angle_record_trial(spec, _variation(p["noise"]), 1000 + i)})
    print(f"{n} angle-record trials (no rendering), every factor drawn at random; {time.perf_counter() - t0:.0f} s")
    print(f"poorly determined or no estimate: {share_text(sum(r['poorly'] for r in rows), n)}")
    finite = [r for r in rows if math.isfinite(r["w"]) and r["w"] > 0 and math.isfinite(r["sigma"])]
    w = np.log([r["w"] for r in finite])
    factors = {"log zeta": np.log([r["zeta"] for r in finite]),
               "log(sigma / push)": np.log([r["sigma"] / r["push"] for r in finite]),
               "log marker noise": np.log([r["sigma"] for r in finite]),
               "log push": np.log([r["push"] for r in finite]),
               "reaction torque (N m)": np.array([r["active"] for r in finite]),
               "reaction time (s)": np.array([r["reaction"] for r in finite]),
               "log duration": np.log([r["duration"] for r in finite])}
    print(f"log w over the {len(finite)} trials with finite intervals (w: the larger relative 95 % half-width of b "
          f"and k_s), each factor alone:")
    for name, x in factors.items():
        r2, slope = r_squared(x, w)
        print(f"  {name:22s} R^2 {r2:.2f}, slope {slope:+.2f}, Spearman rho {scipy.stats.spearmanr(x, w)[0]:+.2f}")
    m = np.column_stack([np.ones_like(w)] + [factors[k] for k in ("log zeta", "log(sigma / push)",
                                                                   "reaction torque (N m)")])
    coef, *_ = np.linalg.lstsq(m, w, rcond=None)
    print(f"  log zeta, log(sigma / push) and the reaction torque together: R^2 "
          f"{1 - np.var(w - m @ coef) / np.var(w):.2f}, slopes {coef[1]:+.2f}, {coef[2]:+.2f}, {coef[3]:+.3f} per N m")
    for lo, hi in ((0.0, 0.5), (0.5, 0.7), (0.7, 0.85), (0.85, 1.0), (1.0, 9.0)):
        band = [r for r in rows if lo <= r["zeta"] < hi]
        if band:
            print(f"  zeta {lo:g}-{hi:g}: poorly {share_text(sum(r['poorly'] for r in band), len(band))}, median w "
                  f"{np.median([r['w'] for r in band]):.2f}")
    band = [r for r in rows if 0.5 <= r["zeta"] < 0.85]
    for name, key in (("sigma / push", None), ("reaction torque", "active")):
        x = np.array([r["sigma"] / r["push"] if key is None else r[key] for r in band])
        q = np.quantile(x, [1 / 3, 2 / 3])
        parts = [[r for r, v in zip(band, x) if sel(v)] for sel in (lambda v: v < q[0],
                                                                  lambda v: q[0] <= v < q[1], lambda v: v >= q[1])]
        counts = ", ".join(f"{sum(r['poorly'] for r in part)}/{len(part)}" for part in parts)
        print(f"  zeta 0.5-0.85, by {name} tertile (low, middle, high): poorly {counts}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=12)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--angle-records", type=int, default=0, help="run the exploration on this many cheap trials")
    args = parser.parse_args()
    if args.angle_records:
        explore_angle_records(args.angle_records)
        return
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as work, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(run_subject, range(args.subjects), [args.subjects] * args.subjects,
                             [work] * args.subjects))
    n = len(rows)
    print(f"\n{n} virtual subjects, zeta {ZETA_RANGE[0]:g}-{ZETA_RANGE[1]:g} (stratified), marker noise "
          f"{NOISE_RANGE[0]:g}-{NOISE_RANGE[1]:g} x PERSON_LIKE's, {DURATION_S:g} s trials, pushed further at most "
          f"{math.degrees(MAX_PUSH_RAD):.1f} deg; {time.perf_counter() - t0:.0f} s")
    for arm in ARMS:
        print(f"{arm:13s} poorly determined or no estimate: {share_text(sum(r[arm]['poorly'] for r in rows), n)}")
    for arm in ARMS[1:]:
        worse = sum(r[arm]["poorly"] and not r[ARMS[0]]["poorly"] for r in rows)
        better = sum(r[ARMS[0]]["poorly"] and not r[arm]["poorly"] for r in rows)
        wider = sum(r[arm]["w"] > r[ARMS[0]]["w"] for r in rows if math.isfinite(r[ARMS[0]]["w"]))
        dz = np.median([r[arm]["zeta"] / r[ARMS[0]]["zeta"] for r in rows])
        print(f"{arm}: well -> poorly {worse}, poorly -> well {better}, interval wider than at the drawn push in "
              f"{wider} of {n}; zeta x {dz:.2f} (median)")
    pts = [(r[a]["w"], r[a]["zeta"], r[a]["sigma"] / r[a]["A"]) for r in rows for a in ARMS
           if all(math.isfinite(v) and v > 0 for v in (r[a]["w"], r[a]["sigma"], r[a]["A"]))]
    if len(pts) >= 4:
        w, z, s = np.log(np.array(pts)).T
        r2z, slope_z = r_squared(z, w)
        r2s, slope_s = r_squared(s, w)
        both, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(w), z, s]), w, rcond=None)
        r2b = 1.0 - np.var(w - np.column_stack([np.ones_like(w), z, s]) @ both) / np.var(w)
        print(f"over {len(pts)} trials with a finite interval: log w on log zeta R^2 {r2z:.2f} (slope {slope_z:.1f}); "
              f"on log(sigma / A) R^2 {r2s:.2f} (slope {slope_s:.2f}, the guidance's model: 1); both R^2 {r2b:.2f} "
              f"(slopes {both[1]:.1f}, {both[2]:.2f}); Spearman rho of w and zeta "
              f"{scipy.stats.spearmanr(w, z)[0]:.2f}, of w and sigma / A {scipy.stats.spearmanr(w, s)[0]:.2f}")


if __name__ == "__main__":
    main()
