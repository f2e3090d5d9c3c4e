"""Capture workers: one per camera, each moved to its own QThread.

The worker grabs frames, finds the markers (core), and emits frame_captured(frame, fix). The display keeps
only the newest frame. While recording, frames also go into the trial's RecordingSink (core.study.recording):
a bounded queue that a writer thread drains, dropping and counting frames when full.
"""

from __future__ import annotations

import threading
import time
import weakref

from PySide6.QtCore import QObject, Qt, QThread, Signal, Slot

from core.errors import AnkleCamError
from core.study.recording import RecordingSink
from core.sway.live import FrameTally

# frames waiting to be read beyond which the marker finding of a frame is left out (display and live angle
# skip it; the frame is still recorded, and its markers found from the video afterwards)
DETECTION_BACKLOG_FRAMES = 2


class CaptureWorker(QObject):
    """Reads one CameraSource in a loop on its own thread."""

    frame_captured = Signal(object, object)  # Frame, MarkerFix
    camera_opened = Signal(int, object)  # slot, CameraInfo: what the camera really delivers
    camera_failed = Signal(int, str)
    capture_stopped = Signal(int)
    settings_applied = Signal(int, object, object)  # slot, {setting: value read back}, [what it would not take]

    def __init__(self, source, slot: int, detect):
        super().__init__()
        self.source = source
        self.slot = slot
        self.detect = detect
        self._stop = threading.Event()
        self._sink: RecordingSink | None = None
        self._settings = None
        self._sink_lock = threading.Lock()
        self.frames = 0
        self.detections_skipped = 0  # frames recorded and shown whose markers were not found live (behind)
        self.tally = FrameTally()

    @property
    def fps(self) -> float:
        """Frames per second the camera delivered over the last seconds (from their timestamps)."""
        return self.tally.counts().delivered_fps

    def request_stop(self) -> None:
        self._stop.set()

    def request_settings(self, settings) -> None:
        """New exposure, gain or focus for the camera: applied on the capture thread before its next frame
        (OpenCV's capture is not to be touched from two threads); settings_applied says what it took."""
        with self._sink_lock:
            self._settings = settings

    def attach_sink(self, sink: RecordingSink | None) -> None:
        with self._sink_lock:
            self._sink = sink

    @Slot()
    def run(self) -> None:
        try:
            info = self.source.open()
            self.tally = FrameTally(info.fps if info is not None else 30.0,
                                    simulated=bool(getattr(info, "simulated", False)))
            self.camera_opened.emit(self.slot, info)
            while not self._stop.is_set():
                with self._sink_lock:
                    settings, self._settings = self._settings, None
                if settings is not None and hasattr(self.source, "apply_settings"):
                    self.settings_applied.emit(self.slot, *self.source.apply_settings(settings))
                frame = self.source.read()
                if frame is None:
                    time.sleep(0.005)
                    continue
                # behind the camera: this frame is recorded, its markers found later from the video, so that
                # the next frames are read before the camera's buffers overflow
                backlog = getattr(self.source, "backlog", 0)
                fix = self.detect(self.slot, frame.image) if backlog < DETECTION_BACKLOG_FRAMES else None
                with self._sink_lock:
                    if self._sink is not None:
                        self._sink.put(frame, fix)
                self.frames += 1
                self.tally.add(frame.t_capture_s, processed=fix is not None,
                               lost_in_processing_total=getattr(self.source, "lost_by_this_computer", 0))
                if fix is None:
                    self.detections_skipped += 1
                    continue
                self.frame_captured.emit(frame, fix)
        except AnkleCamError as exc:
            self.camera_failed.emit(self.slot, str(exc))
        finally:
            self.source.close()
            self.capture_stopped.emit(self.slot)


LIVE_THREADS: "weakref.WeakSet[QThread]" = weakref.WeakSet()  # every QThread the app starts (tests check them)


class CameraThread:
    """A worker on its own QThread, with the stop protocol: flag, then quit() and wait()."""

    def __init__(self, source, slot: int, detect):
        self.thread = QThread()
        LIVE_THREADS.add(self.thread)
        self.thread.setObjectName(f"capture-{slot}")
        self.worker = CaptureWorker(source, slot, detect)
        self.worker.moveToThread(self.thread)
        self.thread.started.connect(self.worker.run)
        # direct: quit() from the worker's own thread as run() ends, so the thread's loop exits at once
        self.worker.capture_stopped.connect(self.thread.quit, Qt.DirectConnection)

    def start(self) -> None:
        self.thread.start()

    def stop(self, timeout_ms: int = 3000) -> bool:
        self.worker.request_stop()
        self.thread.quit()
        return self.thread.wait(timeout_ms)
