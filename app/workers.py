"""Background jobs for the GUI (analysis of a trial, calibration fit): a worker object on a QThread, with
past-tense signals. The science is in core; these only carry it off the GUI thread."""

from __future__ import annotations

from PySide6.QtCore import QObject, Qt, QThread, Signal, Slot

from app.capture import LIVE_THREADS
from core.errors import AnkleCamError


class Job(QObject):
    """Runs fn() once on its thread; emits job_finished(result) or job_failed(message)."""

    job_finished = Signal(object)
    job_failed = Signal(str)

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    @Slot()
    def run(self) -> None:
        try:
            result = self.fn()
        except AnkleCamError as exc:
            self.job_failed.emit(str(exc))
        except (ValueError, RuntimeError, OSError, ArithmeticError) as exc:  # a bug or a bad file: say so
            self.job_failed.emit(f"{type(exc).__name__}: {exc}")
        else:
            self.job_finished.emit(result)


class JobThread:
    """One Job on its own QThread; the thread ends when the job does."""

    def __init__(self, fn, name: str = "job"):
        self.thread = QThread()
        LIVE_THREADS.add(self.thread)
        self.thread.setObjectName(name)
        self.job = Job(fn)
        self.job.moveToThread(self.thread)
        self.thread.started.connect(self.job.run)
        self.job.job_finished.connect(self.thread.quit, Qt.DirectConnection)
        self.job.job_failed.connect(self.thread.quit, Qt.DirectConnection)

    def start(self) -> None:
        self.thread.start()

    def wait(self, timeout_ms: int = 60000) -> bool:
        return self.thread.wait(timeout_ms)
