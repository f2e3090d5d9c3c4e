"""The app window on the virtual lab, set up as `anklecam gui --simulate` does, for the live benchmarks."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def open_simulated_window(study_dir: str, *, auto_stop_s: float | None = None, subject: str | None = None,
                          render_niceness: int | None = None, replay_frames: int | None = None):
    """(window, study, lab): two realtime virtual cameras, the lab's true cameras as the calibration."""
    from PySide6.QtWidgets import QApplication

    from app.launcher import settle_garbage_collector, tune_live_process

    tune_live_process()  # as `anklecam gui` does
    QApplication.instance() or QApplication([])
    from app import qt_messages
    from app.main_window import MainWindow
    from core.geometry.calibration_io import Calibration
    from core.sim.lab import VirtualLab
    from core.sim.lab_process import ProcessLabCamera
    from core.study.store import Study

    qt_messages.install()
    study = Study(study_dir)
    lab = VirtualLab(seed=1)
    study.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras]))
    if subject:
        study.add_subject(subject, 75.0, 1.75)
    niceness = {} if render_niceness is None else {"niceness": render_niceness}
    niceness["replay_frames"] = replay_frames
    window = MainWindow([ProcessLabCamera(lab, k, **niceness) for k in range(2)], study, lab=lab,
                        auto_stop_s=auto_stop_s)
    window.resize(1500, 950)
    window.show()
    settle_garbage_collector()  # as app.launcher does
    if subject:
        window.trial.refresh_subjects(select=subject)
    return window, study, lab


class EventLoopWatch:
    """How long the GUI event loop goes without running a 10 ms timer, and where the GUI thread was when it
    was late: a watchdog thread samples the GUI thread's stack once per block of more than `report_ms`.

    gaps_s: the timer's intervals; stalls: [['file:line function', innermost first]] per block."""

    def __init__(self, report_ms: float = 40.0, on_beat=None, context=None):
        import threading
        import traceback

        from PySide6.QtCore import QTimer

        self.gaps_s: list[float] = []
        self.stalls: list[list[str]] = []
        self._last = time.perf_counter()
        self._on_beat = on_beat
        self._context = context  # () -> str: what the app was doing, recorded with each block
        self.block_contexts: list[str] = []
        self._stop = threading.Event()
        self._main = threading.main_thread().ident
        self._report_s = report_ms / 1000.0
        self._traceback = traceback
        self.blocks: list[tuple[float, float, float]] = []
        self._schedstat_path = f"/proc/self/task/{threading.get_native_id()}/schedstat"
        self._ran, self._queued = self._schedstat()
        self.timer = QTimer()
        self.timer.timeout.connect(self._beat)
        self.timer.start(10)
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _schedstat(self):
        try:
            with open(self._schedstat_path) as fh:
                ran, queued, _ = fh.read().split()
            return int(ran) / 1e6, int(queued) / 1e6
        except (OSError, ValueError):
            return 0.0, 0.0

    def _beat(self) -> None:
        now = time.perf_counter()
        gap = now - self._last
        self.gaps_s.append(gap)
        self._last = now
        ran, queued = self._schedstat()
        if gap > self._report_s:
            # Linux: how the GUI thread spent the block - on a CPU, waiting for one, or asleep (the GIL)
            self.blocks.append((1000 * gap, ran - self._ran, queued - self._queued))
            if self._context is not None:
                self.block_contexts.append(self._context())
        self._ran, self._queued = ran, queued
        if self._on_beat:
            self._on_beat()

    def _watch(self) -> None:
        seen_for = None
        while not self._stop.wait(0.005):
            last = self._last
            if time.perf_counter() - last > self._report_s and seen_for != last:
                seen_for = last
                frame = sys._current_frames().get(self._main)
                where = [f"{Path(f.filename).name}:{f.lineno} {f.name}"
                         for f in reversed(self._traceback.extract_stack(frame)[-8:])] if frame else []
                self.stalls.append(where)

    def stop(self) -> None:
        self.timer.stop()
        self._stop.set()
        self._thread.join()

    def longest_blocks(self, n: int = 8, skip_s: float = 2.0) -> list[tuple[float, float]]:
        """The n longest blocks as (ms, seconds since the watch started)."""
        gaps = np.array(self.gaps_s)
        t = np.cumsum(gaps)
        order = np.argsort(gaps)[::-1]
        return [(round(1000 * (gaps[i] - 0.010)), round(float(t[i]), 1)) for i in order if t[i] > skip_s][:n]

    def longest_block_ms(self, skip_s: float = 2.0) -> float:
        steady = np.array(self.gaps_s[int(skip_s / 0.010):])
        return float(1000 * (steady.max() - 0.010)) if steady.size else float("nan")

    def percentile_block_ms(self, q: float, skip_s: float = 2.0) -> float:
        steady = np.array(self.gaps_s[int(skip_s / 0.010):])
        return float(1000 * (np.percentile(steady, q) - 0.010)) if steady.size else float("nan")

    def block_report(self) -> str:
        """Over the blocks longer than report_ms: the GUI thread's share running, waiting for a CPU, asleep."""
        if not self.blocks:
            return "no blocks"
        b = np.array(self.blocks)
        total = b[:, 0].sum()
        ran, queued = b[:, 1].sum(), b[:, 2].sum()
        return (f"{len(b)} blocks over {self._report_s * 1000:.0f} ms: the GUI thread ran {100 * ran / total:.0f} %, "
                f"waited for a CPU {100 * queued / total:.0f} %, slept {100 * (total - ran - queued) / total:.0f} % "
                f"(asleep = waiting for the interpreter lock or the timer); its own CPU time in any one block: "
                f"max {b[:, 1].max():.0f} ms")

    def context_report(self) -> str:
        from collections import Counter

        counts = Counter(self.block_contexts)
        return ", ".join(f"{n} while {c}" for c, n in counts.most_common())

    def max_ran_ms(self) -> float:
        return float(max((b[1] for b in self.blocks), default=0.0))

    def stall_report(self, top: int = 6) -> str:
        from collections import Counter

        counts = Counter(" < ".join(where[:4]) for where in self.stalls)
        return "\n".join(f"  {n} x {where}" for where, n in counts.most_common(top))


def _probe_command(seconds: float) -> list[str]:
    code = ("import os, sys; os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen'); "
            f"sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            "from PySide6.QtCore import QEventLoop, QTimer; from PySide6.QtWidgets import QApplication; "
            "app = QApplication([]); from simulated_app import EventLoopWatch; w = EventLoopWatch(); "
            f"loop = QEventLoop(); QTimer.singleShot({int(seconds * 1000)}, loop.quit); loop.exec(); w.stop(); "
            "print(f'longest block {w.longest_block_ms(1):.0f} ms, 99.9th percentile "
            "{w.percentile_block_ms(99.9, 1):.0f} ms, 99th {w.percentile_block_ms(99, 1):.0f} ms; ' + w.block_report())")
    return [sys.executable, "-c", code]


def idle_event_loop_baseline(seconds: float = 15.0) -> str:
    """The same watch on a bare Qt event loop in a fresh process, nothing else running: what this machine's
    scheduler alone does to a 10 ms timer (on a busy or virtual machine, far from nothing)."""
    import subprocess

    out = subprocess.run(_probe_command(seconds), capture_output=True, text=True, timeout=seconds + 60)
    return out.stdout.strip() or out.stderr.strip()[-300:]


def start_scheduling_probe(seconds: float):
    """A bare Qt event loop with the same watch, in its own process, running beside the app for `seconds`:
    it needs no CPU to speak of, so its blocks are what the machine's load and scheduler alone do to a 10 ms
    timer at that time. Returns a function that waits for it and gives its figures."""
    import subprocess

    proc = subprocess.Popen(_probe_command(seconds), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result() -> str:
        out, err = proc.communicate(timeout=seconds + 120)
        return out.strip() or err.strip()[-300:]
    return result


def _cpu_s(stat_path: str) -> float:
    """utime + stime of one /proc stat file, in seconds (0 if it is gone)."""
    try:
        with open(stat_path) as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuMeter:
    """Where the machine's CPU goes: each thread of this process (named as Python or Qt knows it) and each
    child process, as a share of one core between its creation and report()."""

    WHOLE_APP = "app process, all threads (ended ones too: a finished trial's writers)"

    def __init__(self):
        self._t0 = time.monotonic()
        self._start = self._sample()

    @staticmethod
    def _names() -> dict:
        import threading

        names = {t.native_id: t.name for t in threading.enumerate()}
        names[threading.main_thread().native_id] = "GUI"
        return names

    def _sample(self) -> dict:
        import multiprocessing

        names = self._names()
        out = {}
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/comm") as fh:
                    comm = fh.read().strip()
            except OSError:
                continue
            name = names.get(int(tid), comm)
            out[f"thread {name}"] = out.get(f"thread {name}", 0.0) + _cpu_s(f"/proc/self/task/{tid}/stat")
        for child in multiprocessing.active_children():
            out[f"process {child.name}"] = _cpu_s(f"/proc/{child.pid}/stat")
        out[CpuMeter.WHOLE_APP] = _cpu_s("/proc/self/stat")
        return out

    def report(self, min_percent: float = 1.0) -> str:
        elapsed = time.monotonic() - self._t0
        now = self._sample()
        shares = {k: 100 * (v - self._start.get(k, 0.0)) / elapsed for k, v in now.items()}
        total = shares[self.WHOLE_APP] + sum(v for k, v in shares.items() if k.startswith("process "))
        rows = [f"{v:5.1f} % {k}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]) if v >= min_percent]
        return f"CPU, % of one core (all: {total:.0f} % of the 2 cores' 200 %):\n  " + "\n  ".join(rows)
