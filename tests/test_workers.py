"""The analysis worker process: results and our errors come back; a worker that dies is said and replaced."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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


APP_THAT_IS_KILLED = """
import os, time
from app.workers import AnalysisProcess
worker = AnalysisProcess()
worker_pid = worker.call(os.getpid)
server_pid = worker.call(os.getppid)
print(worker_pid, server_pid, flush=True)
time.sleep(600)
"""


def _running(pid: int) -> bool:
    """A process that has exited (a zombie its reaper has not collected yet is gone too)."""
    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the processes' state from /proc")
@pytest.mark.slow
def test_an_app_killed_with_9_leaves_no_worker_and_no_forkserver_behind():
    """The worker's parent is the forkserver, not the app, and the server lives as long as any worker holds its
    "alive" pipe: a worker that watched its parent outlived a killed app for ever, and so did the server. The
    worker watches the app itself."""
    proc = subprocess.Popen([sys.executable, "-c", APP_THAT_IS_KILLED], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, cwd=Path(__file__).resolve().parent.parent)
    left = []
    try:
        worker_pid, server_pid = (int(v) for v in proc.stdout.readline().split())
        assert _running(worker_pid) and _running(server_pid) and server_pid != proc.pid
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 30
        while (_running(worker_pid) or _running(server_pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [pid for pid in (worker_pid, server_pid) if _running(pid)]
        assert not left, f"processes {left} outlived the killed app"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in left:  # not to leave them to the rest of the run
            os.kill(pid, signal.SIGKILL)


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
