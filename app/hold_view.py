"""Before the release, on screen (issue 34, item 7): one line under the live plot saying whether the subject is
quiet, held or released, how far back the hold is and how much the marker jitters (core.analysis.hold_reading
reads it from the live angle). It gives no target angle: the evidence does not support one
(docs/release-guidance.md). The live panel feeds it the angle since the recording began (`update_from`)."""

from __future__ import annotations

from PySide6.QtWidgets import QLabel

from core.analysis.hold_reading import HoldReading, hold_reading

IDLE_TEXT = "hold: shown while a trial records"


class HoldView(QLabel):
    """The reading in words; what its figures are in the tooltip."""

    def __init__(self, parent=None):
        super().__init__(IDLE_TEXT, parent)
        self.setObjectName("holdReading")
        self.setWordWrap(True)
        self.setToolTip(HoldReading.details())
        self.last: HoldReading | None = None

    def update_from(self, t_s, theta_rad, t_start_s: float | None = None) -> HoldReading:
        """The live angle since the recording began (t_s (N,) s, theta_rad (N,) rad)."""
        reading = hold_reading(t_s, theta_rad, t_start_s=t_start_s)
        self.last = reading
        text = reading.text()
        if self.text() != text:
            self.setText(text)
        return reading

    def clear(self) -> None:
        """No trial recording: the idle line."""
        self.last = None
        self.setText(IDLE_TEXT)
