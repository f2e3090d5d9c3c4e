"""Capture workers: one per camera, each moved to its own QThread.

The worker grabs frames, finds the markers (core), and emits frame_captured(frame, fix). The display keeps
only the newest frame. While recording, frames also go into a bounded queue that a writer thread drains
to the video file; when the queue is full the frame is dropped and counted (the report shows it), so
capture never stalls behind a slow disk.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
import weakref

from PySide6.QtCore import QObject, Qt, QThread, Signal, Slot

from core.camera import VideoRecorder
from core.errors import AnkleCamError
from core.video_analysis import MarkerLog, marker_log_path


# Encoding can fall behind for a while (the queue holds 3 s); the GUI and the capture threads cannot. So the
# writers yield the CPU to them when the cores are busy.
WRITER_NICENESS = 10


def lower_this_threads_priority(niceness: int) -> None:
    """Make the calling thread nicer by `niceness`. Linux only, where the nice value is per thread (elsewhere
    setpriority would slow the whole app down, so nothing is done)."""
    if sys.platform != "linux":
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
    except OSError:
        pass  # not permitted here: the writer runs at the app's priority, as it did before


class RecordingSink:
    """A bounded queue and a writer thread for one camera's recording: each frame goes into the video and its
    live marker fix into the marker log beside it (so the analysis need not decode the video again).
    start_s: monotonic s; frames stamped earlier (still in the driver's buffers when Record was pressed) are
    not part of the trial."""

    def __init__(self, path, size, fps, capacity: int = 90, start_s: float = float("-inf")):
        self.start_s = start_s
        self.recorder = VideoRecorder(path, size=size, fps=fps)
        try:
            self.markers = MarkerLog(marker_log_path(path))
        except AnkleCamError:
            self.recorder.close()
            raise
        self.queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self.error = ""
        self._thread = threading.Thread(target=self._drain, name=f"writer {path}", daemon=True)
        self._thread.start()

    def put(self, frame, fix=None) -> None:
        if frame.t_capture_s < self.start_s:
            return
        try:
            self.queue.put_nowait((frame, fix))
        except queue.Full:
            self.dropped += 1

    def _drain(self) -> None:
        lower_this_threads_priority(WRITER_NICENESS)
        while True:
            item = self.queue.get()
            if item is None:
                break
            if self.error:
                continue
            frame, fix = item
            try:
                self.recorder.write(frame)
                if fix is not None:
                    self.markers.write(frame.index, frame.t_capture_s, fix)
            except (AnkleCamError, OSError) as exc:  # disk full, unplugged drive: stop writing, keep what is there
                self.error = str(exc)

    def close(self) -> int:
        self.queue.put(None)
        self._thread.join()
        self.recorder.close()
        self.markers.close()
        return self.recorder.frames_written


class CaptureWorker(QObject):
    """Reads one CameraSource in a loop on its own thread."""

    frame_captured = Signal(object, object)  # Frame, MarkerFix
    camera_opened = Signal(int, object)  # slot, CameraInfo: what the camera really delivers
    camera_failed = Signal(int, str)
    capture_stopped = Signal(int)

    def __init__(self, source, slot: int, detect):
        super().__init__()
        self.source = source
        self.slot = slot
        self.detect = detect
        self._stop = threading.Event()
        self._sink: RecordingSink | None = None
        self._sink_lock = threading.Lock()
        self.frames = 0
        self.fps = 0.0
        self._t_last = None

    def request_stop(self) -> None:
        self._stop.set()

    def attach_sink(self, sink: RecordingSink | None) -> None:
        with self._sink_lock:
            self._sink = sink

    @Slot()
    def run(self) -> None:
        try:
            self.camera_opened.emit(self.slot, self.source.open())
            while not self._stop.is_set():
                frame = self.source.read()
                if frame is None:
                    time.sleep(0.005)
                    continue
                fix = self.detect(self.slot, frame.image)
                with self._sink_lock:
                    if self._sink is not None:
                        self._sink.put(frame, fix)
                self.frames += 1
                if self._t_last is not None:
                    dt = frame.t_capture_s - self._t_last
                    if dt > 0:
                        self.fps = 0.9 * self.fps + 0.1 / dt if self.fps else 1.0 / dt
                self._t_last = frame.t_capture_s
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
