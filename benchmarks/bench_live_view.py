"""Live view on the virtual lab: the app window with both simulated cameras at 2 x 30 fps for a while.
Prints per camera the delivered frame rate and the frames lost (exposures skipped because processing fell
behind), and the GUI thread's time per frame and its longest block. Offscreen Qt; the machine's 2 cores are
shared by both capture threads, the renderer of the virtual cameras and the GUI.
Run: .venv/bin/python benchmarks/bench_live_view.py [seconds]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")

import numpy as np  # noqa: E402
from PySide6.QtCore import QEventLoop, QTimer  # noqa: E402


def main(seconds: float = 20.0) -> None:
    from simulated_app import open_simulated_window

    with tempfile.TemporaryDirectory() as d:
        window, study, lab = open_simulated_window(d)
        gui_times, stamps = [], [[], []]
        on_frame, refresh = window._on_frame, window._refresh

        def timed_frame(frame, fix):
            t0 = time.perf_counter()
            on_frame(frame, fix)
            gui_times.append(time.perf_counter() - t0)
            stamps[frame.camera_id].append(frame.t_capture_s)

        def timed_refresh():
            t0 = time.perf_counter()
            refresh()
            gui_times.append(time.perf_counter() - t0)

        for cam in window.cameras:
            cam.worker.frame_captured.disconnect()
            cam.worker.frame_captured.connect(timed_frame)
        window.timer.timeout.disconnect()
        window.timer.timeout.connect(timed_refresh)
        # the event loop's longest gap: a timer that should fire every 10 ms
        gaps, last = [], [time.perf_counter()]

        def beat():
            now = time.perf_counter()
            gaps.append(now - last[0])
            last[0] = now
        heart = QTimer()
        heart.timeout.connect(beat)
        heart.start(10)
        loop = QEventLoop()
        QTimer.singleShot(int(1000 * seconds), loop.quit)
        loop.exec()
        heart.stop()
        window.shutdown()
        study.close()
    for k in range(2):
        t = np.array(stamps[k][30:])  # after the first second
        dt = np.diff(t)
        lost = int(np.sum(np.maximum(np.round(dt * 30.0) - 1, 0)))
        print(f"camera {k}: {len(t) / (t[-1] - t[0]):.1f} fps delivered, {lost} frames lost of "
              f"{len(t) + lost} ({100 * lost / (len(t) + lost):.1f} %)")
    g = np.array(gui_times) * 1000
    steady = gaps[200:]  # after the first 2 s (window shown, backgrounds rendered)
    if os.environ.get("BENCH_VERBOSE"):
        order = np.argsort(steady)[::-1][:8]
        print("longest gaps (ms at beat):", [(round(1000 * steady[i]), int(i)) for i in order])
    print(f"GUI thread: median {np.median(g):.2f} ms per handler call, 99th percentile {np.percentile(g, 99):.1f} ms; "
          f"event loop longest block {1000 * (max(steady) - 0.010):.0f} ms after start-up (target under 50 ms)")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
