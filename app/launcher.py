"""Starting the desktop app (`anklecam gui`, see app.cli): system libraries checked, Qt started, the study and the
cameras opened, start-up failures shown in a dialog, termination signals handled."""

from __future__ import annotations

import ctypes.util
import os
import platform
import sys
from pathlib import Path

from core.errors import AnkleCamError, CameraError, InputError

XCB_LIBS = ("xcb-cursor", "xcb-icccm", "xkbcommon-x11", "xcb-keysyms", "xcb-image", "xcb-render-util",
            "xcb-xinerama", "xcb-randr", "xcb-shape")
APT_LINE = ("sudo apt-get install -y libxcb-cursor0 libxcb-icccm4 libxkbcommon-x11-0 libxcb-keysyms1 "
            "libxcb-image0 libxcb-render-util0 libxcb-xinerama0 libxcb-randr0 libxcb-shape0")


def missing_system_libraries() -> list[str]:
    """On Linux with a real display, the libraries Qt 6's xcb plugin needs that are not installed."""
    if platform.system() != "Linux" or os.environ.get("QT_QPA_PLATFORM", "").startswith(("offscreen", "minimal")):
        return []
    if os.environ.get("WAYLAND_DISPLAY") and not os.environ.get("DISPLAY"):
        return []
    return [lib for lib in XCB_LIBS if ctypes.util.find_library(lib) is None]


def tune_live_process() -> None:
    """The GUI process runs the GUI, two capture threads and two video writers on a few cores. A short GIL
    switch interval keeps the GUI responsive beside the capture threads; OpenCV runs on the calling threads.
    The marker kernel is loaded here (0.5 s, numba's first load in a process), not by the first live frame."""
    from core.markers import detection

    sys.setswitchinterval(0.001)
    detection.one_opencv_thread_per_caller()
    detection.warm_up()


def run_gui(args) -> int:
    missing = missing_system_libraries()
    if missing:
        raise InputError("the GUI needs system libraries that are missing (" + ", ".join(missing) + "). "
                         f"Install them with: {APT_LINE}")
    from PySide6.QtWidgets import QApplication

    from app import qt_messages
    from app.main_window import MainWindow
    from core.study.store import Study

    tune_live_process()
    app = QApplication.instance() or QApplication(sys.argv[:1])
    qt_messages.install()
    _quit_on_termination_signals(app)
    folder = args.study
    while True:  # File > Open study closes the window and asks for another folder: the app opens again on it
        try:
            study = Study(folder, create=Path(folder).parent.is_dir())  # never a whole path: an unplugged drive
        except AnkleCamError as exc:
            if not Path(folder).exists():
                exc = InputError(f"{folder}: not found: is the drive connected? (nothing was created there)")
            show_startup_error(f"The study {folder} cannot be opened", exc)
            raise exc from None
        try:
            sources, lab = _open_sources(args)
        except AnkleCamError as exc:
            study.close()
            show_startup_error("The cameras cannot be used", exc)
            raise
        switch_to: list[str] = []
        try:
            window = MainWindow(sources, study, lab=lab)
            window.study_switch_requested.connect(switch_to.append)
            try:
                window.resize(1500, 950)
                window.show()
                settle_garbage_collector()
                code = app.exec()
            finally:
                window.shutdown()  # idempotent: threads stopped and waited for whatever happened
        finally:
            study.close()
        if not switch_to or TERMINATION_SIGNALS_RECEIVED:
            return int(code)
        folder = switch_to[-1]


def _open_sources(args):
    """(sources, lab): the two virtual lab cameras (--simulate) or the chosen webcams, checked to open."""
    from core.capture.webcam import OpenCvCamera
    from core.sim.lab import PERSON_LIKE, VirtualLab
    from core.sim.lab_process import ProcessLabCamera

    if args.simulate:
        lab = VirtualLab(variation=PERSON_LIKE)  # a subject who varies from trial to trial, as a person does
        return [ProcessLabCamera(lab, k) for k in range(2)], lab  # rendered as a webcam's hardware would
    indices = args.camera
    if not indices:
        from app.camera_picker import CameraPicker, remember_cameras
        picker = CameraPicker()
        if picker.exec() != picker.Accepted or None in picker.chosen():
            raise CameraError("no cameras chosen; connect two webcams, or run with --simulate")
        indices = picker.chosen()
        remember_cameras(indices)
        args.camera = indices  # a study opened from the File menu reopens the app on the same cameras
    if len(indices) != 2:
        raise InputError("give --camera twice (two webcams), e.g. --camera 0 --camera 2")
    from app.camera_settings import remembered_settings
    from core.capture.view_check import usb_path

    # each camera with the exposure and gain remembered for it (by its USB port), locked
    sources = [OpenCvCamera(i, k, settings=remembered_settings(f"camera {i}", usb_path(i))) for k, i in
               enumerate(indices)]
    for src in sources:  # a camera missing at start: say so now, not a black view
        src.open()
        src.close()
    return sources, None


TERMINATION_SIGNALS_RECEIVED: list[int] = []


def show_startup_error(title: str, exc: Exception) -> None:
    """A dialog for a start-up failure: someone who started the app from a menu never sees the terminal."""
    from PySide6.QtWidgets import QMessageBox

    if TERMINATION_SIGNALS_RECEIVED:  # told to quit already: nobody is there to read it
        return
    box = QMessageBox(QMessageBox.Critical, "AnkleCam", f"{title}.\n\n{exc}", QMessageBox.Ok)
    box.setObjectName("startupError")
    box.exec()


def _quit_on_termination_signals(app) -> None:
    """Ctrl+C in the terminal, or a logout's SIGTERM, closes the app the orderly way (open dialogs, the start-up
    error included, are dismissed; a recording in progress is stopped and kept as interrupted; threads and
    processes are stopped) instead of killing it. A second signal, should the orderly way hang, ends the
    process at once (a recording cut off so is still kept, as interrupted, on the next start)."""
    import signal

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QDialog

    received = TERMINATION_SIGNALS_RECEIVED

    def on_signal(signum, _frame) -> None:
        if received:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        received.append(signum)
        for widget in app.topLevelWidgets():  # a modal dialog runs its own loop, which quit() alone leaves
            if isinstance(widget, QDialog) and widget.isVisible():
                widget.reject()
        app.quit()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    # Python runs signal handlers only between bytecodes; a timer lets it in while Qt's loop waits
    tick = QTimer(app)
    tick.timeout.connect(lambda: None)
    tick.start(200)


def settle_garbage_collector() -> None:
    """Move everything alive after start-up (Qt wrappers, numpy, scipy, OpenCV: ~150k objects) out of the
    collector's reach: a full collection then walks only what came later, a few ms instead of 30-45 ms with
    every thread stopped."""
    import gc

    gc.collect()
    gc.freeze()
