import atexit
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")  # the offscreen plugin's size-hint chatter
# the app's remembered settings (cameras, recent studies) go to a folder of the test run, not the user's
os.environ["XDG_CONFIG_HOME"] = _CONFIG_HOME = tempfile.mkdtemp(prefix="anklecam-test-config-")
atexit.register(shutil.rmtree, _CONFIG_HOME, ignore_errors=True)  # each run's (and xdist worker's) own, then gone

REPO = Path(__file__).resolve().parent.parent
REALDATA = REPO.parent / "shared" / "realdata"


@pytest.fixture
def realdata():
    """Path to ../shared/realdata, or skip with a message when it is not there."""
    if not REALDATA.is_dir():
        pytest.skip(f"real data folder {REALDATA} is absent")
    return REALDATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _once_per_run(tmp_path_factory, worker_id, name: str, make) -> Path:
    """root / name, made once per test run however many xdist workers ask: the first to take its lock runs
    make(path) (which writes it), the others wait for it. A failure is said in every worker that waits."""
    import time

    root = tmp_path_factory.getbasetemp() if worker_id == "master" else tmp_path_factory.getbasetemp().parent
    made, failed = root / name, root / f"{name}.failed"
    try:
        os.close(os.open(root / f"{name}.lock", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        deadline = time.monotonic() + 1200
        while not (made.exists() or failed.exists()):  # another worker makes it
            if time.monotonic() > deadline:
                pytest.fail(f"{name} was not made within 20 minutes by the worker that took it on")
            time.sleep(0.2)
        if failed.exists():
            pytest.fail(f"{name} failed in another worker: {failed.read_text(encoding='utf-8')}")
        return made
    try:
        make(made)
    except BaseException as exc:
        failed.write_text(repr(exc), encoding="utf-8")
        raise
    return made


def _pickled_once_per_run(tmp_path_factory, worker_id, name: str, make):
    """make()'s value, made once per test run (_once_per_run) and read back from its pickle by every worker."""
    import pickle

    def write(path: Path) -> None:
        part = path.with_name(path.name + ".part")
        part.write_bytes(pickle.dumps(make()))
        part.replace(path)

    return pickle.loads(_once_per_run(tmp_path_factory, worker_id, name, write).read_bytes())


def _rig_lab():
    from core.sim.lab import VirtualLab

    return VirtualLab(scene="rig", seed=3)


@pytest.fixture(scope="session")
def rig_views(tmp_path_factory, worker_id):
    """(lab, views): four still frames of the rig from each paper camera of the virtual lab (rendered pixels),
    rendered once per run (about 3 s of CPU) for every worker."""

    def render() -> list:
        from core.sim.lab import VirtualLabCamera

        lab, views = _rig_lab(), []
        for k in range(2):
            with VirtualLabCamera(lab, k) as cam:
                views.append([cam.read().image for _ in range(4)])
        return views

    return _rig_lab(), _pickled_once_per_run(tmp_path_factory, worker_id, "rig-views.pickle", render)


@pytest.fixture(scope="session")
def lab_calibration(tmp_path_factory, worker_id, rig_views):
    """The virtual lab calibrated from its rendered rig images (as the wizard does): fitted once per run (about
    5 s), each worker reading the fit back."""

    def calibrate():
        from core.geometry.rig_calibration import calibrate_from_images

        lab, views = rig_views
        return calibrate_from_images(views, lab.rig)

    return _rig_lab(), _pickled_once_per_run(tmp_path_factory, worker_id, "lab-calibration.pickle", calibrate)


@pytest.fixture(scope="session")
def shared_demo(tmp_path_factory, worker_id):
    """(folder, report): `anklecam demo`'s output (rig images' calibration, a 15 s trial's two videos) made once
    per test run, however many xdist workers need it. Tests read it and write elsewhere."""
    import io
    import json
    from contextlib import redirect_stdout

    def demo(done: Path) -> None:
        from app.cli import main

        buf = io.StringIO()
        with redirect_stdout(buf):
            code = main(["demo", "--out", str(done.parent / "shared-demo"), "--json"])
        assert code == 0, f"anklecam demo exited with {code}"
        report = json.loads(buf.getvalue())
        part = done.with_name(done.name + ".part")
        part.write_text(json.dumps(report), encoding="utf-8")
        part.replace(done)

    done = _once_per_run(tmp_path_factory, worker_id, "shared-demo.json", demo)
    return done.parent / "shared-demo", json.loads(done.read_text(encoding="utf-8"))


@pytest.fixture(autouse=True, scope="session")
def _quiet_qt():
    from app import qt_messages
    qt_messages.install()


@pytest.fixture
def no_thread_left():
    """Fails the test if any QThread the app started is still running at its end."""
    yield
    from app.capture import LIVE_THREADS
    running = [t.objectName() for t in list(LIVE_THREADS) if t.isRunning()]
    assert not running, f"threads left running: {running}"


def _read_only_mounts_work() -> bool:
    import shutil
    import subprocess
    import tempfile
    if shutil.which("unshare") is None:
        return False
    with tempfile.TemporaryDirectory() as d:
        probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount --bind {d} {d} && mount -o remount,bind,ro "
                                f"{d} {d} && ! touch {d}/x 2>/dev/null"], capture_output=True, timeout=60)
        return probe.returncode == 0


@pytest.fixture(scope="session")
def run_read_only():
    """run(read_only_paths, argv, **subprocess_kw): argv in a private mount namespace where those folders are
    read-only (a read-only disk, an archive, an unwritable HOME; file modes do not stop root, a read-only
    mount stops everyone). Skips, saying why, where such namespaces cannot be made."""
    import shlex
    import subprocess
    if not _read_only_mounts_work():
        pytest.skip("this machine cannot make a private mount namespace (unshare -rm), so no folder can be "
                    "made read-only for the test")

    def run(paths, argv, **kw):
        mounts = " && ".join(f"mount --bind {shlex.quote(str(p))} {shlex.quote(str(p))} && "
                             f"mount -o remount,bind,ro {shlex.quote(str(p))}" for p in paths)
        script = f"{mounts} && exec {' '.join(shlex.quote(str(a)) for a in argv)}"
        return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, **kw)
    return run


@pytest.fixture
def b_variance_negative(monkeypatch):
    """The recoil-window fit's covariance (core.analysis.estimation) made negative for b, the third of its
    parameters (theta0, omega0, b, k_s, theta_f), as a record that cannot tell b from k_s can leave it."""
    from core.analysis import estimation

    real = estimation.hac_covariance

    def negative_for_b(*args, **kwargs):
        cov = real(*args, **kwargs).copy()
        cov[2, 2] = -abs(cov[2, 2])
        return cov

    monkeypatch.setattr(estimation, "hac_covariance", negative_for_b)
