import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")  # the offscreen plugin's size-hint chatter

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


@pytest.fixture(scope="session")
def rig_views():
    """Four still frames of the rig from each paper camera of the virtual lab (rendered pixels)."""
    from core.sim.lab import VirtualLab, VirtualLabCamera

    lab = VirtualLab(scene="rig", seed=3)
    views = []
    for k in range(2):
        with VirtualLabCamera(lab, k) as cam:
            views.append([cam.read().image for _ in range(4)])
    return lab, views


@pytest.fixture(scope="session")
def lab_calibration(rig_views):
    """The virtual lab calibrated from its rendered rig images (as the wizard does)."""
    from core.geometry.rig_calibration import calibrate_from_images

    lab, views = rig_views
    return lab, calibrate_from_images(views, lab.rig)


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
