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


def rss_mb(pid="self") -> float:
    with open(f"/proc/{pid}/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2 ** 20


def children_rss_mb() -> dict:
    """The app's own child processes (the two virtual cameras, the analysis worker): {name: MB}."""
    import multiprocessing

    return {p.name: rss_mb(p.pid) for p in multiprocessing.active_children()}


def main(minutes: float = 10.0) -> None:
    from core.study.session import State
    from simulated_app import (CpuMeter, EventLoopWatch, idle_event_loop_baseline, open_simulated_window,
                               start_scheduling_probe)

    with tempfile.TemporaryDirectory() as d:
        window, study, lab = open_simulated_window(d, auto_stop_s=15.0, subject="SOAK")
        stamps = [[], []]
        for cam in window.rig.threads:
            cam.worker.frame_captured.connect(lambda f, fix: stamps[f.camera_id].append(f.t_capture_s))
        def keep_recording():
            if window.service.state in (State.IDLE, State.DONE, State.FAILED):
                window.trial.arm()
                window.trial.start_recording()
        # the probe's own start-up (an interpreter and Qt) must not fall into the measured minutes either
        probe = start_scheduling_probe(60.0 * minutes + 5.0)
        loop = QEventLoop()
        QTimer.singleShot(5000, loop.quit)  # start-up: the camera and analysis processes come up
        loop.exec()
        rss0, kids0 = rss_mb(), children_rss_mb()
        lost0 = [cam.worker.source.frames_lost for cam in window.rig.threads]
        skipped0 = [cam.worker.source.simulator_skipped for cam in window.rig.threads]
        n0 = [len(s) for s in stamps]
        cpu = CpuMeter()
        watch = EventLoopWatch(on_beat=keep_recording,
                               context=lambda: window.service.state.name.lower())
        loop = QEventLoop()
        QTimer.singleShot(int(60000 * minutes), loop.quit)
        loop.exec()
        rss1, kids1 = rss_mb(), children_rss_mb()
        cpu_figures = cpu.report()
        watch.stop()
        reader_lost = [cam.worker.source.frames_lost - lost0[k] for k, cam in enumerate(window.rig.threads)]
        probe_figures = probe()
        skipped = [cam.worker.source.simulator_skipped - skipped0[k] for k, cam in enumerate(window.rig.threads)]
        trials = study.trials("SOAK")
        rec_drops = sum(sum(t.drops) for t in trials)
        window.shutdown()
        study.close()
    for k in range(2):
        t = np.array(stamps[k][n0[k]:])  # the soak proper, after start-up
        gaps = int(np.sum(np.maximum(np.round(np.diff(t) * 30.0) - 1, 0)))
        print(f"camera {k}: {len(t)} frames; {reader_lost[k]} lost to processing (the reader fell behind the "
              f"driver's buffer), {skipped[k]} not rendered in time by the simulated camera; {gaps} missing in "
              f"the timestamps ({100 * gaps / (len(t) + gaps):.2f} %)")
    print(f"{len(trials)} trials recorded and analysed ({sum(t.state == 'done' for t in trials)} with an "
          f"estimate); {rec_drops} frames dropped by the recording queues")
    for t in trials:
        if t.state != "done":
            why = (t.result.error if t.result else None) or t.reason or 'no reason stored'
            print(f"  trial {t.number}: {t.state} ({why})")
    print(f"memory: {rss0:.0f} MB after start-up, {rss1:.0f} MB at the end (growth {rss1 - rss0:+.0f} MB; target < 50)")
    for name in kids1:
        print(f"  child {name}: {kids0.get(name, float('nan')):.0f} -> {kids1[name]:.0f} MB")
    print(f"event loop: longest block {watch.longest_block_ms(0):.0f} ms, 99.9th percentile "
          f"{watch.percentile_block_ms(99.9, 0):.0f} ms, 99th {watch.percentile_block_ms(99, 0):.0f} ms "
          f"(target: never over 50 ms)")
    print("longest blocks (ms, at s):", watch.longest_blocks(8, skip_s=0))
    print(watch.block_report())
    print("blocks over 40 ms by what the app was doing:", watch.context_report())
    print(cpu_figures)
    print("a bare Qt event loop in its own process beside the app, same minutes:", probe_figures)
    print("the same measure on an idle Qt event loop, right after:", idle_event_loop_baseline())
    if watch.stalls:
        print("where the GUI thread was during blocks over 40 ms:\n" + watch.stall_report(10))


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
