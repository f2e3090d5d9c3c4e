"""The app window on the virtual lab, set up as `anklecam gui --simulate` does, for the live benchmarks."""

from __future__ import annotations

import os
import sys

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def open_simulated_window(study_dir: str, *, auto_stop_s: float | None = None, subject: str | None = None):
    """(window, study, lab): two realtime virtual cameras, the lab's true cameras as the calibration."""
    from PySide6.QtWidgets import QApplication

    sys.setswitchinterval(float(os.environ.get("BENCH_SWITCH", "0.001")))  # as app.launcher sets it
    QApplication.instance() or QApplication([])
    from app import qt_messages
    from app.main_window import MainWindow
    from core.calibration_io import Calibration
    from core.lab import VirtualLab, VirtualLabCamera
    from core.study import Study

    qt_messages.install()
    study = Study(study_dir)
    lab = VirtualLab(seed=1)
    study.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras]))
    if subject:
        study.add_subject(subject, 75.0, 1.75)
    window = MainWindow([VirtualLabCamera(lab, k, realtime=True) for k in range(2)], study, lab=lab,
                        auto_stop_s=auto_stop_s)
    window.resize(1500, 950)
    window.show()
    if subject:
        window._refresh_subjects(select=subject)
    return window, study, lab
