"""Recording one camera of a trial: a bounded queue and a writer thread, so capture never stalls behind a slow
disk. When the queue is full a frame is dropped and counted (the study and the report show it)."""

from __future__ import annotations

import queue
import threading

from core.analysis.video_analysis import MarkerLog, marker_log_path
from core.capture.camera import VideoRecorder
from core.errors import AnkleCamError
from core.processes import lower_this_threads_priority

# Encoding can fall behind for a while (the queue holds 3 s); the GUI and the capture threads cannot. So the
# writers yield the CPU to them when the cores are busy.
WRITER_NICENESS = 10
DEFERRED_DETECTION_QUEUE = 15  # frames waiting beyond which the writer leaves marker finding to the analysis


class RecordingSink:
    """A bounded queue and a writer thread for one camera's recording: each frame goes into the video and its
    live marker fix into the marker log beside it (so the analysis need not decode the video again).
    start_s: monotonic s; frames stamped earlier (still in the driver's buffers when Record was pressed) are
    not part of the trial."""

    def __init__(self, path, size, fps, capacity: int = 90, start_s: float = float("-inf"), detect=None):
        """detect: image -> MarkerFix, for the frames that come without a live fix (the capture thread was
        behind and left their markers out): found here, on the writer's low-priority thread, so that the
        marker log still holds every frame."""
        self.start_s = start_s
        self.detect = detect
        self.recorder = VideoRecorder(path, size=size, fps=fps)
        try:
            self.markers = MarkerLog(marker_log_path(path))
        except AnkleCamError:
            self.recorder.close()
            raise
        self.queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self.deferred = 0  # frames whose markers the writer found (none came with them)
        self.unfixed = 0  # frames recorded without a marker fix at all (no detect given, or it failed)
        self.error = ""
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name=f"writer {path}", daemon=True)
        self._thread.start()

    def put(self, frame, fix=None) -> None:
        """From a capture thread. A frame after close() (the trial ended before the thread let go) is not part
        of the trial."""
        if self._closed or frame.t_capture_s < self.start_s:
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
                # the frames first: markers are found here only while the queue has room, else the analysis
                # tracks them from the video (a starved writer that found them would drop frames instead)
                if fix is None and self.detect is not None and self.queue.qsize() < DEFERRED_DETECTION_QUEUE:
                    fix = self._detect_deferred(frame.image)
                if fix is None:
                    self.unfixed += 1
                if fix is not None:
                    self.markers.write(frame.index, frame.t_capture_s, fix)
            except (AnkleCamError, OSError) as exc:  # disk full, unplugged drive: stop writing, keep what is there
                self.error = str(exc)

    def _detect_deferred(self, image):
        try:
            fix = self.detect(image)
        except AnkleCamError:  # the frame is recorded; its markers are then tracked from the video
            return None
        self.deferred += 1
        return fix

    def close(self) -> int:
        if self._closed:
            return self.recorder.frames_written
        self._closed = True
        self.queue.put(None)
        self._thread.join()
        self.recorder.close()
        self.markers.close()
        return self.recorder.frames_written


