"""A camera's settings while it runs: exposure and gain sliders with the live marker mask beside the view, so the
clinician sees the markers light up (white in the mask) and the background stay dark; the values the camera
took are read back and shown. The exposure is in the backend's own unit (V4L2: 0.1 ms steps; DirectShow and
Media Foundation: log2 seconds; macOS gives OpenCV none). "Remember for this camera" keeps the values, with the
backend they are in, for the camera (by its USB port, else its name), and they are set whenever it opens on that
backend."""

from __future__ import annotations

import html

import cv2
import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer
from PySide6.QtWidgets import (QDialog, QDialogButtonBox, QFormLayout, QHBoxLayout, QLabel, QPushButton, QSlider,
                               QVBoxLayout)

from app.camera_picker import SETTINGS
from app.frame_view import FrameView
from core.capture.webcam import BACKENDS, CameraSettings, default_backend, exposure_control
from core.markers.detection import green_mask

GAIN_RANGE = (0, 255)
SAVED_BEFORE_BACKENDS = "V4L2"  # values remembered before the backend was kept with them were in V4L2's units


def camera_key(name: str, usb_path: str = "") -> str:
    return (usb_path or name).replace("/", "_")


def remembered_settings(name: str, usb_path: str = "", backend: str | None = None) -> CameraSettings | None:
    """The values remembered for a camera, for the backend it opens on (default: this system's); values kept for
    another backend are in another unit and are not given."""
    if backend is None:
        rules = BACKENDS.get(default_backend())
        backend = rules.name if rules else ""
    s = QSettings(*SETTINGS)
    s.beginGroup(f"camera_settings/{camera_key(name, usb_path)}")
    try:
        values = {k: s.value(k) for k in ("exposure", "gain")}
        kept_for = str(s.value("backend") or SAVED_BEFORE_BACKENDS)
    finally:
        s.endGroup()
    try:
        values = {k: float(v) for k, v in values.items() if v is not None}
    except (TypeError, ValueError):
        return None
    if not values or kept_for != backend:
        return None
    return CameraSettings(**values, backend=kept_for)


def remember_settings(name: str, usb_path: str, settings: CameraSettings) -> None:
    s = QSettings(*SETTINGS)
    s.beginGroup(f"camera_settings/{camera_key(name, usb_path)}")
    for k in ("exposure", "gain"):
        value = getattr(settings, k)
        if value is not None:
            s.setValue(k, float(value))
    s.setValue("backend", settings.backend or SAVED_BEFORE_BACKENDS)
    s.endGroup()


class CameraSettingsDialog(QDialog):
    """cameras: the window's RigController; service: its TrialService (the marker colour looked for); slot:
    which camera. Applied through the capture worker (its own thread)."""

    def __init__(self, parent, cameras, service, slot: int):
        super().__init__(parent)
        self.cameras, self.service, self.slot = cameras, service, slot
        self.worker = cameras.worker(slot)
        info = cameras.camera_info.get(slot)
        self.setWindowTitle(f"Camera {slot} settings")
        read = dict(info.settings) if info is not None else {}
        self.backend = info.backend if info is not None else ""
        control = exposure_control(self.backend)
        lay = QVBoxLayout(self)
        views = QHBoxLayout()
        self.view = FrameView(minimum_size=(320, 240))
        self.mask_view = FrameView(minimum_size=(320, 240))
        self.mask_view.setObjectName("markerMask")
        self.mask_view.setToolTip("the marker colour the app looks for: the two markers should be white, the rest "
                                  "black")
        views.addWidget(self.view)
        views.addWidget(self.mask_view)
        lay.addLayout(views)
        form = QFormLayout()
        unit, exposure_range = control if control else ("", (0, 0))
        self.exposure = self._slider(exposure_range, read.get("exposure", exposure_range[0]))
        self.exposure.setEnabled(control is not None)
        if control is None:
            self.exposure.setToolTip(f"{self.backend or 'this camera'} gives OpenCV no exposure control: it stays "
                                     "automatic")
        self.gain = self._slider(GAIN_RANGE, read.get("gain", 0.0))
        self.gain.setEnabled(control is not None)  # a backend with no exposure control has none at all (macOS)
        form.addRow(f"Exposure ({unit})" if control else "Exposure (automatic)", self.exposure)
        form.addRow("Gain" if control else "Gain (automatic)", self.gain)
        lay.addLayout(form)
        self.read_back = QLabel(self._read_text(read, []))
        self.read_back.setObjectName("readBack")
        self.read_back.setWordWrap(True)
        lay.addWidget(self.read_back)
        self.mask_count = QLabel("")
        lay.addWidget(self.mask_count)
        buttons = QDialogButtonBox(QDialogButtonBox.Close)
        self.remember_button = QPushButton("Remember for this camera")
        self.remember_button.setToolTip("set these values whenever this camera opens (kept for its USB port)")
        buttons.addButton(self.remember_button, QDialogButtonBox.ActionRole)
        self.remember_button.clicked.connect(self._remember)
        buttons.rejected.connect(self.reject)
        lay.addWidget(buttons)
        self.worker.settings_applied.connect(self._on_applied)
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._refresh)
        self.timer.start(150)
        self.finished.connect(lambda _code: self.timer.stop())

    def _slider(self, value_range, value) -> QSlider:
        slider = QSlider(Qt.Horizontal)
        slider.setRange(*value_range)
        slider.setValue(int(round(value)))
        slider.setPageStep(max(1, (value_range[1] - value_range[0]) // 20))
        slider.valueChanged.connect(self._apply)
        return slider

    def settings(self) -> CameraSettings:
        if not self.exposure.isEnabled():
            return CameraSettings(backend=self.backend)
        return CameraSettings(exposure=float(self.exposure.value()), gain=float(self.gain.value()),
                              backend=self.backend)

    def _apply(self) -> None:
        self.worker.request_settings(self.settings())

    @staticmethod
    def _read_text(read: dict, refused: list) -> str:
        values = ", ".join(f"{k} {('off' if v == 0 else 'on') if k.startswith('auto') else f'{v:g}'}"
                           for k, v in read.items()) or "none read back yet"
        return f"the camera has: {values}" + "".join(f"<br><span style='color:#e65100'>{html.escape(n)}</span>"
                                                     for n in refused)

    def _on_applied(self, slot: int, read: dict, refused: list) -> None:
        if slot == self.slot:
            self.read_back.setText(self._read_text(read, refused))

    def _remember(self) -> None:
        source = self.worker.source
        info = self.cameras.camera_info.get(self.slot)
        name = info.name if info is not None else f"camera {self.slot}"
        remember_settings(name, getattr(source, "usb_path", ""), self.settings())
        self.read_back.setText(self.read_back.text() + "<br>remembered for this camera")

    def _refresh(self) -> None:
        image = self.cameras.newest_image(self.slot)
        if image is None:
            return
        mask = green_mask(image, self.service.live.settings.hsv)
        self.view.show_image(image)
        self.mask_view.show_image(cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR))
        self.mask_count.setText(f"marker pixels: {int(np.count_nonzero(mask))}")
