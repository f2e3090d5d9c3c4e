"""The analysis worker process: results and our errors come back; a worker that dies is said and replaced."""

import math
import os

import pytest

from app.workers import AnalysisProcess
from core.errors import AnalysisError, InputError
from core.tables import read_angle_record


@pytest.mark.slow
def test_results_errors_and_a_dead_worker(tmp_path):
    worker = AnalysisProcess()
    worker.start()
    try:
        assert worker.call(math.hypot, 3.0, 4.0) == 5.0
        with pytest.raises(InputError, match="does not exist"):  # our own error, message intact
            worker.call(read_angle_record, tmp_path / "missing.csv")
        if hasattr(os, "nice"):
            assert worker.call(os.nice, 0) >= 10  # it runs below the GUI's priority
        with pytest.raises(AnalysisError, match="stopped unexpectedly.*kept"):
            worker.call(os._exit, 3)  # the worker dies, as if killed
        assert worker.call(math.hypot, 6.0, 8.0) == 10.0  # a new one takes over
    finally:
        worker.shutdown()


def test_as_an_executor_a_dead_worker_fails_its_job_and_the_next_submit_gets_a_new_one():
    """The batch re-analysis submits to the analysis process (core.study.batch): the job that lost the worker
    fails (that trial's failure), and the next job is taken by a new worker instead of failing too."""
    from concurrent.futures.process import BrokenProcessPool

    worker = AnalysisProcess()
    try:
        lost = worker.submit(os._exit, 3)
        with pytest.raises(BrokenProcessPool):
            lost.result(timeout=60)
        assert worker.submit(math.hypot, 6.0, 8.0).result(timeout=60) == 10.0
    finally:
        worker.shutdown()


def _parent_command_line() -> str:
    with open(f"/proc/{os.getppid()}/cmdline", "rb") as fh:
        return fh.read().replace(b"\0", b" ").decode()


def _has_imported(name: str) -> bool:
    import sys
    return name in sys.modules


@pytest.mark.skipif(not os.path.exists("/proc/self/cmdline"), reason="reads the worker's parent from /proc")
def test_a_worker_forks_from_a_server_that_has_the_analysis_imported_and_no_qt():
    """A new worker (the first, or one replacing a worker that died) starts from multiprocessing's forkserver,
    which imported the analysis once: not from the GUI's process (Qt, threads) and not a fresh interpreter."""
    worker = AnalysisProcess()
    try:
        assert "forkserver" in worker.call(_parent_command_line)
        assert worker.call(_has_imported, "core.analysis.video_analysis")
        assert not worker.call(_has_imported, "PySide6.QtWidgets")
    finally:
        worker.shutdown()


def test_without_a_forkserver_a_worker_is_spawned_and_does_the_same(monkeypatch):
    """Windows has no forkserver: the worker is a spawned interpreter, still below the GUI's priority."""
    import multiprocessing

    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    worker = AnalysisProcess()
    try:
        assert worker.call(math.hypot, 3.0, 4.0) == 5.0
        if os.path.exists("/proc/self/cmdline"):
            assert "forkserver" not in worker.call(_parent_command_line)
        if hasattr(os, "nice"):
            assert worker.call(os.nice, 0) >= 10
    finally:
        worker.shutdown()


def test_the_gui_process_runs_opencv_on_its_own_threads_and_switches_the_gil_often():
    import subprocess
    import sys

    code = ("import sys, cv2; from app.launcher import tune_live_process; tune_live_process(); "
            "print(cv2.getNumThreads(), sys.getswitchinterval())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["1", "0.001"], out.stderr
