"""A UVC webcam as a lab instrument, through OpenCV (V4L2 on Linux, DirectShow on Windows, AVFoundation on macOS).

- **What it records is what the camera sent.** It asks for MJPG 640x480 at 30 fps. Where the backend hands over
  the camera's compressed frame (V4L2 with CAP_PROP_CONVERT_RGB off returns the JPEG buffer itself), each
  Frame carries those bytes (`encoded`) and the recorder stores them untouched; they are decoded once here
  for the live view and the markers. Elsewhere frames are decoded by the backend and re-encoded once by the
  recorder, and the camera's info says so.
- **Timestamps and losses from the driver.** V4L2 stamps each buffer when the frame arrives (CAP_PROP_POS_MSEC,
  on the monotonic clock); that stamp is used when it is on the same clock as time.monotonic(), the
  monotonic clock taken after grab() otherwise (info.clock says which). A gap of more than 1.5 frame periods
  counts the frames the camera lost (Frame.index skips them, `lost_frames` adds them up); a repeated or
  backwards stamp moves the camera to the computer's clock for the rest of the stream, and says so.
- **Locked, read-back settings.** Auto exposure, auto white balance and autofocus off where the camera allows;
  exposure, gain and focus set when given; every value read back into info.settings, and what could not be
  locked is in info.notes. The first frames after opening are thrown away while the exposure settles.
- **Errors people can act on**: USB bandwidth, a camera in use by another program, macOS camera permission,
  Windows' slow Media Foundation (DirectShow is used), each with what to do.

`capture` is the cv2.VideoCapture class by default; tests give a fake device with the same methods.
"""

from __future__ import annotations

import errno
import platform
import time
from collections import deque
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from core.capture.camera import (REQUESTED_FPS, REQUESTED_SIZE, CameraInfo, CameraSourceBase, Frame,
                                 fourcc_text)
from core.capture.view_check import usb_path
from core.errors import CameraError

WARM_UP_S = 0.5  # exposure and white balance settle; these frames are not used
WARM_UP_MAX_FRAMES = 30
LOST_GAP_PERIODS = 1.5  # a gap longer than this many frame periods lost frames
DRIVER_CLOCK_AGREEMENT_S = 2.0  # the driver's stamps are on the monotonic clock when this close to it
STALL_SAID_S = 1.0  # a camera that delivers nothing for this long is said to have stalled


def default_backend() -> int:
    system = platform.system()
    if system == "Linux":
        return cv2.CAP_V4L2
    if system == "Windows":  # Media Foundation takes many seconds to open a webcam; DirectShow does not
        return cv2.CAP_DSHOW
    if system == "Darwin":
        return cv2.CAP_AVFOUNDATION
    return cv2.CAP_ANY


def open_failure_text(device, camera_id: int, *, system: str | None = None) -> str:
    """Why a camera may not open, for the platform: in use, unplugged, macOS's permission."""
    system = system or platform.system()
    text = (f"cannot open camera {device} (camera {camera_id}): is it plugged in, and not in use by another "
            "program (a video call, the system's camera app, another AnkleCam)? Run `anklecam cameras` to list "
            "the cameras")
    if system == "Darwin":
        text += ("; on macOS the terminal or app must be allowed to use the camera: System Settings > Privacy & "
                 "Security > Camera")
    return text


def bandwidth_text(camera_id: int) -> str:
    return (f"camera {camera_id} opened but its stream did not start: with two webcams this is most often USB "
            "bandwidth (the driver says 'No space left on device'). Plug the cameras into separate USB "
            "controllers (ports on different sides of the computer, or one on a powered hub), or lower the "
            "frame rate or size")


def os_error_text(exc: OSError, device, camera_id: int) -> str:
    if exc.errno == errno.ENOSPC:
        return bandwidth_text(camera_id)
    if exc.errno == errno.EBUSY:
        return (f"camera {device} (camera {camera_id}) is in use by another program: close the video call or "
                "camera app that holds it, then reconnect")
    if exc.errno in (errno.EACCES, errno.EPERM):
        return (f"no permission to use camera {device} (camera {camera_id}): on Linux add yourself to the "
                "'video' group (then log in again); on macOS allow camera access in System Settings")
    return f"camera {device} (camera {camera_id}) failed: {exc.strerror or exc}"


# (name, property, value to lock it, what it means): set in this order, each read back
_LOCKS = (("auto exposure", cv2.CAP_PROP_AUTO_EXPOSURE, None, "exposure"),
          ("auto white balance", cv2.CAP_PROP_AUTO_WB, 0.0, "white balance"),
          ("autofocus", cv2.CAP_PROP_AUTOFOCUS, 0.0, "focus"))
_VALUES = (("exposure", cv2.CAP_PROP_EXPOSURE), ("gain", cv2.CAP_PROP_GAIN), ("focus", cv2.CAP_PROP_FOCUS))


@dataclass(frozen=True)
class CameraSettings:
    """What to ask of a camera: None leaves a value as the camera has it. exposure, gain and focus are in the
    backend's own units (V4L2: exposure in 100 us steps)."""

    exposure: float | None = None
    gain: float | None = None
    focus: float | None = None
    lock: bool = True  # auto exposure, auto white balance and autofocus off

    def as_dict(self) -> dict:
        return {"exposure": self.exposure, "gain": self.gain, "focus": self.focus, "lock": self.lock}


PERIOD_WINDOW = 31  # intervals the frame period is the median of: a camera that slows down (dim light) is
# measured at its own rate, not counted as losing every other frame


@dataclass
class _Timing:
    period_s: float  # the asked rate's until the camera's own is measured
    last_t_s: float | None = None
    lost: int = 0
    clock: str = "monotonic"
    notes: list = field(default_factory=list)
    intervals: deque = field(default_factory=lambda: deque(maxlen=PERIOD_WINDOW))

    def period(self) -> float:
        if len(self.intervals) >= 5:
            return float(np.median(self.intervals))
        return self.period_s


class OpenCvCamera(CameraSourceBase):
    """A UVC webcam (or anything cv2.VideoCapture opens: the contract tests feed it a video file)."""

    def __init__(self, device: int | str, camera_id: int = 0, *, size=REQUESTED_SIZE, fps: float = REQUESTED_FPS,
                 fourcc: str = "MJPG", backend: int | None = None, settings: CameraSettings | None = None,
                 lock_exposure: bool = True, capture=None, clock=time.monotonic, warm_up_s: float = WARM_UP_S):
        self.device = device
        self.camera_id = camera_id
        self.size = tuple(size)
        self.fps = float(fps)
        self.fourcc = fourcc
        self.backend = backend
        self.settings = settings or CameraSettings(lock=lock_exposure)
        self._capture_class = capture or cv2.VideoCapture
        self._clock = clock
        self.warm_up_s = warm_up_s
        self._cap = None
        self._index = 0
        self._timing: _Timing | None = None
        self._compressed = False
        self.info = None

    @property
    def is_device(self) -> bool:
        return isinstance(self.device, int)

    @property
    def usb_path(self) -> str:
        """The USB port the camera hangs off (Linux), '' when unknown: a camera is remembered by it."""
        return usb_path(self.device) if self.is_device else ""

    @property
    def lost_frames(self) -> int:
        """Frames the camera lost since it was opened (gaps in its timestamps)."""
        return self._timing.lost if self._timing else 0

    # ---- opening -----------------------------------------------------------------------------------------
    def open(self) -> CameraInfo:
        backend = self.backend if self.backend is not None else (default_backend() if self.is_device else cv2.CAP_ANY)
        try:
            cap = self._capture_class(self.device, backend)
        except OSError as exc:
            raise CameraError(os_error_text(exc, self.device, self.camera_id)) from None
        if not cap.isOpened():
            cap.release()
            raise CameraError(open_failure_text(self.device, self.camera_id))
        notes: list[str] = []
        settings: dict = {}
        try:
            if self.is_device:
                self._ask_format(cap)
                settings = self._lock_and_read_back(cap, backend, notes)
                # the camera's own JPEG bytes: V4L2 hands the buffer over when it is not to convert it
                self._compressed = (self.fourcc == "MJPG" and backend == cv2.CAP_V4L2
                                    and bool(cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)))
            else:
                self._compressed = False
            w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
            fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
            if self.is_device:
                if (w, h) != self.size:
                    notes.append(f"asked for {self.size[0]}x{self.size[1]}, the camera gives {w}x{h}")
                if fps and abs(fps - self.fps) > 0.5:
                    notes.append(f"asked for {self.fps:g} fps, the camera gives {fps:g} fps")
            self._cap = cap
            self._index = 0
            self._timing = _Timing(period_s=1.0 / (fps if fps > 0 else self.fps))
            if self.is_device:
                self._warm_up(notes)
        except OSError as exc:
            cap.release()
            self._cap = None
            raise CameraError(os_error_text(exc, self.device, self.camera_id)) from None
        except CameraError:
            cap.release()
            self._cap = None
            raise
        if self.is_device and not self._compressed:
            notes.append("the camera's compressed frames cannot be taken as they are here: the recording "
                         "re-encodes each frame (JPEG quality 95)")
        name = f"camera {self.device}" if self.is_device else str(self.device).replace("\\", "/").rsplit("/", 1)[-1]
        self.info = CameraInfo(name=name, width=w, height=h, fps=fps, fourcc=fourcc, notes=tuple(notes),
                               clock=self._timing.clock, compressed=self._compressed, settings=settings)
        return self.info

    def _ask_format(self, cap) -> None:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)

    def _lock_and_read_back(self, cap, backend: int, notes: list) -> dict:
        """Lock what the settings ask, set the values given, read every one back: {name: value read}."""
        s = self.settings
        if s.lock:
            for name, prop, value, what in _LOCKS:
                if value is None:  # V4L2's manual exposure mode is 1; DirectShow and others use 0.25
                    value = 1.0 if backend == cv2.CAP_V4L2 else 0.25
                if not cap.set(prop, value) or abs(float(cap.get(prop)) - value) > 1e-6:
                    notes.append(f"this camera does not let its {what} be locked ({name} stays on)")
        for name, prop in _VALUES:
            wanted = getattr(s, name)
            if wanted is not None and (not cap.set(prop, float(wanted)) or
                                       abs(float(cap.get(prop)) - float(wanted)) > 1e-6):
                notes.append(f"asked for {name} {wanted:g}, the camera keeps {float(cap.get(prop)):g}")
        read = {name: float(cap.get(prop)) for name, prop, _, _ in _LOCKS}
        read.update({name: float(cap.get(prop)) for name, prop in _VALUES})
        return read

    def apply_settings(self, settings: CameraSettings) -> tuple[dict, list[str]]:
        """Change exposure, gain or focus while the camera runs (from the thread that reads it): (values read
        back, what the camera would not take)."""
        self._require_open()
        self.settings = settings
        notes: list[str] = []
        backend = self.backend if self.backend is not None else default_backend()
        read = self._lock_and_read_back(self._cap, backend, notes) if self.is_device else {}
        self.info = replace(self.info, settings=read)
        return read, notes

    def _warm_up(self, notes: list) -> None:
        """Frames while the exposure settles are thrown away; the first grab tells whether the stream
        started at all (USB bandwidth) and whether the compressed bytes decode."""
        start = self._clock()
        for n in range(WARM_UP_MAX_FRAMES):
            if not self._cap.grab():
                raise CameraError(bandwidth_text(self.camera_id) if n == 0 else
                                  f"camera {self.camera_id} stopped delivering frames right after opening: "
                                  "check its cable, then reconnect")
            if n == 0:
                self._first_frame_checks(notes)
            else:
                self._frame_time(self._clock())  # the camera's own rate, learnt before the first frame is used
            if self._clock() - start >= self.warm_up_s:
                break
        self._timing.lost, self._timing.last_t_s = 0, None
        self._timing.notes.clear()
        self._index = 0

    def _first_frame_checks(self, notes: list) -> None:
        ok, raw = self._cap.retrieve()
        if not ok or raw is None:
            raise CameraError(f"camera {self.camera_id} delivered a frame that cannot be decoded")
        # the JPEG buffer itself, that decodes: some webcams leave out the Huffman tables, some drivers convert
        # anyway (a set() that said yes and did nothing)
        if self._compressed and (np.asarray(raw).ndim == 3 or _decode(raw) is None):
            self._cap.set(cv2.CAP_PROP_CONVERT_RGB, 1)
            self._compressed = False
        t_driver = self._driver_time_s()
        if t_driver is not None and abs(t_driver - self._clock()) < DRIVER_CLOCK_AGREEMENT_S:
            self._timing.clock = "driver"
        elif t_driver is not None:
            notes.append("the driver's frame timestamps are on another clock: frames are timed by the computer's "
                         "clock when grabbed")

    def _driver_time_s(self) -> float | None:
        if not self.is_device:
            return None
        ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        return ms / 1000.0 if ms > 0 else None

    # ---- reading -----------------------------------------------------------------------------------------
    def read(self) -> Frame | None:
        self._require_open()
        try:
            grabbed = self._cap.grab()
        except OSError as exc:
            raise CameraError(os_error_text(exc, self.device, self.camera_id)) from None
        if not grabbed:
            if self.is_device:
                raise CameraError(f"camera {self.camera_id} ({self.info.name}) stopped delivering frames: "
                                  "check its cable, then reconnect")
            return None
        t_grab = self._clock()
        ok, raw = self._cap.retrieve()
        if not ok or raw is None:
            raise CameraError(f"camera {self.camera_id} ({self.info.name}) delivered a frame that cannot be "
                              "decoded")
        encoded = None
        image = raw
        if self._compressed:
            encoded = np.asarray(raw).tobytes()
            image = _decode(raw)
            if image is None:
                raise CameraError(f"camera {self.camera_id} ({self.info.name}) delivered a JPEG frame that cannot "
                                  "be decoded")
        t = self._frame_time(t_grab)
        frame = Frame(self.camera_id, self._index, t, image, encoded=encoded)
        self._index += 1
        return frame

    def _frame_time(self, t_grab: float) -> float:
        """The frame's time, and the frames lost before it (the index skips them)."""
        timing = self._timing
        t = t_grab
        if timing.clock == "driver":
            t_driver = self._driver_time_s()
            if t_driver is None or (timing.last_t_s is not None and t_driver <= timing.last_t_s):
                timing.clock = "monotonic"
                timing.notes.append(f"the driver repeated a frame timestamp at frame {self._index}: from there "
                                    "frames are timed by the computer's clock")
            else:
                t = t_driver
        if timing.last_t_s is not None:
            gap = t - timing.last_t_s
            period = timing.period()
            timing.intervals.append(gap)
            if gap > LOST_GAP_PERIODS * period:
                lost = int(round(gap / period)) - 1
                timing.lost += lost
                self._index += lost
                if gap >= STALL_SAID_S:
                    timing.notes.append(f"camera {self.camera_id} delivered nothing for {gap:.1f} s at frame "
                                        f"{self._index} ({lost} frames lost)")
        timing.last_t_s = t
        return t

    @property
    def measured_fps(self) -> float:
        """The rate the camera really delivers (from its recent frame intervals), 0 before there are any."""
        if self._timing is None or len(self._timing.intervals) < 5:
            return 0.0
        return 1.0 / self._timing.period()

    @property
    def jitter_ms(self) -> float:
        """SD of the recent frame intervals (ms), NaN before there are any."""
        if self._timing is None or len(self._timing.intervals) < 5:
            return float("nan")
        return float(np.std(self._timing.intervals) * 1000.0)

    @property
    def timing_notes(self) -> list[str]:
        """What happened to the timing while reading (a repeated stamp, a stall), for the trial's notes."""
        return list(self._timing.notes) if self._timing else []

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self.info = None


def _decode(raw) -> np.ndarray | None:
    """BGR (H, W, 3) from a camera's JPEG buffer (1, N) or (N,) uint8; None when it is no JPEG that decodes."""
    arr = np.asarray(raw)
    if arr.ndim == 3:
        return None
    flat = arr.reshape(-1)
    if flat.size < 4 or flat[0] != 0xFF or flat[1] != 0xD8:
        return None
    image = cv2.imdecode(flat, cv2.IMREAD_COLOR)
    return image if image is not None and image.ndim == 3 else None


def list_cameras(max_index: int = 8) -> list[CameraInfo]:
    """Probe device indices 0..max_index-1 and describe the ones that open (slow on some systems)."""
    found = []
    for index in range(max_index):
        cam = OpenCvCamera(index, index, settings=CameraSettings(lock=False), warm_up_s=0.0)
        try:
            found.append(cam.open())
        except CameraError:
            continue
        finally:
            cam.close()
    return found


@dataclass(frozen=True)
class CameraCheck:
    """What a camera really does over a few seconds: its delivered format, measured frame rate, lost frames,
    timestamp jitter (SD of the frame intervals, ms), its clock, what could be locked, and whether its own
    compressed frames can be recorded."""

    name: str
    width: int
    height: int
    fourcc: str
    fps_asked: float
    fps_reported: float
    fps_measured: float
    frames: int
    lost_frames: int
    jitter_ms: float
    clock: str
    compressed: bool
    settings: dict
    notes: tuple

    def as_dict(self) -> dict:
        return dict(self.__dict__, notes=list(self.notes))

    def text(self) -> str:
        lines = [f"{self.name}: {self.width}x{self.height} {self.fourcc}, asked {self.fps_asked:g} fps, reported "
                 f"{self.fps_reported:g}, measured {self.fps_measured:.1f} fps over {self.frames} frames",
                 f"  lost frames {self.lost_frames}, timestamp jitter {self.jitter_ms:.2f} ms, timed by the "
                 f"{'driver' if self.clock == 'driver' else 'computer'}'s clock",
                 "  records " + ("the camera's own JPEG frames" if self.compressed else
                                 "re-encoded frames (the camera's own cannot be taken here)"),
                 "  settings: " + ", ".join(f"{k} {v:g}" for k, v in self.settings.items())]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def check_camera(camera: OpenCvCamera, seconds: float = 10.0) -> CameraCheck:
    """Open the camera, read it for `seconds` (its own clock), close it, and say what it did."""
    with camera as cam:
        info = cam.info
        times = []
        start = None
        while True:
            frame = cam.read()
            if frame is None:
                break
            times.append(frame.t_capture_s)
            start = times[0] if start is None else start
            if frame.t_capture_s - start >= seconds:
                break
        intervals = np.diff(times)
        jitter = float(np.std(intervals) * 1000.0) if intervals.size > 1 else float("nan")
        measured = float(1.0 / np.median(intervals)) if intervals.size else 0.0
        return CameraCheck(name=info.name, width=info.width, height=info.height, fourcc=info.fourcc,
                           fps_asked=camera.fps, fps_reported=info.fps, fps_measured=measured, frames=len(times),
                           lost_frames=cam.lost_frames, jitter_ms=jitter, clock=info.clock,
                           compressed=info.compressed, settings=dict(info.settings),
                           notes=tuple(info.notes) + tuple(cam.timing_notes))
