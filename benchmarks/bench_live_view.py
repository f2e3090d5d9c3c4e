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
    from simulated_app import EventLoopWatch, idle_event_loop_baseline, open_simulated_window

    with tempfile.TemporaryDirectory() as d:
        window, study, lab = open_simulated_window(d)
        gui_times, stamps = [], [[], []]
        on_frame, refresh = window.rig._on_frame, window._refresh

        def timed_frame(frame, fix):
            t0 = time.perf_counter()
            on_frame(frame, fix)
            gui_times.append(time.perf_counter() - t0)
            stamps[frame.camera_id].append(frame.t_capture_s)

        def timed_refresh():
            t0 = time.perf_counter()
            refresh()
            gui_times.append(time.perf_counter() - t0)

        for cam in window.rig.threads:
            cam.worker.frame_captured.disconnect()
            cam.worker.frame_captured.connect(timed_frame)
        window.timer.timeout.disconnect()
        window.timer.timeout.connect(timed_refresh)
        watch = EventLoopWatch()
        loop = QEventLoop()
        QTimer.singleShot(int(1000 * seconds), loop.quit)
        loop.exec()
        watch.stop()
        reader_lost = [cam.worker.source.frames_lost for cam in window.rig.threads]
        window.shutdown()
        study.close()
    for k in range(2):
        t = np.array(stamps[k][30:])  # after the first second
        dt = np.diff(t)
        gaps = int(np.sum(np.maximum(np.round(dt * 30.0) - 1, 0)))
        print(f"camera {k}: {len(t) / (t[-1] - t[0]):.1f} fps delivered; {reader_lost[k]} frames lost to processing "
              f"(the reader fell behind), {gaps} missing in the stamps after the first second "
              f"({100 * gaps / (len(t) + gaps):.1f} %)")
    g = np.array(gui_times) * 1000
    print(f"GUI thread: median {np.median(g):.2f} ms per handler call, 99th percentile {np.percentile(g, 99):.1f} ms; "
          f"event loop longest block {watch.longest_block_ms():.0f} ms after start-up (target under 50 ms)")
    print("longest blocks (ms, at s):", watch.longest_blocks())
    print(watch.block_report())
    print("the same measure on an idle Qt event loop, right after:", idle_event_loop_baseline())
    if watch.stalls:
        print("where the GUI thread was during blocks over 40 ms:\n" + watch.stall_report())


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
