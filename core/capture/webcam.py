"""A UVC webcam as a lab instrument, through OpenCV: V4L2 on Linux, DirectShow on Windows, AVFoundation on macOS
(Media Foundation when asked for). What each backend does is taken from its source in OpenCV (modules/videoio/src:
cap_v4l.cpp, cap_dshow.cpp, cap_msmf.cpp, cap_avfoundation_mac.mm); `Backend` and `_LOCKS` hold the differences.

- **What it records is what the camera sent.** It asks for MJPG 640x480 at 30 fps, in the order the backend
  needs (DirectShow loses the format asked for when the size or rate is set after it), and reads back what is
  delivered: another format, size or rate is said with its consequence. Where the backend hands over the
  camera's compressed frame (V4L2 and Media Foundation with CAP_PROP_CONVERT_RGB off), each Frame carries
  those bytes (`encoded`) and the recorder stores them untouched; elsewhere frames are decoded by the backend
  and re-encoded once by the recorder, and the camera's info says so.
- **Frame times when the frame is known to have arrived**: the driver's stamp where the backend gives one
  (V4L2's buffer time, on the monotonic clock; Media Foundation's sample time, moved onto the monotonic clock
  by the offset measured while the exposure settles), else the monotonic clock right after the call that waits
  for the frame (grab() on V4L2, Media Foundation and AVFoundation, retrieve() on DirectShow, whose grab() does
  not wait). A DirectShow frame that was already waiting is timed on the camera's frame grid. A gap of more
  than 1.5 frame periods counts the frames the camera lost (`lost_frames`; Frame.index skips them).
- **A bad frame is skipped**: one that does not decode (V4L2 hands over incomplete buffers) is counted
  (`undecodable_frames`, and as lost) and the next is read; only a run of them is an error.
- **Settled, then locked, settings.** The camera streams with its automatics on for `warm_up_s` (1.5 s), then
  auto exposure, auto white balance and autofocus are switched off where the backend allows, keeping the values
  the automatics reached (or the remembered ones); each is read back in the backend's own units and meaning,
  and what could not be locked or read is in info.notes.
- **Errors people can act on**: USB bandwidth, a camera in use, no permission (Linux's video group, macOS's
  camera privacy), each with what to do.

`capture` is the cv2.VideoCapture class by default; tests give a fake device per backend with the same methods.
Counters read by the app while a camera runs: `lost_frames`, `undecodable_frames`, `measured_fps`, `jitter_ms`.
"""

from __future__ import annotations

import math
import os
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

WARM_UP_S = 1.5  # the camera streams with its automatics on this long, then they are locked (the first frames
# after opening are dark or tinted while auto exposure and white balance find the scene)
LOST_GAP_PERIODS = 1.5  # a gap longer than this many frame periods lost frames
DRIVER_CLOCK_AGREEMENT_S = 2.0  # the driver's stamps are on the monotonic clock when this close to it
STALL_SAID_S = 1.0  # a camera that delivers nothing for this long is said to have stalled
WAITED_S = 1e-3  # the call that waits took longer than this: it returned when the frame arrived
NO_FRAME_GIVE_UP_S = 2.0  # nothing for this long ends the stream (the capture thread's stop waits 3 s)
V4L2_SELECT_TIMEOUT_S = 2  # OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT: V4L2's grab() waits 10 s for a frame by default
MAX_UNDECODABLE_IN_ROW = 30  # a second of frames that do not decode is a broken camera, not a hiccup


@dataclass(frozen=True)
class Backend:
    """What differs between OpenCV's camera backends (each field says the source function it comes from)."""

    name: str
    label: str
    wait_in_retrieve: bool  # DirectShow: grabFrame() only checks the device; retrieveFrame() -> getPixels waits
    format_order: tuple  # the order the format is asked in
    passthrough: bool  # CONVERT_RGB off hands over the native buffer (V4L2 retrieveFrame, MSMF retrieveVideoFrame)
    exposure_unit: str  # CAP_PROP_EXPOSURE's unit on this backend ("" when it cannot be set)
    exposure_range: tuple | None  # a sensible slider range in that unit
    grab_may_time_out: bool = False  # AVFoundation: grabFrame(1) gives up after 1 s without a new frame


# cap_v4l.cpp: FOURCC and the size each reset the stream (setProperty / icvSetFrameSize -> v4l2_reset), FPS is
# VIDIOC_S_PARM; EXPOSURE is V4L2_CID_EXPOSURE_ABSOLUTE, in 100 us
V4L2_BUFFERS = 10  # MAX_V4L_BUFFERS of cap_v4l.cpp
V4L2 = Backend("V4L2", "Video4Linux2", False, ("fourcc", "width", "height", "fps"), True, "x 0.1 ms", (1, 2000))
# cap_dshow.cpp setProperty: a FOURCC set reconfigures at once at the current size; a later size set calls
# setupDeviceFourcc(w, h, -1) and an FPS set setupDevice(w, h), both walking the subtypes from RGB24 (YUY2 before
# MJPG): so the rate, then the size, then the format. EXPOSURE is IAMCameraControl's, in log2 seconds
DSHOW = Backend("DirectShow", "DirectShow", True, ("fps", "width", "height", "fourcc"), False, "log2 s", (-13, 0))
# cap_msmf.cpp: size and rate pick the best native type (configureVideoOutput); a FOURCC set is taken as an output
# mode and fails while converting; CONVERT_RGB off gives the native type's buffer
MSMF = Backend("MSMF", "Media Foundation", False, ("width", "height", "fps"), True, "log2 s", (-13, 0))
# cap_avfoundation_mac.mm setProperty: width, height and fps only; frames always 32BGRA converted to BGR
AVFOUNDATION = Backend("AVFoundation", "AVFoundation", False, ("width", "height", "fps"), False, "", None, True)
ANY = Backend("any", "OpenCV", False, (), False, "", None)  # a video file: nothing is asked of it
BACKENDS = {cv2.CAP_V4L2: V4L2, cv2.CAP_DSHOW: DSHOW, cv2.CAP_MSMF: MSMF, cv2.CAP_AVFOUNDATION: AVFOUNDATION}


def backend_rules(backend: int | None) -> Backend:
    return BACKENDS.get(backend, ANY)


def exposure_control(backend_name: str) -> tuple[str, tuple] | None:
    """(unit, slider range) of CAP_PROP_EXPOSURE on a backend, by its name; None where it cannot be set."""
    rules = next((b for b in BACKENDS.values() if b.name == backend_name), None)
    if rules is None or not rules.exposure_unit:
        return None
    return rules.exposure_unit, rules.exposure_range


def default_backend() -> int:
    system = platform.system()
    if system == "Linux":
        return cv2.CAP_V4L2
    if system == "Windows":  # Media Foundation takes many seconds to open a webcam; DirectShow does not
        return cv2.CAP_DSHOW
    if system == "Darwin":
        return cv2.CAP_AVFOUNDATION
    return cv2.CAP_ANY


def _node_state(path: str) -> str:
    """'missing', 'no access' or 'present': what the device node tells when V4L2 would not open it."""
    if not os.path.exists(path):
        return "missing"
    return "present" if os.access(path, os.R_OK | os.W_OK) else "no access"


def open_failure_text(device, camera_id: int, *, system: str | None = None) -> str:
    """Why a camera may not open, for the platform. OpenCV raises nothing: isOpened() is false (V4L2 logs 'device
    is busy' for a camera in use), so on Linux the device node tells the causes apart."""
    system = system or platform.system()
    head = f"cannot open camera {device} (camera {camera_id})"
    if system == "Linux" and isinstance(device, int):
        node = f"/dev/video{device}"
        state = _node_state(node)
        if state == "missing":
            return f"{head}: there is no {node}: is it plugged in? Run `anklecam cameras` to list the cameras"
        if state == "no access":
            return (f"{head}: no permission to use {node}: add yourself to the 'video' group (sudo usermod -aG video "
                    "$USER), then log out and in again")
        return (f"{head}: {node} is there but would not start; most often another program has it (a video call, "
                "the camera app, another AnkleCam): close it, then reconnect")
    text = (f"{head}: is it plugged in, and not in use by another program (a video call, the system's camera app, "
            "another AnkleCam)? Run `anklecam cameras` to list the cameras")
    if system == "Darwin":
        text += ("; on macOS the terminal or app must be allowed to use the camera: System Settings > Privacy & "
                 "Security > Camera")
    return text


def bandwidth_text(camera_id: int) -> str:
    return (f"camera {camera_id} opened but its stream did not start: with two webcams this is most often USB "
            "bandwidth (Linux logs 'No space left on device'). Plug the cameras into separate USB controllers "
            "(ports on opposite sides of the computer; a hub shares the port it hangs off, so two cameras on one "
            "hub share one controller), or make sure both send MJPG (`anklecam cameras --check`)")


def stopped_text(camera_id: int, name: str) -> str:
    return f"camera {camera_id} ({name}) stopped delivering frames: check its cable, then reconnect"


@dataclass(frozen=True)
class Lock:
    """How one automatic is switched off on a backend. switch: the property (None: OpenCV has none there); off:
    its value for off; value: the property holding what the automatic reached, set again after switching off;
    check: how to tell it is off: 'equals' (it reads back `off`), 'manual flag' (it reads back
    CameraControl_Flags_Manual, 2), 'answer' (no getter: the set's answer only)."""

    what: str
    key: str
    switch: int | None
    off: float
    value: int | None
    check: str


_LOCKS = {
    # cap_v4l.cpp capPropertyToV4L2: EXPOSURE_AUTO's menu (1 manual), AUTO_WHITE_BALANCE, FOCUS_AUTO: raw values
    "V4L2": (Lock("exposure", "auto exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 1.0, cv2.CAP_PROP_EXPOSURE, "equals"),
             Lock("white balance", "auto white balance", cv2.CAP_PROP_AUTO_WB, 0.0, cv2.CAP_PROP_WB_TEMPERATURE,
                  "equals"),
             Lock("focus", "autofocus", cv2.CAP_PROP_AUTOFOCUS, 0.0, cv2.CAP_PROP_FOCUS, "equals")),
    # cap_dshow.cpp: AUTO_EXPOSURE is set (1 auto, else manual: opencv PR #22635) but getProperty has no case
    # (-1); AUTO_WB off sets the driver's default white balance (PR #23300), so the reached one is set again;
    # AUTOFOCUS reads back the flags of CameraControl_Focus
    "DirectShow": (Lock("exposure", "auto exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 0.0, cv2.CAP_PROP_EXPOSURE,
                        "answer"),
                   Lock("white balance", "auto white balance", cv2.CAP_PROP_AUTO_WB, 0.0,
                        cv2.CAP_PROP_WHITE_BALANCE_BLUE_U, "equals"),
                   Lock("focus", "autofocus", cv2.CAP_PROP_AUTOFOCUS, 0.0, cv2.CAP_PROP_FOCUS, "manual flag")),
    # cap_msmf.cpp: AUTO_EXPOSURE / AUTOFOCUS set the exposure / focus itself to the value given, and
    # readComplexPropery returns the control's default, never its current value: an automatic is switched off only
    # by setting a known value (EXPOSURE, FOCUS with the manual flag); there is no AUTO_WB
    "MSMF": (Lock("exposure", "auto exposure", None, 0.0, cv2.CAP_PROP_EXPOSURE, "answer"),
             Lock("white balance", "auto white balance", None, 0.0, None, "answer"),
             Lock("focus", "autofocus", None, 0.0, cv2.CAP_PROP_FOCUS, "answer")),
    # cap_avfoundation_mac.mm setProperty: no exposure, white balance or focus at all
    "AVFoundation": (),
}
_VALUES = (("exposure", cv2.CAP_PROP_EXPOSURE), ("gain", cv2.CAP_PROP_GAIN), ("focus", cv2.CAP_PROP_FOCUS))
_MANUAL_FLAG = 2.0  # CameraControl_Flags_Manual


@dataclass(frozen=True)
class CameraSettings:
    """What to ask of a camera: None leaves a value as the camera has it. exposure, gain and focus are in the
    backend's own units (V4L2: exposure in 100 us steps; DirectShow and Media Foundation: log2 seconds);
    backend: the backend they are for ("" any): values for another backend are not set."""

    exposure: float | None = None
    gain: float | None = None
    focus: float | None = None
    lock: bool = True  # auto exposure, auto white balance and autofocus off, once they have settled
    backend: str = ""

    def as_dict(self) -> dict:
        return {"exposure": self.exposure, "gain": self.gain, "focus": self.focus, "lock": self.lock,
                "backend": self.backend}


PERIOD_WINDOW = 31  # intervals the frame period is the median of: a camera that slows down (dim light) is
# measured at its own rate, not counted as losing every other frame


@dataclass
class _Timing:
    period_s: float  # the asked rate's until the camera's own is measured
    last_t_s: float | None = None
    last_stamp_s: float | None = None
    lost: int = 0
    clock: str = "monotonic"
    offset_s: float = 0.0  # added to the driver's stamps (another clock's) to put them on the monotonic clock
    anchor_s: float | None = None  # the arrival of the last frame whose wait was seen: the camera's frame grid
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
        self._rules = ANY
        self._undecodable = 0
        self._read_end_s: float | None = None
        self._warming = False
        self._native_fourcc = ""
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
        """Frames lost since the camera was opened (gaps in its frame times; undecodable frames among them)."""
        return self._timing.lost if self._timing else 0

    @property
    def undecodable_frames(self) -> int:
        """Frames that arrived but did not decode, skipped (they are in lost_frames too)."""
        return self._undecodable

    @property
    def backend_name(self) -> str:
        return self._rules.name

    # ---- opening -----------------------------------------------------------------------------------------
    def _backend_id(self) -> int:
        return self.backend if self.backend is not None else (default_backend() if self.is_device else cv2.CAP_ANY)

    def open(self) -> CameraInfo:
        backend = self._backend_id()
        self._rules = backend_rules(backend) if self.is_device else ANY
        if self._rules is V4L2:  # read once per process by cap_v4l.cpp tryIoctl; a user's own value is kept
            os.environ.setdefault("OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", str(V4L2_SELECT_TIMEOUT_S))
        cap = self._capture_class(self.device, backend)
        if not cap.isOpened():
            cap.release()
            raise CameraError(open_failure_text(self.device, self.camera_id))
        notes: list[str] = []
        settings: dict = {}
        self._cap = cap
        self._index = 0
        self._undecodable = 0
        self._compressed = False
        self._native_fourcc = ""
        try:
            if self.is_device:
                self._ask_format(cap)
                self._compressed = self._ask_passthrough(cap)
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            fps = fps if fps > 0 else 0.0
            delivered = self._delivered_fourcc(cap)
            self._timing = _Timing(period_s=1.0 / (fps if fps > 0 else self.fps))
            if self.is_device:
                notes += self._format_notes(w, h, fps, delivered)
                self._warm_up(notes)
                settings = self._lock_and_read_back(cap, notes)
        except CameraError:
            cap.release()
            self._cap = None
            raise
        if self.is_device and not self._compressed:
            notes.append(self._reencode_note(delivered))
        name = f"camera {self.device}" if self.is_device else str(self.device).replace("\\", "/").rsplit("/", 1)[-1]
        self.info = CameraInfo(name=name, width=w, height=h, fps=fps, fourcc=delivered, notes=tuple(notes),
                               clock=self._timing.clock, compressed=self._compressed, settings=settings,
                               backend=self._rules.name if self.is_device else "")
        return self.info

    def _ask_format(self, cap) -> None:
        asked = {"fourcc": (cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc)),
                 "width": (cv2.CAP_PROP_FRAME_WIDTH, self.size[0]), "height": (cv2.CAP_PROP_FRAME_HEIGHT, self.size[1]),
                 "fps": (cv2.CAP_PROP_FPS, self.fps)}
        for name in self._rules.format_order:
            cap.set(*asked[name])
        # V4L2: the most buffers cap_v4l.cpp takes (CAP_PROP_BUFFERSIZE 1..MAX_V4L_BUFFERS, then v4l2_reset), not
        # its default of 4 (DEFAULT_V4L_BUFFERS): on a busy machine the capture thread can wait a few hundred ms
        # for a core or the interpreter lock; 10 buffers hold 0.33 s at 30 fps, where 4 lose what is over 0.13 s
        if self._rules is V4L2:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, V4L2_BUFFERS)

    def _ask_passthrough(self, cap) -> bool:
        """Ask for the camera's own buffers (CONVERT_RGB off) where the backend hands them over and they are
        MJPG; the first frame decides for good (_next_frame)."""
        if not self._rules.passthrough or self.fourcc != "MJPG":
            return False
        if self._rules is V4L2:
            return fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)) == "MJPG" and bool(cap.set(cv2.CAP_PROP_CONVERT_RGB, 0))
        # Media Foundation: off, FOURCC reads the native type chosen; a native type that is not MJPG is converted
        if cap.set(cv2.CAP_PROP_CONVERT_RGB, 0):
            self._native_fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
            if self._native_fourcc == "MJPG":
                return True
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 1)
        return False

    def _delivered_fourcc(self, cap) -> str:
        text = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        if self._rules is AVFOUNDATION:  # getProperty gives 0 for FOURCC; frames are 32BGRA converted to BGR
            return "BGRA"
        if self._rules is MSMF and self._native_fourcc:  # converting, FOURCC reads RGB24: the camera's own type
            return self._native_fourcc
        return text

    def _format_notes(self, w: int, h: int, fps: float, delivered: str) -> list[str]:
        notes = []
        if (w, h) != self.size:
            notes.append(f"asked for {self.size[0]}x{self.size[1]}, the camera gives {w}x{h}")
        if fps and abs(fps - self.fps) > 0.5:
            notes.append(f"asked for {self.fps:g} fps, the camera gives {fps:g} fps")
        if self.fourcc == "MJPG" and delivered not in ("MJPG", "BGRA", "RGB24"):
            mb_s = w * h * 2 * (fps or self.fps) / 1e6
            why = {"V4L2": "the camera refused MJPG and V4L2 fell back to what it takes",
                   "DirectShow": "DirectShow set up the first format the camera takes",
                   "MSMF": "Media Foundation chose this native format (it picks by size and rate)"}
            why = why.get(self._rules.name, "")
            notes.append(f"the camera runs {delivered}, not MJPG ({why}): uncompressed {w}x{h} at {fps or self.fps:g} "
                         f"fps is about {mb_s:.0f} MB/s, so two such cameras on one USB controller may not start or "
                         "may lose frames: give each camera its own controller")
        return notes

    def _reencode_note(self, delivered: str) -> str:
        why = {"DirectShow": "DirectShow decodes every frame before OpenCV gets it",
               "AVFoundation": "macOS hands over decoded frames only",
               "MSMF": "Media Foundation decodes the camera's frames here"}.get(self._rules.name, "")
        if delivered not in ("MJPG", "BGRA", "RGB24"):
            why = f"the camera sends {delivered}, not JPEG"
        elif not why:
            why = "the camera's own JPEG frames cannot be taken here"
        return f"{why}: the recording re-encodes each frame (JPEG quality 95)"

    # ---- settings ----------------------------------------------------------------------------------------
    def _lock_and_read_back(self, cap, notes: list) -> dict:
        """Switch the automatics off keeping what they reached (settings.lock), set the values given, read every
        one back in the backend's meaning: {name: value} (0 off / 1 on for the automatics; a value the backend
        cannot read is left out)."""
        s = self.settings
        given = {name: getattr(s, name) for name, _ in _VALUES
                 if getattr(s, name) is not None and s.backend in ("", self._rules.name)}
        read: dict = {}
        set_values: set = set()
        if s.lock:
            locks = _LOCKS.get(self._rules.name, ())
            if not locks:
                notes.append(f"{self._rules.label} gives OpenCV no control of exposure, white balance or focus: "
                             "they stay automatic (keep the light steady and even)")
            for lock in locks:
                state = self._lock(cap, lock, given, notes)
                if state is not None:
                    read[lock.key] = state
                if state == 0.0 and lock.switch is None and lock.value is not None:
                    set_values.add(lock.value)
        for name, prop in _VALUES:
            if name not in given or prop in set_values:
                continue
            if not cap.set(prop, float(given[name])):
                notes.append(f"this camera does not let its {name} be set to {given[name]:g} through "
                             f"{self._rules.label}")
                continue
            set_values.add(prop)
            if self._rules is not MSMF:
                back = float(cap.get(prop))
                if abs(back - float(given[name])) > 0.5:
                    notes.append(f"asked for {name} {given[name]:g}, the camera keeps {back:g}")
        read.update(self._read_settings(cap, set_values, given))
        return read

    def _lock(self, cap, lock: Lock, given: dict, notes: list) -> float | None:
        """Switch one automatic off: 0.0 when it is off, 1.0 when it stays on, None when nobody can tell."""
        name_of = {cv2.CAP_PROP_EXPOSURE: "exposure", cv2.CAP_PROP_FOCUS: "focus"}
        if lock.switch is None:  # Media Foundation: only a known value locks
            wanted = given.get(name_of.get(lock.value, ""))
            if lock.value is None:
                notes.append(f"{self._rules.label} gives OpenCV no control of the {lock.what}: it stays automatic")
                return None
            if wanted is None:
                notes.append(f"{self._rules.label} cannot switch off this camera's automatic {lock.what} without "
                             f"a value for it (it reads back defaults only), so it stays automatic: set it in "
                             "Camera settings, or use DirectShow")
                return None
            if cap.set(lock.value, float(wanted)):
                return 0.0
            notes.append(f"this camera does not let its {lock.what} be locked ({lock.key} stays on)")
            return 1.0
        reached = float(cap.get(lock.value)) if lock.value is not None else None
        answer = bool(cap.set(lock.switch, lock.off))
        if answer and reached is not None and reached != -1.0:
            cap.set(lock.value, reached)  # the value the automatic reached (DirectShow's AUTO_WB off sets another)
        locked = answer if lock.check == "answer" else answer and self._automatic_state(cap, lock) == 0.0
        if not locked:
            notes.append(f"this camera does not let its {lock.what} be locked ({lock.key} stays on)")
        return 0.0 if locked else 1.0

    @staticmethod
    def _automatic_state(cap, lock: Lock) -> float | None:
        """An automatic as the backend reads it back: 0.0 off, 1.0 on, None when it cannot be read."""
        if lock.switch is None or lock.check == "answer":
            return None
        back = float(cap.get(lock.switch))
        if lock.check == "manual flag":  # cap_dshow.cpp: the flags; 1 auto, 2 manual, 3 auto and manual
            return None if back == -1.0 else 0.0 if back == _MANUAL_FLAG else 1.0
        return None if back == -1.0 else 0.0 if abs(back - lock.off) < 1e-6 else 1.0

    def _read_settings(self, cap, set_values: set, given: dict | None = None) -> dict:
        """exposure, gain and focus as the camera has them (Media Foundation reads back defaults: there, the values
        set; macOS: none)."""
        read = {}
        if not self.settings.lock:
            for lock in _LOCKS.get(self._rules.name, ()):
                state = self._automatic_state(cap, lock)
                if state is not None:
                    read[lock.key] = state
        for name, prop in _VALUES:
            if self._rules is MSMF:
                if prop in set_values and given and name in given:
                    read[name] = float(given[name])
            elif self._rules is not AVFOUNDATION:
                value = float(cap.get(prop))
                if value != -1.0:  # OpenCV's "not available"
                    read[name] = value
        return read

    def apply_settings(self, settings: CameraSettings) -> tuple[dict, list[str]]:
        """Change exposure, gain or focus while the camera runs (from the thread that reads it): (values read
        back, what the camera would not take)."""
        self._require_open()
        self.settings = settings
        notes: list[str] = []
        read = self._lock_and_read_back(self._cap, notes) if self.is_device else {}
        self.info = replace(self.info, settings=read)
        return read, notes

    # ---- warm-up -----------------------------------------------------------------------------------------
    def _warm_up(self, notes: list) -> None:
        """Stream with the automatics on while they settle; the first frame tells whether the stream started at
        all (USB bandwidth), whether the compressed bytes decode and which clock times the frames. Every frame
        is read through (on DirectShow only retrieve() waits), so the camera's own rate is learnt."""
        self._warming = True
        try:
            first, _ = self._next_frame(first=True)
            self._first_frame_notes(notes)
            t = first.t_capture_s
            while t - first.t_capture_s < self.warm_up_s:
                t = self._next_frame(stopped=f"camera {self.camera_id} stopped delivering frames right after "
                                             "opening: check its cable, then reconnect")[0].t_capture_s
        finally:
            self._warming = False
        self._timing.lost, self._timing.last_t_s, self._timing.last_stamp_s = 0, None, None
        self._timing.notes.clear()
        self._index = 0
        self._undecodable = 0

    def _first_frame_notes(self, notes: list) -> None:
        if self._timing.clock == "driver" and self._timing.offset_s:
            notes.append("the driver's frame timestamps are on another clock: they are moved onto the computer's "
                         "clock by the offset measured while the exposure settles")

    def _driver_time_s(self) -> float | None:
        if not self.is_device:
            return None
        ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        return ms / 1000.0 if ms > 0 else None

    # ---- reading -----------------------------------------------------------------------------------------
    def read(self) -> Frame | None:
        self._require_open()
        frame, _ = self._next_frame()
        return frame

    def _next_frame(self, first: bool = False, stopped: str = ""):
        """The next frame that decodes, timed: (Frame or None at a file's end, ndim of the buffer handed over).
        first: the stream's first frame (no frame is the USB bandwidth message; it chooses the clock)."""
        name = self.info.name if self.info else f"camera {self.device}"
        stopped = bandwidth_text(self.camera_id) if first else (stopped or stopped_text(self.camera_id, name))
        bad_in_row = 0
        since = self._clock()
        while True:
            t_call = self._clock()
            if not self._cap.grab():
                if not self.is_device:
                    return None, 0
                if self._rules.grab_may_time_out and self._clock() - since < NO_FRAME_GIVE_UP_S:
                    continue
                raise CameraError(stopped)
            t_grab = self._clock()
            ok, raw = self._cap.retrieve()
            t_retrieved = self._clock()
            if not ok and self._rules.wait_in_retrieve:
                if t_retrieved - since >= NO_FRAME_GIVE_UP_S:  # getPixels waited 1 s for a frame, again and again
                    raise CameraError(stopped)
                continue
            if first and self._compressed and (np.asarray(raw).ndim == 3 or _decode(raw) is None):
                # not the camera's JPEG buffer, or one that does not decode here (some webcams leave out the
                # Huffman tables; some drivers convert anyway, a set() that said yes and did nothing): decoded
                self._cap.set(cv2.CAP_PROP_CONVERT_RGB, 1)
                self._compressed = False
                continue
            image, encoded = self._decoded(ok, raw)
            if image is None:  # an incomplete frame (V4L2 hands over buffers the driver flagged as broken): skip it
                self._undecodable += 1
                bad_in_row += 1
                if bad_in_row >= MAX_UNDECODABLE_IN_ROW:
                    raise CameraError(f"camera {self.camera_id} ({name}) sends frames that cannot be decoded "
                                      f"({bad_in_row} in a row): check its cable and USB port, then reconnect")
                continue
            if self._rules.wait_in_retrieve:
                arrived, waited = t_retrieved, t_retrieved - t_grab > WAITED_S
            else:
                arrived, waited = t_grab, t_grab - t_call > WAITED_S
            if first:
                self._choose_clock(arrived)
            t = self._frame_time(arrived, waited)
            frame = Frame(self.camera_id, self._index, t, image, encoded=encoded)
            self._index += 1
            self._read_end_s = self._clock()
            return frame, np.asarray(raw).ndim

    def _decoded(self, ok: bool, raw):
        """(BGR image or None when it does not decode, the camera's JPEG bytes or None)."""
        if not ok or raw is None:
            return None, None
        arr = np.asarray(raw)
        if arr.ndim == 3:
            return arr, None
        image = _decode(arr)
        if image is None:
            return None, None
        return image, (arr.tobytes() if self._compressed else None)

    def _choose_clock(self, arrived: float) -> None:
        """The first frame: the driver's stamps are used when there are any; on another clock, moved onto the
        monotonic one by the smallest (arrival - stamp) seen while warming up."""
        t_driver = self._driver_time_s()
        if t_driver is None:
            return
        self._timing.clock = "driver"
        self._timing.offset_s = 0.0 if abs(t_driver - arrived) < DRIVER_CLOCK_AGREEMENT_S else arrived - t_driver

    def _frame_time(self, arrived: float, waited: bool) -> float:
        """The frame's time, and the frames lost before it (the index skips them)."""
        timing = self._timing
        t = arrived
        if timing.clock == "driver":
            t_driver = self._driver_time_s()
            if t_driver is None or (timing.last_stamp_s is not None and t_driver <= timing.last_stamp_s):
                timing.clock = "monotonic"
                timing.notes.append(f"the driver repeated a frame timestamp at frame {self._index}: from there "
                                    "frames are timed by the computer's clock")
            else:
                if timing.offset_s and self._warming and waited:  # while warming up: the smallest offset
                    timing.offset_s = min(timing.offset_s, arrived - t_driver)
                timing.last_stamp_s = t_driver
                t = t_driver + timing.offset_s
        if timing.clock == "monotonic" and self._rules.wait_in_retrieve:
            if waited:
                timing.anchor_s = arrived
            elif timing.anchor_s is not None and self._read_end_s is not None:
                # DirectShow's sample grabber keeps the first frame that came after the last one was taken (and
                # drops later ones): that frame arrived at the first step of the camera's grid after the last read
                period = timing.period()
                steps = math.ceil((self._read_end_s - timing.anchor_s) / period)
                t = min(arrived, timing.anchor_s + max(steps, 1) * period)
        if timing.last_t_s is not None:
            if t <= timing.last_t_s:
                t = timing.last_t_s + 1e-6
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
    """What a camera really does over a few seconds: the backend, its delivered format, measured frame rate, lost
    frames, timestamp jitter (SD of the frame intervals, ms), its clock, what could be locked, whether its own
    compressed frames can be recorded, and what to change (advice, in words)."""

    name: str
    backend: str
    width: int
    height: int
    fourcc: str
    fps_asked: float
    fps_reported: float
    fps_measured: float
    frames: int
    lost_frames: int
    undecodable_frames: int
    jitter_ms: float
    clock: str
    compressed: bool
    settings: dict
    notes: tuple
    advice: tuple

    def as_dict(self) -> dict:
        return dict(self.__dict__, notes=list(self.notes), advice=list(self.advice))

    def text(self) -> str:
        lines = [f"{self.name} ({self.backend}): {self.width}x{self.height} {self.fourcc}, asked {self.fps_asked:g} "
                 f"fps, reported {self.fps_reported:g}, measured {self.fps_measured:.1f} fps over {self.frames} "
                 "frames",
                 f"  lost frames {self.lost_frames} ({self.undecodable_frames} did not decode), timestamp jitter "
                 f"{self.jitter_ms:.2f} ms, timed by the {'driver' if self.clock == 'driver' else 'computer'}'s "
                 "clock",
                 "  records " + ("the camera's own JPEG frames" if self.compressed else
                                 "re-encoded frames (the camera's own cannot be taken here)"),
                 "  settings: " + (", ".join(f"{k} {v:g}" for k, v in self.settings.items()) or "none read back")]
        lines += [f"  note: {n}" for n in self.notes]
        lines += [f"  to do: {a}" for a in self.advice]
        return "\n".join(lines)


JITTER_SAID_MS = 4.0  # frame times this uneven eat into the 16.7 ms the two cameras' frames are paired within


def camera_advice(check: CameraCheck, size=REQUESTED_SIZE) -> list[str]:
    """What a clinician should change, in words, from what the check measured."""
    advice = []
    if check.fourcc not in ("MJPG", "BGRA", "RGB24"):
        advice.append(f"it sends uncompressed {check.fourcc}: plug each camera into its own USB controller (ports on "
                      "opposite sides of the computer, not one hub), or use a camera that sends MJPG")
    if (check.width, check.height) != tuple(size):
        advice.append(f"it gives {check.width}x{check.height}, not {size[0]}x{size[1]}: use a camera that offers "
                      f"{size[0]}x{size[1]}, or calibrate at its size")
    if check.fps_measured and check.fps_measured < 0.9 * check.fps_asked:
        advice.append(f"it runs at {check.fps_measured:.1f} fps instead of {check.fps_asked:g}: give it more light "
                      "(many webcams slow down in dim light), or try another USB port")
    if check.lost_frames:
        advice.append(f"it lost {check.lost_frames} frames: try another USB port on another controller, and close "
                      "programs that use the camera or keep the computer busy")
    if check.jitter_ms > JITTER_SAID_MS and check.clock != "driver":
        advice.append(f"its frame times jitter by {check.jitter_ms:.1f} ms (timed by the computer's clock): close "
                      "other programs while recording")
    if any("stay automatic" in n or "stays on" in n for n in check.notes):
        advice.append("its exposure or white balance stays automatic: keep the light bright, even and steady")
    return advice or ["nothing to change"]


def check_camera(camera: OpenCvCamera, seconds: float = 10.0) -> CameraCheck:
    """Open the camera, read it for `seconds` (its own clock), close it, and say what it did."""
    with camera as cam:
        info = cam.info
        times = []
        while True:
            frame = cam.read()
            if frame is None:
                break
            times.append(frame.t_capture_s)
            if frame.t_capture_s - times[0] >= seconds:
                break
        intervals = np.diff(times)
        jitter = float(np.std(intervals) * 1000.0) if intervals.size > 1 else float("nan")
        measured = float(1.0 / np.median(intervals)) if intervals.size else 0.0
        check = CameraCheck(name=info.name, backend=info.backend or camera.backend_name, width=info.width,
                            height=info.height, fourcc=info.fourcc, fps_asked=camera.fps, fps_reported=info.fps,
                            fps_measured=measured, frames=len(times), lost_frames=cam.lost_frames,
                            undecodable_frames=cam.undecodable_frames, jitter_ms=jitter, clock=info.clock,
                            compressed=info.compressed, settings=dict(info.settings),
                            notes=tuple(info.notes) + tuple(cam.timing_notes), advice=())
        return replace(check, advice=tuple(camera_advice(check, camera.size)))
