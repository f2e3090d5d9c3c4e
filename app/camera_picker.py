"""Choosing the two webcams: the cameras OpenCV can open, each with a thumbnail; the choice is remembered."""

from __future__ import annotations

import cv2
from PySide6.QtCore import QSettings, Qt
from PySide6.QtGui import QImage, QPixmap
from PySide6.QtWidgets import QComboBox, QDialog, QDialogButtonBox, QGridLayout, QLabel

from core.capture.webcam import OpenCvCamera, list_cameras
from core.errors import CameraError

SETTINGS = ("AnkleCam", "AnkleCam")


def remembered_cameras() -> list[int] | None:
    s = QSettings(*SETTINGS)
    values = [s.value(f"camera{k}") for k in range(2)]
    try:
        return [int(v) for v in values] if all(v is not None for v in values) else None
    except (TypeError, ValueError):
        return None


def remember_cameras(indices: list[int]) -> None:
    s = QSettings(*SETTINGS)
    for k, i in enumerate(indices):
        s.setValue(f"camera{k}", int(i))


class CameraPicker(QDialog):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Choose the two cameras")
        self.cameras = list_cameras()
        grid = QGridLayout(self)
        if len(self.cameras) < 2:
            grid.addWidget(QLabel(f"Found {len(self.cameras)} camera(s); AnkleCam needs two. Plug both webcams "
                                  "into different USB ports, then start again (or use --simulate)."), 0, 0, 1, 2)
        self.combos, self.thumbs = [], []
        remembered = remembered_cameras() or [0, 1]
        for k in range(2):
            combo = QComboBox()
            for info in self.cameras:
                combo.addItem(f"{info.name}: {info.width}x{info.height} at {info.fps:g} fps", int(info.name.split()[-1]))
            if k < combo.count():
                combo.setCurrentIndex(min(remembered[k] if remembered[k] < combo.count() else k, combo.count() - 1))
            thumb = QLabel("no picture")
            thumb.setFixedSize(320, 240)
            thumb.setAlignment(Qt.AlignCenter)
            combo.currentIndexChanged.connect(lambda _i, k=k: self._thumbnail(k))
            grid.addWidget(QLabel(f"Camera {k}"), 1, k)
            grid.addWidget(combo, 2, k)
            grid.addWidget(thumb, 3, k)
            self.combos.append(combo)
            self.thumbs.append(thumb)
            self._thumbnail(k)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        grid.addWidget(buttons, 4, 0, 1, 2)

    def _thumbnail(self, k: int) -> None:
        index = self.combos[k].currentData()
        if index is None:
            return
        cam = OpenCvCamera(index, k)
        try:
            cam.open()
            frame = cam.read()
        except CameraError as exc:
            self.thumbs[k].setText(str(exc))
            return
        finally:
            cam.close()
        rgb = cv2.cvtColor(cv2.resize(frame.image, (320, 240)), cv2.COLOR_BGR2RGB)
        img = QImage(rgb.data, 320, 240, 3 * 320, QImage.Format_RGB888).copy()
        self.thumbs[k].setPixmap(QPixmap.fromImage(img))

    def chosen(self) -> list[int]:
        return [c.currentData() for c in self.combos]
