"""A busy machine (issue 34, item 2): the app on the virtual lab at 2 x 30 fps recording a trial while 0, 1
and 2 CPU-bound processes run beside it, on this 2-core machine. Prints per hog count and camera the frames
missing from the recording (gaps in its timestamps) per minute, split by cause: not rendered in time by the
virtual camera, lost by the reader (the driver's buffers overflowed), dropped by the recorder; and the frames
whose markers were found later from the video instead of live. Twice: with cameras that cost the host nothing,
as webcams (the virtual lab's frames rendered once and replayed on each camera's own clock: the app's capture
path alone), and with the virtual lab rendering every frame at its usual low priority (what `make run` does). The figures of one run are comparable with
each other; the machine is shared, so absolute ones vary from run to run.
Run: .venv/bin/python benchmarks/bench_busy_machine.py [seconds per recording, default 40] [replayed]
(replayed: the webcam-like cameras only)
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from PySide6.QtCore import QEventLoop, QTimer  # noqa: E402

# CPU-bound, and gone once the benchmark is (killed or not)
HOG = ("import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n    for _ in range(1_000_000):\n"
       "        pass\n")


def _wait(seconds: float) -> None:
    loop = QEventLoop()
    QTimer.singleShot(int(1000 * seconds), loop.quit)
    loop.exec()


def _missing_in_recording(path: Path, fps: float) -> tuple[int, int]:
    """(frames recorded, frames missing between them) from a video's timestamp sidecar."""
    from core.capture.camera import read_timestamps

    _, t = read_timestamps(path)
    dt = np.diff(t)
    return len(t), int(np.sum(np.maximum(np.round(dt * fps) - 1, 0)))


def record_with_hogs(window, study, hogs: int, seconds: float) -> list[dict]:
    from core.study.session import State

    deadline = time.monotonic() + 300
    while window.service.state == State.ANALYSING and time.monotonic() < deadline:  # the trial before
        _wait(0.5)
    procs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(hogs)]
    try:
        _wait(3.0)  # the hogs under way
        before = [(cam.worker.source.frames_lost, cam.worker.source.simulator_skipped, cam.worker.detections_skipped)
                  for cam in window.rig.threads]
        window.trial.arm()
        window.trial.start_recording()
        if window.service.state != State.RECORDING:
            raise SystemExit(f"the trial did not start: {window.trial.message.text()}")
        trial_id = window.service.trial.id
        deadline = time.monotonic() + seconds + 30
        while window.service.state == State.RECORDING and time.monotonic() < deadline:
            _wait(0.5)
        after = [(cam.worker.source.frames_lost, cam.worker.source.simulator_skipped, cam.worker.detections_skipped)
                 for cam in window.rig.threads]
        trial = study.trial(trial_id)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    rows = []
    for k in range(2):
        recorded, missing = _missing_in_recording(Path(trial.path) / f"cam{k}.avi.timestamps.csv", 30.0)
        rows.append({"camera": k, "recorded": recorded, "missing": missing,
                     "reader_lost": after[k][0] - before[k][0], "not_rendered": after[k][1] - before[k][1],
                     "markers_later": after[k][2] - before[k][2], "recorder_dropped": trial.drops[k]})
    return rows


REPLAY_FRAMES = 90  # 3 s of each camera rendered once, then delivered on its clock at no cost (a webcam)


def main(seconds: float = 40.0, only: str = "") -> None:
    from simulated_app import open_simulated_window

    from core.sim.lab_process import RENDER_NICENESS
    from core.study.session import State

    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start; {seconds:g} s recorded "
          "per row; frames per minute")
    print("cameras            hogs camera  recorded  missing  (not rendered  reader lost  recorder dropped)  "
          "markers found later")
    for name, kw in (("replayed", {"replay_frames": REPLAY_FRAMES}),
                     (f"rendered, nice {RENDER_NICENESS}", {})):
        if only and not name.startswith(only):
            continue
        with tempfile.TemporaryDirectory() as d:
            window, study, _ = open_simulated_window(d, auto_stop_s=seconds, subject="B01", **kw)
            try:
                deadline = time.monotonic() + 300
                while not all(n is not None for n in window.rig.newest) and time.monotonic() < deadline:
                    _wait(0.5)  # the cameras under way
                _wait(3.0)
                for hogs in (0, 1, 2):
                    for r in record_with_hogs(window, study, hogs, seconds):
                        per_min = 60.0 / seconds
                        print(f"{name:18s} {hogs:4d} {r['camera']:6d} {r['recorded']:9d} "
                              f"{r['missing'] * per_min:8.1f}  ({r['not_rendered'] * per_min:12.1f} "
                              f"{r['reader_lost'] * per_min:12.1f} {r['recorder_dropped'] * per_min:17.1f})  "
                              f"{r['markers_later'] * per_min:10.1f}", flush=True)
                deadline = time.monotonic() + 300
                while window.service.state == State.ANALYSING and time.monotonic() < deadline:
                    _wait(0.5)  # the last trial filed before the study closes
            finally:
                window.shutdown()
                study.close()
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 40.0, sys.argv[2] if len(sys.argv) > 2 else "")
