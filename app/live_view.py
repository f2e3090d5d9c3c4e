"""The live view's widgets: one camera's newest frame with its markers and figures, labels that change many
times a second without moving their neighbours, and a live plot's steady y range."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import QLabel, QSizePolicy, QVBoxLayout, QWidget

from app.frame_view import FrameView
from core.sway.live import LOSS_SHOWN_SHARE, LOSS_WARNING_SHARE, RATE_WINDOW_S, FrameCounts


class CameraView(QWidget):
    """One camera: the newest frame, its markers, and its live figures. A click reports image pixels."""

    def __init__(self, title: str):
        super().__init__()
        # small enough for a 1024x600 screen (two views and the live plot side by side); larger ones fill in
        self.frame = FrameView(minimum_size=(200, 150), point_diameter_px=16.0, colour="#e040fb")
        self.clicked = self.frame.clicked
        self.title = QLabel(f"<b>{title}</b>")
        # two lines: one would not fit beside the other view and the live plot on a small screen
        self.stats = SteadyLabel("waiting for frames", "30.0 frames/s, 30.0 measured\nlost 999 by the camera, 999 "
                                 "by this computer")
        self.stats.setToolTip(
            f"Over the last {RATE_WINDOW_S:g} s, from the frames' own timestamps: frames/s the camera delivered, "
            "and how many of them per second had their markers measured live (the rest are recorded and measured "
            "afterwards). Lost by the camera: frames it never sent (a gap in its timestamps). Lost by this "
            "computer: frames it sent that were not read, or not recorded, in time. Over "
            f"{100 * LOSS_SHOWN_SHARE:g} % lost the line turns orange, over {100 * LOSS_WARNING_SHARE:g} % red.")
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


def camera_line(counts: FrameCounts, not_recorded: int = 0) -> str:
    """The line under a camera's view: the rates delivered and measured, and the frames lost over the last
    seconds (by the camera; by this computer: not read or not recorded in time), coloured over a threshold."""
    lost_here = counts.lost_in_processing + not_recorded
    share = (counts.lost + not_recorded) / counts.expected if counts.expected else 0.0
    text = (f"{counts.delivered_fps:.1f} frames/s, {counts.processed_fps:.1f} measured<br>lost "
            f"{counts.lost_by_camera} by the camera, {lost_here} by this computer")
    colour = "#c62828" if share > LOSS_WARNING_SHARE else "#ef6c00" if share > LOSS_SHOWN_SHARE else ""
    return f"<span style='color:{colour}'><b>{text}</b></span>" if colour else text


def with_gaps(t: np.ndarray, y: np.ndarray, gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """t, y (N,): the same with a NaN between samples more than gap_s apart, so that a plot drawn with
    connect='finite' shows missing frames as a gap, not as a line across them."""
    breaks = np.flatnonzero(np.diff(t) > gap_s) + 1
    if breaks.size == 0:
        return t, y
    middle = (t[breaks - 1] + t[breaks]) / 2
    return np.insert(t, breaks, middle), np.insert(np.asarray(y, float), breaks, np.nan)


def set_text(label: QLabel, text: str) -> None:
    if label.text() != text:
        label.setText(text)
