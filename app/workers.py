"""Background jobs for the GUI (analysis of a trial, calibration fit): a worker object on a QThread, with
past-tense signals. The science is in core; these only carry it off the GUI thread.

Heavy jobs go one step further, to `AnalysisProcess`: one worker process at a lower CPU priority. A trial's
analysis is seconds of Python; on the GUI's process it would hold the interpreter lock against the capture
threads, and at normal priority it would take the CPU from them on a 2-core machine. The QThread then only
waits for the process's answer.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from PySide6.QtCore import QObject, Qt, QThread, Signal, Slot

from app.capture import LIVE_THREADS
from core.processes import children_ignore_interrupts, exit_with_parent, ignore_interrupts
from core.errors import AnalysisError, AnkleCamError


class Job(QObject):
    """Runs fn() once on its thread; emits job_finished(result) or job_failed(message)."""

    job_finished = Signal(object)
    job_failed = Signal(str)

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    @Slot()
    def run(self) -> None:
        try:
            result = self.fn()
        except AnkleCamError as exc:
            self.job_failed.emit(str(exc))
        except (ValueError, RuntimeError, OSError, ArithmeticError) as exc:  # a bug or a bad file: say so
            self.job_failed.emit(f"{type(exc).__name__}: {exc}")
        else:
            self.job_finished.emit(result)


class JobThread:
    """One Job on its own QThread; the thread ends when the job does."""

    def __init__(self, fn, name: str = "job"):
        self.thread = QThread()
        LIVE_THREADS.add(self.thread)
        self.thread.setObjectName(name)
        self.job = Job(fn)
        self.job.moveToThread(self.thread)
        self.thread.started.connect(self.job.run)
        self.job.job_finished.connect(self.thread.quit, Qt.DirectConnection)
        self.job.job_failed.connect(self.thread.quit, Qt.DirectConnection)

    def start(self) -> None:
        self.thread.start()

    def wait(self, timeout_ms: int = 60000) -> bool:
        return self.thread.wait(timeout_ms)


ANALYSIS_NICENESS = 19  # the lowest: an analysis may take longer, the live view must not stutter


_PROGRESS = None  # in the worker process: where report_progress puts what it is doing


def report_progress(text: str) -> None:
    """From a job in the worker process: tell the GUI which stage it is at (AnalysisProcess.progress_text)."""
    if _PROGRESS is not None:
        try:
            _PROGRESS.put_nowait(text)
        except (OSError, ValueError):  # the GUI went away: nobody to tell
            pass


def calibrate_with_progress(views, rig, **kwargs):
    """core.geometry.rig_calibration.calibrate_from_images in the worker, saying each stage."""
    from core.geometry.rig_calibration import calibrate_from_images

    return calibrate_from_images(views, rig, progress=report_progress, **kwargs)


def _lower_priority_and_warm_up(progress=None, app_pid: int | None = None) -> None:
    global _PROGRESS
    _PROGRESS = progress
    ignore_interrupts()
    exit_with_parent(app_pid=app_pid)  # a forkserver's worker: its parent is the server, which outlives the app
    if hasattr(os, "nice"):
        os.nice(ANALYSIS_NICENESS)
    import core.geometry.rig_calibration  # noqa: F401  (imports paid once, at start-up, not by the first trial)
    from core.analysis.video_analysis import warm_up

    warm_up()


def _ready() -> bool:
    return True


# imported once by the forkserver that forks the analysis workers, so a worker (a replacement for one that died,
# each GUI session's after the first) is ready in 0.45 s, loading its kernels, instead of 1.3-1.5 s
WORKER_PRELOAD = ("core.geometry.rig_calibration", "core.analysis.video_analysis")


def _worker_context():
    """multiprocessing's forkserver (Linux, macOS): each worker forks from a process that has imported
    WORKER_PRELOAD and nothing of the GUI (no Qt, no threads), the same as a spawned one but already
    imported. Windows has no forkserver: a worker is spawned and imports them itself."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    context = mp.get_context("forkserver")
    context.set_forkserver_preload(list(WORKER_PRELOAD))
    return context


class AnalysisProcess(Executor):
    """One worker process for heavy jobs, started (and warmed up) ahead of the first one.

    call(fn, *args, **kwargs) blocks until fn's result comes back (call it from a JobThread); fn and its
    arguments must pickle. A worker that dies is replaced on the next call, and the call that lost it fails
    with an AnalysisError that says the recorded files are kept. As an Executor (`submit`) it runs a batch
    (core.study.batch) one trial after another at the same low priority."""

    def __init__(self):
        self._pool: ProcessPoolExecutor | None = None
        self._progress = None

    def start(self) -> None:
        if self._pool is None:
            context = _worker_context()
            self._progress = context.Queue()
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=context,
                                             initializer=_lower_priority_and_warm_up,
                                             initargs=(self._progress, os.getpid()))
            with children_ignore_interrupts():
                self._pool.submit(_ready)  # start the worker now

    def call(self, fn, *args, **kwargs):
        self.start()
        try:
            return self._pool.submit(fn, *args, **kwargs).result()
        except BrokenProcessPool as exc:
            self._pool = None
            raise AnalysisError("the analysis process stopped unexpectedly; the recorded videos are kept, "
                                "re-analyse the trial (anklecam reanalyze --study DIR)") from exc

    def submit(self, fn, /, *args, **kwargs) -> Future:
        self.start()
        try:
            return self._pool.submit(fn, *args, **kwargs)
        except BrokenProcessPool:  # the worker died since: a new one takes this job
            self._pool = None
            self.start()
            return self._pool.submit(fn, *args, **kwargs)

    def progress_text(self) -> str | None:
        """The latest stage a job reported (report_progress), or None when none came since the last call."""
        text = None
        while self._progress is not None:
            try:
                text = self._progress.get_nowait()
            except (queue.Empty, OSError, ValueError):
                break
        return text

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = True) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._progress is not None:
            self._progress.close()
            self._progress = None


class Jobs:
    """The window's background jobs: the one analysis process and the threads that wait on it. Presenters,
    the wizard and the settings dialog start their jobs here; shutdown waits for them all."""

    def __init__(self):
        self.analysis_process = AnalysisProcess()
        self.analysis_process.start()
        self._threads: list[JobThread] = []

    def start(self, job: JobThread) -> JobThread:
        self._threads = [j for j in self._threads if j.thread.isRunning()]  # finished jobs need no keeping
        self._threads.append(job)
        job.start()
        return job

    def in_process(self, fn, *args, name: str = "job", finished=None, failed=None) -> JobThread:
        """fn(*args) in the analysis process, waited on by a thread of its own; finished(result) and
        failed(message) are called on the thread that owns their object (a bound method of a widget: the GUI's)."""
        process = self.analysis_process
        job = JobThread(lambda: process.call(fn, *args), name)
        if finished is not None:
            job.job.job_finished.connect(finished)
        if failed is not None:
            job.job.job_failed.connect(failed)
        return self.start(job)

    def shutdown(self) -> None:
        for job in self._threads:
            job.wait()
        self.analysis_process.shutdown()
