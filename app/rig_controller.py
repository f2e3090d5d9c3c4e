"""The two cameras of the rig: their capture threads (started, stopped, reconnected after an unplug), the
newest frame of each, what each really delivers (CameraInfo), and whether each is as it was calibrated (its
image size and rate, its view). The main window, the calibration wizard and the camera settings dialog read the
cameras here; the trial service gets every marker fix from here."""

from __future__ import annotations

from PySide6.QtCore import QObject, Signal

from app.capture import CameraThread
from core.capture.view_check import camera_record
from core.study.session import Action, allows
from core.sway.live import pair_gap_s

DEFAULT_FORMAT = ((640, 480), 30.0)  # a camera that has not said what it delivers is recorded as this


class RigController(QObject):
    said = Signal(str)  # a message for the trial panel
    noticed = Signal(str, str)  # title, text: said in a non-modal dialog
    camera_stopped = Signal(int)  # the slot whose camera failed (the trial in hand was interrupted, frames kept)

    def __init__(self, sources, service):
        super().__init__()
        self.sources = sources
        self.service = service
        self.threads: list[CameraThread] = []
        self.newest: list = [None, None]  # per slot (Frame, MarkerFix), the newest to arrive
        self.camera_info: dict = {}  # slot -> CameraInfo, as each camera last opened
        self._views_checked: set = set()  # (calibration id, slot) whose view was compared with the calibration
        self._formats_said: set[str] = set()

    # ---- the capture threads -----------------------------------------------------------------------------
    def start(self) -> None:
        self.threads = [CameraThread(src, k, self.service.live.detect) for k, src in enumerate(self.sources)]
        for cam in self.threads:
            cam.worker.frame_captured.connect(self._on_frame)
            cam.worker.camera_opened.connect(self._on_camera_opened)
            cam.worker.camera_failed.connect(self._on_camera_failed)
        for cam in self.threads:
            cam.start()

    def stop(self) -> None:
        for cam in self.threads:
            cam.stop()

    def reconnect(self) -> bool:
        """Stop both capture threads and open the cameras again (after one was unplugged and plugged back);
        refused while a trial records."""
        if allows(self.service.state, Action.STOP):
            self.said.emit("stop the recording before reconnecting the cameras")
            return False
        self.stop()
        for tracker in self.service.live.trackers:
            tracker.reset()
        self.newest = [None, None]
        self._views_checked.clear()  # a camera plugged back in may have been moved meanwhile
        self.start()
        self.said.emit("cameras reconnected")
        return True

    def worker(self, slot: int):
        return self.threads[slot].worker

    def adjustable(self, slot: int) -> bool:
        """Whether the camera has an exposure and gain to set (a simulated one has none)."""
        return hasattr(self.worker(slot).source, "apply_settings")

    def ready(self) -> bool:
        """Both cameras deliver frames."""
        return all(n is not None for n in self.newest)

    def newest_image(self, slot: int):
        return self.newest[slot][0].image if self.newest[slot] is not None else None

    def newest_frame_t_s(self) -> float | None:
        return max((n[0].t_capture_s for n in self.newest if n is not None), default=None)

    def gap_s(self) -> float:
        """Frame pairs further apart than this are a gap in the live plot (core.sway.live.pair_gap_s)."""
        return pair_gap_s(info.fps for info in self.camera_info.values() if info is not None)

    # ---- recording ---------------------------------------------------------------------------------------
    def formats(self) -> list[tuple[tuple[int, int], float]]:
        """Per camera ((width, height) px, fps) as it delivers them, for the recording."""
        formats = []
        for cam in self.threads:
            info = cam.worker.source.info
            formats.append(((info.width, info.height), info.fps) if info else DEFAULT_FORMAT)
        return formats

    def infos(self) -> list:
        return [cam.worker.source.info for cam in self.threads]

    def attach(self, sinks) -> None:
        """The capture threads put their frames into the recording's sinks from now on."""
        for sink, cam in zip(sinks, self.threads):
            cam.worker.tally.start(sink.start_s)  # the share lost is of this trial's frames
            cam.worker.attach_sink(sink)

    def detach(self) -> None:
        for cam in self.threads:
            cam.worker.attach_sink(None)

    def camera_records(self) -> tuple:
        """What to keep of each camera with a new calibration (its info, USB port and a frame of its view)."""
        records = []
        for slot, cam in enumerate(self.threads):
            info, newest = self.camera_info.get(slot), self.newest[slot]
            records.append(camera_record(info, newest[0].image, getattr(cam.worker.source, "usb_path", ""))
                           if info is not None and newest is not None else None)
        return tuple(records)

    # ---- checks against the calibration ------------------------------------------------------------------
    def check_views(self) -> None:
        """Once per camera and calibration, as its first frame arrives: is it as it was calibrated?"""
        for slot, newest in enumerate(self.newest):
            key = (self.service.calibration_id, slot)
            if newest is None or key in self._views_checked or slot not in self.camera_info:
                continue
            self._views_checked.add(key)
            problems = self.service.check_camera_view(slot, self.camera_info[slot], newest[0].image)
            if problems:
                self.said.emit(problems[0])
                self.noticed.emit("Camera changed since calibration", "\n\n".join(problems))

    def check_formats(self) -> None:
        """A camera that delivers another size than it was calibrated at cannot be measured with; another
        frame rate can, coarser. Both are said at once, in a dialog, each once."""
        new = [p for p in self.service.check_cameras(self.camera_info) if p not in self._formats_said]
        if new:
            self._formats_said.update(new)
            self.said.emit(new[0])
            self.noticed.emit("Camera format", "\n\n".join(new))

    # ---- the capture threads' signals --------------------------------------------------------------------
    def _on_frame(self, frame, fix) -> None:
        slot = frame.camera_id if frame.camera_id in (0, 1) else 0
        self.newest[slot] = (frame, fix)
        self.service.add_fix(slot, fix, frame.t_capture_s)

    def _on_camera_opened(self, slot: int, info) -> None:
        self.camera_info[slot] = info
        self.check_formats()

    def _on_camera_failed(self, slot: int, message: str) -> None:
        self.service.interrupt(message)
        named = message if message.startswith(f"camera {slot}") else f"camera {slot}: {message}"
        self.said.emit(f"{named}. Every frame recorded so far was kept.")
        self.camera_stopped.emit(slot)
        self.noticed.emit("Camera stopped", f"Camera {slot} stopped:\n{message}\n\nThe frames recorded so far are "
                                            "kept. Check the cable, then press Reconnect cameras.")
