"""Soak: the app on the virtual lab at 2 x 30 fps for N minutes, recording trials back to back (each
analysed as usual). Prints frames lost to processing, dropped by the recording queues, memory growth and the
event loop's longest block. Run: .venv/bin/python benchmarks/soak_live.py [minutes]
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np  # noqa: E402
from PySide6.QtCore import QEventLoop, QTimer  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2 ** 20


def main(minutes: float = 10.0) -> None:
    from core.session import State
    from simulated_app import open_simulated_window

    with tempfile.TemporaryDirectory() as d:
        window, study, lab = open_simulated_window(d, auto_stop_s=15.0, subject="SOAK")
        stamps = [[], []]
        for cam in window.cameras:
            cam.worker.frame_captured.connect(lambda f, fix: stamps[f.camera_id].append(f.t_capture_s))
        gaps, last = [], [time.perf_counter()]

        def beat():
            now = time.perf_counter()
            gaps.append(now - last[0])
            last[0] = now
            if window.session.controller.state in (State.IDLE, State.DONE, State.FAILED):
                window.arm()
                window.start_recording()
        heart = QTimer()
        heart.timeout.connect(beat)
        heart.start(10)
        loop = QEventLoop()
        QTimer.singleShot(3000, loop.quit)
        loop.exec()
        rss0 = rss_mb()
        loop = QEventLoop()
        QTimer.singleShot(int(60000 * minutes), loop.quit)
        loop.exec()
        rss1 = rss_mb()
        heart.stop()
        trials = study.trials("SOAK")
        rec_drops = sum(sum(t["drops"]) for t in trials)
        window.shutdown()
        study.close()
    for k in range(2):
        t = np.array(stamps[k][90:])
        lost = int(np.sum(np.maximum(np.round(np.diff(t) * 30.0) - 1, 0)))
        print(f"camera {k}: {len(t)} frames, {lost} lost to processing ({100 * lost / (len(t) + lost):.2f} %)")
    steady = np.array(gaps[300:])
    print(f"{len(trials)} trials recorded and analysed ({sum(t['state'] == 'analysed' for t in trials)} with an "
          f"estimate); {rec_drops} frames dropped by the recording queues")
    print(f"memory: {rss0:.0f} MB after start-up, {rss1:.0f} MB at the end (growth {rss1 - rss0:+.0f} MB; target < 50)")
    print(f"event loop: longest block {1000 * (steady.max() - 0.010):.0f} ms, 99.9th percentile "
          f"{1000 * (np.percentile(steady, 99.9) - 0.010):.0f} ms (target: never over 50 ms)")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
