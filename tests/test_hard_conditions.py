"""The machine is not ours (issue 15): a read-only archived study, a read-only install with an unwritable HOME,
Ctrl+C in the terminal with child processes running, a logout's SIGTERM while the start-up error is shown."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from oracles import paper_synthetic_record
from core.geometry.calibration_io import Calibration
from core.sim.virtual_lab import paper_cameras
from core.study.store import Study

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "app.cli"]


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(extra)
    return env


@pytest.fixture
def archived_study(tmp_path):
    folder = tmp_path / "archive" / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        cal = st.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()]))
        st.new_trial("S01", calibration_id=cal)
    return folder


@pytest.mark.slow
def test_a_read_only_study_can_be_reported_and_is_never_called_damaged(archived_study, tmp_path, run_read_only):
    out = tmp_path / "report.csv"
    report = run_read_only([archived_study], CLI + ["report", "--study", archived_study, "--subject", "S01",
                                                    "--out", out], cwd=REPO, env=_env(), timeout=300)
    assert report.returncode == 0, report.stderr
    assert "S01" in out.read_text(encoding="utf-8-sig")
    # writing to it (re-analysis) is refused as a permissions matter, with no advice to restore a backup
    write = run_read_only([archived_study], CLI + ["reanalyze", "--study", archived_study], cwd=REPO, env=_env(),
                          timeout=300)
    assert write.returncode == 2
    assert "read-only for you" in write.stderr and "do not restore a backup" in write.stderr, write.stderr
    assert write.stderr.count("\n") == 1


@pytest.mark.slow
def test_a_read_only_install_with_an_unwritable_home_still_fits(tmp_path, run_read_only):
    """numba keeps its compiled kernels beside the module or in the user's cache folder; with neither writable
    it uses a private temporary folder, and without that it compiles for this run only."""
    t, y, _ = paper_synthetic_record(4)
    record = tmp_path / "record.csv"
    np.savetxt(record, np.column_stack([t, y[:, 0]]), delimiter=",", header="t_s,theta_rad", comments="")
    home = tmp_path / "home"
    home.mkdir()
    temp = tmp_path / "temp"
    temp.mkdir()
    for read_only_temp in (False, True):
        paths = [REPO, home] + ([temp] if read_only_temp else [])
        proc = run_read_only(paths, CLI + ["fit", record, "--inertia", "100", "--json"], cwd=home,
                             env=_env(HOME=str(home), TMPDIR=str(temp)), timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert proc.stderr == ""
        if not read_only_temp:
            cached = list(temp.glob("anklecam-numba-*/**/*.nbi"))
            assert cached, "the kernels were not cached in the private temporary folder"


CHILDREN = """
import faulthandler, signal, sys, time
faulthandler.dump_traceback_later(100, exit=True)  # a hang says where it is, before the test's timeout
from app.workers import AnalysisProcess
from core.sim.lab import VirtualLab
from core.sim.lab_process import ProcessLabCamera
camera = ProcessLabCamera(VirtualLab(), 0)
camera.open()
camera.read()
analysis = AnalysisProcess()
analysis.start()
analysis.call(int, 1)
try:  # "ready" inside: the signal may come while print is still returning
    print("ready", flush=True)
    # short sleeps, as the app's event loop wakes: the kernel may hand the signal to a worker-feeding thread,
    # and one long sleep of the main thread is then never interrupted (Python runs handlers between sleeps)
    for _ in range(1200):
        time.sleep(0.1)
except KeyboardInterrupt:
    camera.close()
    analysis.shutdown()
    print("stopped", flush=True)
"""


@pytest.mark.slow
def test_ctrl_c_reaches_only_the_app_not_its_children():
    """The terminal sends SIGINT to the whole process group; the camera and analysis processes leave it to
    the app, which stops them in order: no KeyboardInterrupt traceback from any of them."""
    proc = subprocess.Popen([sys.executable, "-c", CHILDREN], cwd=REPO, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "stopped" in out, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


def _catches(pid: int, signum: int) -> bool:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the signal mask from /proc")
@pytest.mark.slow
def test_the_start_up_error_dialog_closes_on_sigterm(tmp_path):
    study = tmp_path / "S"
    (study / "trials").mkdir(parents=True)
    (study / "trials" / "S01").mkdir()  # it held trials: an empty database is damage, refused
    (study / "study.sqlite").write_bytes(b"")  # refused at start-up, in a dialog
    proc = subprocess.Popen(CLI + ["gui", "--simulate", "--study", str(study)], cwd=REPO,
                            env=_env(QT_QPA_PLATFORM="offscreen"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while not _catches(proc.pid, signal.SIGTERM):
            assert proc.poll() is None and time.monotonic() < deadline, "the app never took over SIGTERM"
            time.sleep(0.2)
        time.sleep(3)  # the study is refused and the dialog shown right after the handlers are in
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2
    assert "is empty (0 bytes)" in err
