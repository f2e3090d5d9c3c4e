"""Offline analysis speed: frame pairs per second for two 640x480 MJPG videos (target: 300, i.e. 10x real
time at 30 fps), and the live per-pair cost (detection + triangulation + theta; target: 3 ms median).

Measured as ratios in one run: real time is 30 pairs/s. Run: .venv/bin/python benchmarks/bench_video_analysis.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from core.geometry import dlt
from core.capture.camera import VideoFileCamera
from core.sim.lab import SubjectSpec, VirtualLab, record_trial
from core.markers.detection import MarkerTracker, detect_and_track
from core.analysis.video_analysis import analyse_videos


def main() -> None:
    lab = VirtualLab(subject=SubjectSpec(duration_s=20.0), seed=1)
    cams = [c.as_dlt_camera() for c in lab.cameras]
    from core.geometry.calibration_io import Calibration
    cal = Calibration(cameras=cams)
    with tempfile.TemporaryDirectory() as d:
        videos, _ = record_trial(lab, Path(d))
        frames = []
        with VideoFileCamera(videos[0]) as cam:
            t0 = time.perf_counter()
            while (f := cam.read()) is not None:
                frames.append(f)
            decode_s = (time.perf_counter() - t0) / len(frames)
        best = None
        for _ in range(3):
            t0 = time.perf_counter()
            analysis = analyse_videos(cal, videos, mass_kg=75.0)
            wall = time.perf_counter() - t0
            best = wall if best is None else min(best, wall)
        pairs = len(analysis.t_s)
        print(f"offline: {pairs} frame pairs in {best:.2f} s = {pairs / best:.0f} pairs/s "
              f"({pairs / best / 30:.1f}x real time; target 10x); decode alone {1000 * decode_s:.2f} ms/frame")
        # live: per pair, detect + track in both images, triangulate both markers, theta; OpenCV configured as
        # in the app's GUI process (the offline analysis above ran with OpenCV's defaults, as the CLI does)
        from core.markers.detection import one_opencv_thread_per_caller

        one_opencv_thread_per_caller()
        frames1 = []
        with VideoFileCamera(videos[1]) as cam:
            while (f := cam.read()) is not None:
                frames1.append(f)
        trackers = [MarkerTracker(), MarkerTracker()]
        costs = []
        for f0, f1 in zip(frames, frames1):
            t0 = time.perf_counter()
            fixes = [detect_and_track(f.image, tr) for f, tr in zip((f0, f1), trackers)]
            pts = np.stack([fx.positions for fx in fixes])  # (C, 2, 2)
            tri = dlt.triangulate(cams, pts)  # (C, 2 markers, 2): the markers as points
            v = tri.points_3d[1] - tri.points_3d[0]
            _theta = np.arctan2(np.hypot(v[0], v[1]), v[2])
            costs.append(time.perf_counter() - t0)
        costs = np.array(costs[5:]) * 1000
        print(f"live: detection + triangulation + theta per pair: median {np.median(costs):.2f} ms, "
              f"95th percentile {np.percentile(costs, 95):.2f} ms (target: median under 3 ms; frame period 33.3 ms)")


if __name__ == "__main__":
    main()
