"""What a clinician waits for (issue 32's targets, 2 cores): the result on screen after the recording stops
(<= 1.5 s for the virtual lab's trial), Analyse again (<= 2 s), Export CSV (<= 1 s), Export PDF and Print (<= 3 s
each) for a subject with 12 accepted trials, the pooled estimate kept with the study (fitted when a trial is
accepted, rejected or analysed again, never on export).

The result's wait is what the analysis process does after the stop: the trial's live marker fixes to the filed
result (triangulation, the estimate with its intervals, the EKF cross-check, frames.csv, result.json); the trial
folder's PNG plots are drawn after the result is on screen and printed apart.
Absolute times on a shared machine drift, so every figure is printed beside a fixed reference workload measured
interleaved in the same run, with the ratio; medians over --runs runs. The figures are also written to
docs/benchmarks/clinician-waits.txt, dated.

    python benchmarks/bench_clinician_waits.py [--runs 5] [--trials 12]
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from core.analysis.video_analysis import analyse_tracks, track_video, write_trial, write_trial_plots
from core.geometry.calibration_io import Calibration
from core.sim.lab import SubjectSpec, VirtualLab, record_trial
from core.study.report_pdf import report_page_images, write_report_of_study
from core.study.store import Study
from core.study.trials import write_report_drawing
from core.study.subject_stats import pooled_for_subject

TARGETS_S = {"result after the stop": 1.5, "Analyse again": 2.0, "Export CSV": 1.0, "Export PDF": 3.0,
             "Print": 3.0}


def reference_s() -> float:
    """A fixed CPU workload (numpy and Python, single-threaded), to read the other figures against."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(180, 180))
    t0 = time.perf_counter()
    for _ in range(20):
        a = np.linalg.qr(a)[0] + 1e-3
    sum(i * i for i in range(200_000))
    return time.perf_counter() - t0


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def record(seed: int, folder: Path):
    """One virtual-lab trial: its calibration (the lab's true cameras) and its two marker tracks, as the live view
    found them while recording (here: tracked once from the recorded videos)."""
    lab = VirtualLab(subject=SubjectSpec(duration_s=14.0, k=950.0 + 20 * seed, zeta=0.35 + 0.03 * seed), seed=seed)
    cal = Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras])
    videos, _ = record_trial(lab, folder)
    return cal, [track_video(v, k) for k, v in enumerate(videos)]


def file_trials(study: Study, analysis, n: int) -> None:
    for _ in range(n):
        trial = study.new_trial("B12", calibration_id=None, simulated=True)
        out = Path(trial.path) / "result"
        write_trial(analysis, out, plots=False)
        write_report_drawing(analysis, out)  # the app's plots job, once the result is on screen
        study.add_result(trial.id, {**analysis.summary(), "result_dir": "result"}, calibration_id=None)
        study.review_trial(trial.id, accepted=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--trials", type=int, default=12)
    args = parser.parse_args()
    figures: dict[str, list[float]] = {name: [] for name in TARGETS_S}
    refs: list[float] = []
    plots: list[float] = []  # the trial folder's PNGs, drawn after the result is on screen
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        recordings = [record(seed, (d / f"rec{seed}").resolve()) for seed in (1, 2, 3)]
        study = Study(d / "study")
        study.add_subject("B12", 75.0, 1.75)
        analyses = [analyse_tracks(cal, tracks, mass_kg=75.0) for cal, tracks in recordings]
        for k in range(args.trials):
            file_trials(study, analyses[k % len(analyses)], 1)
        t_pooled = timed(lambda: pooled_for_subject(study, "B12"))  # the analysis process's, after an accept
        study.close()
        cal, tracks = recordings[0]
        for run in range(args.runs):
            refs.append(reference_s())

            def result_after_stop():  # what the analysis process does before the result is on screen
                analysis = analyse_tracks(cal, tracks, mass_kg=75.0)
                write_trial(analysis, d / f"result-{run}", plots=False)
                done.append(analysis)

            done: list = []
            figures["result after the stop"].append(timed(result_after_stop))
            figures["Analyse again"].append(timed(result_after_stop))  # the same data, the same work
            plots.append(timed(lambda: write_trial_plots(done[-1], d / f"result-{run}")))
            figures["Export CSV"].append(timed(
                lambda: write_report_of_study(d / "study", "B12", d / "r.csv", "csv")))
            figures["Export PDF"].append(timed(
                lambda: write_report_of_study(d / "study", "B12", d / "r.pdf", "pdf")))
            figures["Print"].append(timed(lambda: report_page_images(d / "study", "B12")))
    ref = statistics.median(refs)
    lines = [f"# clinician waits, {datetime.date.today().isoformat()}, {os.cpu_count()} cores, medians of "
             f"{args.runs} runs; a subject with {args.trials} accepted trials; reference workload {ref:.3f} s",
             f"{'wait':28s} {'median s':>9s} {'target s':>9s} {'x reference':>12s}  verdict"]
    for name, values in figures.items():
        median = statistics.median(values)
        verdict = "met" if median <= TARGETS_S[name] else "NOT met"
        lines.append(f"{name:28s} {median:9.2f} {TARGETS_S[name]:9.1f} {median / ref:12.1f}  {verdict}")
    lines.append(f"{'PNG plots (after the result)':28s} {statistics.median(plots):9.2f} {'-':>9s} "
                 f"{statistics.median(plots) / ref:12.1f}  drawn in the analysis process once the result is shown")
    lines.append(f"{'pooled fit (once)':28s} {t_pooled:9.2f} {'-':>9s} {t_pooled / ref:12.1f}  "
                 "in the analysis process after an accept; kept with the study, not on export")
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).resolve().parent.parent / "docs" / "benchmarks" / "clinician-waits.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
