"""Guidance before the release (issue 34, item 7), on screen: while a trial records, a bar of the hold angle
against the release amplitude the trial needs to be well determined (core.analysis.release_guidance computes it),
and a line in words. The main window feeds it the live angle since the recording began (`update_from`) and the
subject's earlier trials (`set_earlier`)."""

from __future__ import annotations

import math

from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QPainter, QPen
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from core.analysis.release_guidance import EarlierTrial, Guidance, guidance

ENOUGH_COLOUR = "#2e7d32"
SHORT_COLOUR = "#f57c00"
IDLE_TEXT = "release guidance: shown while a trial records"


class GuidanceBar(QWidget):
    """The hold angle (filled) and the guided angle (a dark line), on a scale to 1.5 x the guided angle."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setFixedHeight(14)
        self.hold_rad = float("nan")
        self.guided_rad = float("nan")

    def set_angles(self, hold_rad: float, guided_rad: float) -> None:
        if (hold_rad, guided_rad) != (self.hold_rad, self.guided_rad):
            self.hold_rad, self.guided_rad = hold_rad, guided_rad
            self.update()

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        r = QRectF(self.rect()).adjusted(0.5, 0.5, -0.5, -0.5)
        p.fillRect(r, QColor("#eeeeee"))
        if math.isfinite(self.guided_rad) and self.guided_rad > 0:
            full = 1.5 * self.guided_rad
            if math.isfinite(self.hold_rad):
                share = min(self.hold_rad / full, 1.0)
                colour = ENOUGH_COLOUR if self.hold_rad >= self.guided_rad else SHORT_COLOUR
                p.fillRect(QRectF(r.left(), r.top(), share * r.width(), r.height()), QColor(colour))
            x = r.left() + r.width() / 1.5
            p.setPen(QPen(QColor("#212121"), 2))
            p.drawLine(int(x), int(r.top()), int(x), int(r.bottom()))
        p.setPen(QPen(QColor("#9e9e9e"), 1))
        p.drawRect(r)


class ReleaseGuidanceView(QWidget):
    """The bar and its line of text; the figures behind it in the tooltip."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("releaseGuidance")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(2)
        self.bar = GuidanceBar()
        self.label = QLabel(IDLE_TEXT)
        self.label.setObjectName("releaseGuidanceText")
        self.label.setWordWrap(True)
        lay.addWidget(self.bar)
        lay.addWidget(self.label)
        self.earlier: tuple[EarlierTrial, ...] = ()
        self.last: Guidance | None = None

    def set_earlier(self, earlier) -> None:
        """The subject's analysed trials (core.analysis.release_guidance.earlier_trial of each)."""
        self.earlier = tuple(earlier)

    def update_from(self, t_s, theta_rad, t_start_s: float | None = None) -> Guidance:
        """The live angle since the recording began (t_s (N,) s, theta_rad (N,) rad)."""
        g = guidance(t_s, theta_rad, self.earlier, t_start_s=t_start_s)
        self.last = g
        self.bar.set_angles(g.hold_rad, g.guided_rad)
        text = g.text()
        colour = {True: ENOUGH_COLOUR, False: SHORT_COLOUR}.get(g.enough) if g.state == "held" else None
        shown = f"<span style='color:{colour}; font-weight:bold'>{text}</span>" if colour else text
        if self.label.text() != shown:
            self.label.setText(shown)
        tip = g.details()
        if self.label.toolTip() != tip:
            self.label.setToolTip(tip)
            self.bar.setToolTip(tip)
        return g

    def clear(self) -> None:
        """No trial recording: the bar empty, the idle line."""
        self.last = None
        self.bar.set_angles(float("nan"), float("nan"))
        self.label.setText(IDLE_TEXT)
