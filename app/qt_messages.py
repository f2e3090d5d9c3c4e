"""Quiet the offscreen platform's harmless chatter (tests, benchmarks, headless runs); everything else passes."""

from __future__ import annotations

import sys

from PySide6.QtCore import qInstallMessageHandler

_NOISE = ("This plugin does not support propagateSizeHints",)


def _handler(mode, context, message) -> None:
    if any(noise in message for noise in _NOISE):
        return
    sys.stderr.write(message + "\n")


def install() -> None:
    qInstallMessageHandler(_handler)
