"""A camera image on screen, with points drawn over it: the cheapest way Qt has to show 2 x 30 frames a
second. The frame is resized once (OpenCV) to the size it is shown at and then blitted unscaled, so a
repaint is one copy of the shown pixels and a few circles: no scene graph, no auto-range."""

from __future__ import annotations

import cv2
import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import QSizePolicy, QWidget


class FrameView(QWidget):
    """Shows one image scaled to fit with its aspect ratio kept, and points over it. clicked(x, y) gives the
    click in image pixels (the pixel centre of the top-left pixel is (0, 0)); a click beside the image is
    ignored.

    show_image(image): (H, W, 3) uint8 BGR. set_points(points_px): (N, 2) float image pixels, NaN rows not
    drawn."""

    clicked = Signal(float, float)

    def __init__(self, *, minimum_size=(400, 300), point_diameter_px: float = 16.0, colour: str = "#e040fb",
                 filled: bool = False):
        super().__init__()
        self.setMinimumSize(*minimum_size)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setAttribute(Qt.WA_OpaquePaintEvent)  # every pixel is painted: Qt need not clear first
        self._colour = QColor(colour)
        self._diameter = point_diameter_px
        self._filled = filled
        self._image_size = None  # (w, h) of the last image, pixels
        self._shown = None  # (QImage, the numpy buffer it points into)
        self._points = np.empty((0, 2))

    def show_image(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        self._image_size = (w, h)
        target = self.image_rect()
        ratio = self.devicePixelRatioF()
        tw, th = max(1, round(target.width() * ratio)), max(1, round(target.height() * ratio))
        if (tw, th) != (w, h):
            # area averaging where bilinear would alias (shrinking to half or less); bilinear is 4x cheaper
            image = cv2.resize(image, (tw, th), interpolation=cv2.INTER_AREA if 2 * tw <= w else cv2.INTER_LINEAR)
        image = np.ascontiguousarray(image)
        qimage = QImage(image.data, tw, th, image.strides[0], QImage.Format_BGR888)
        qimage.setDevicePixelRatio(ratio)
        self._shown = (qimage, image)  # QImage does not own the pixels: keep them alive with it
        self.update()

    def set_points(self, points_px) -> None:
        pts = np.asarray(points_px, dtype=float).reshape(-1, 2)
        self._points = pts[np.all(np.isfinite(pts), axis=1)]
        self.update()

    def image_rect(self) -> QRectF:
        """Where the image lies in the widget (logical pixels): the largest rectangle of its aspect, centred."""
        w, h = self._image_size or (4, 3)
        scale = min(self.width() / w, self.height() / h)
        sw, sh = w * scale, h * scale
        return QRectF((self.width() - sw) / 2, (self.height() - sh) / 2, sw, sh)

    def to_widget(self, x_px: float, y_px: float) -> QPointF:
        r = self.image_rect()
        w, h = self._image_size or (4, 3)
        return QPointF(r.left() + (x_px + 0.5) * r.width() / w, r.top() + (y_px + 0.5) * r.height() / h)

    def to_image(self, point: QPointF) -> tuple[float, float]:
        r = self.image_rect()
        w, h = self._image_size or (4, 3)
        return ((point.x() - r.left()) * w / r.width() - 0.5, (point.y() - r.top()) * h / r.height() - 0.5)

    def _margins(self, target: QRectF) -> list[QRectF]:
        """The bars beside the image (left and right, or above and below)."""
        w, h = self.width(), self.height()
        if target.width() < w:
            return [QRectF(0, 0, target.left() + 1, h), QRectF(target.right() - 1, 0, w - target.right() + 1, h)]
        return [QRectF(0, 0, w, target.top() + 1), QRectF(0, target.bottom() - 1, w, h - target.bottom() + 1)]

    def mousePressEvent(self, event) -> None:
        if self._image_size is not None and self.image_rect().contains(event.position()):
            self.clicked.emit(*self.to_image(event.position()))
        super().mousePressEvent(event)

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        target = self.image_rect()
        if self._shown is None:
            painter.fillRect(self.rect(), QColor("#202020"))
        else:
            for bar in self._margins(target):
                painter.fillRect(bar, QColor("#202020"))
            qimage = self._shown[0]
            if qimage.width() == round(target.width() * qimage.devicePixelRatio()):
                painter.drawImage(target.topLeft(), qimage)  # a plain copy
            else:  # the widget was resized since this frame came: scale it this once
                painter.drawImage(target, qimage)
        if len(self._points):
            painter.setRenderHint(QPainter.Antialiasing)
            if self._filled:  # dots, maybe hundreds (the rig's corners): one call
                pen = QPen(self._colour, self._diameter)
                pen.setCapStyle(Qt.RoundCap)
                painter.setPen(pen)
                painter.drawPoints(QPolygonF([self.to_widget(x, y) for x, y in self._points]))
            else:  # rings around the markers
                painter.setPen(QPen(self._colour, 2.0))
                r = self._diameter / 2
                for x, y in self._points:
                    painter.drawEllipse(self.to_widget(x, y), r, r)
        painter.end()
