"""The live view's widgets: one camera's newest frame with its markers and figures, labels that change many
times a second without moving their neighbours, and a live plot's steady y range."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import QLabel, QSizePolicy, QVBoxLayout, QWidget

from app.frame_view import FrameView


class CameraView(QWidget):
    """One camera: the newest frame, its markers, and its live figures. A click reports image pixels."""

    def __init__(self, title: str):
        super().__init__()
        self.frame = FrameView(minimum_size=(400, 300), point_diameter_px=16.0, colour="#e040fb")
        self.clicked = self.frame.clicked
        self.title = QLabel(f"<b>{title}</b>")
        self.stats = SteadyLabel("waiting for frames",
                                 "30.0 fps, 999 unpaired, 999 lost by the camera, 9999 dropped by the recorder")
        self.stats.setToolTip("fps: frames this camera delivers per second. unpaired: its frames with no frame of "
                              "the other camera within the pairing limit (shown live, not measured). lost by the "
                              "camera: gaps in a webcam's timestamps (frames it never delivered). dropped by "
                              "the recorder: frames of this trial the video writer could not take in time (they "
                              "are missing from the recording and counted in the result and the report).")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.title)
        lay.addWidget(self.frame, 1)
        lay.addWidget(self.stats)
        self._shown_index = -1

    def show_frame(self, frame, fix) -> None:
        if frame.index == self._shown_index:
            return
        self._shown_index = frame.index
        self.frame.show_image(frame.image)
        self.frame.set_points(fix.positions)


class SteadyLabel(QLabel):
    """A label for text that changes many times a second. It asks the layout for the room of `template`,
    whatever it shows, so a new text repaints the label alone and never moves its neighbours."""

    def __init__(self, text: str, template: str):
        super().__init__(text)
        self._hint = QLabel(template).sizeHint()
        self.setSizePolicy(QSizePolicy.Preferred, QSizePolicy.Fixed)

    def sizeHint(self):
        return self._hint

    def minimumSizeHint(self):
        return self._hint


def steady_range(lo: float, hi: float, current: tuple[float, float] | None,
                 min_span: float = 1.0) -> tuple[float, float]:
    """The y range of a live plot showing data in [lo, hi]: `current` while it holds the data and they fill
    over a quarter of it, else a new range on a round step with a step's margin. A plot whose range holds
    still is read at a glance and repaints only its curve, not its axes."""
    span = max(hi - lo, min_span)
    if current is not None and current[0] <= lo and hi <= current[1] and current[1] - current[0] <= 4 * span:
        return current
    raw = span / 3
    magnitude = 10 ** np.floor(np.log10(raw))
    step = next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw)
    return (float(np.floor(lo / step) * step - step), float(np.ceil(hi / step) * step + step))


def set_text(label: QLabel, text: str) -> None:
    if label.text() != text:
        label.setText(text)
