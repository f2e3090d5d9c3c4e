"""Fake capture devices, one for each OpenCV camera backend, made like cv2.VideoCapture(device, backend) and fed
from an MJPG video's own JPEG frames, on a clock the test owns (a 2 s stall takes no time).

What each does is read from OpenCV's backend source (modules/videoio/src in opencv/opencv): cap_v4l.cpp
(commit dc2214e), cap_dshow.cpp (commit ec7abad, with the two later pull requests named where they apply),
cap_msmf.cpp (the 4.x source reader with its frame queue) and cap_avfoundation_mac.mm (commit e299207). Each rule
says the function it comes from. What no OpenCV source says (how a webcam's auto exposure settles, which formats
it offers, the clock Media Foundation stamps samples on) is marked as the camera's, with the value chosen here.

The camera itself (class Sensor): frames at a fixed period from when the backend starts its stream, quirks:
size (it offers only that size), rate_divisor (every n-th period: half rate in dim light), formats (what it can
send, in the order it lists them), stall_at / stall_s (nothing for a while), vanish_after (unplugged after n
frames), silent (it opens and sends nothing), bad_frames (frame numbers sent undecodable), repeat_timestamp_at,
busy (in use by another program), no_permission (macOS), no_stream (USB bandwidth: V4L2's VIDIOC_STREAMON
fails), ignore_set (controls say yes and change nothing), reported_fps; realtime: waits take real time too (for
the app's threads). `delivered` lists (frame number, arrival s) of each frame the backend handed over.
"""

from __future__ import annotations

import math
import os
import time

import cv2
import numpy as np

PROFILES = ("v4l2", "dshow", "msmf", "avfoundation")
CALL_COST_S = 20e-6  # every call into a backend takes some time: none returns in zero time
SETTLE_TAU_S = 0.3  # the camera's: auto exposure closes in on its target with this time constant


class FakeClock:
    """Monotonic seconds that only move when a fake device waits (or a test says time passed)."""

    def __init__(self, start_s: float = 1000.0):
        self.t = start_s

    def __call__(self) -> float:
        return self.t

    def advance(self, s: float) -> None:
        self.t += s


def jpeg_frames(video) -> list[bytes]:
    """The JPEG bytes of each frame of an MJPG video, as the camera sent them."""
    cap = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    cap.set(cv2.CAP_PROP_FORMAT, -1)
    frames = []
    while True:
        ok, packet = cap.read()
        if not ok:
            break
        frames.append(packet.tobytes())
    cap.release()
    return frames


def undecodable(jpeg: bytes) -> bytes:
    """An incomplete frame as a camera sends it on a USB hiccup: the start of a JPEG, then nothing that decodes."""
    return jpeg[:2] + bytes(max(64, len(jpeg) // 8))


def fourcc(text: str) -> float:
    return float(cv2.VideoWriter_fourcc(*text))


class Sensor:
    """The webcam (not OpenCV): frame k arrives at start + (k + 1) periods (+ a stall), until it is unplugged."""

    def __init__(self, frames, fps, rate_divisor, stall_at, stall_s, vanish_after, silent, bad_frames):
        self.frames = frames
        self.step_s = rate_divisor / fps
        self.stall_at, self.stall_s = stall_at, stall_s
        self.vanish_after = vanish_after
        self.silent = silent
        self.bad_frames = set(bad_frames)
        self.start_s: float | None = None

    def arrival(self, k: int) -> float:
        if self.start_s is None or self.silent or (self.vanish_after is not None and k >= self.vanish_after):
            return math.inf
        extra = self.stall_s if self.stall_at is not None and k >= self.stall_at else 0.0
        return self.start_s + (k + 1) * self.step_s + extra

    def jpeg(self, k: int) -> bytes:
        data = self.frames[k % len(self.frames)]
        return undecodable(data) if k in self.bad_frames else data

    def unplug_s(self) -> float:
        """When it was pulled out (a frame period after its last frame), inf while it is in."""
        if self.vanish_after is None or self.start_s is None:
            return math.inf
        return self.arrival(self.vanish_after - 1) + self.step_s if self.vanish_after else self.start_s

    def unplugged(self, now: float) -> bool:
        return now >= self.unplug_s()


class FakeDevice:
    """What the backends share: the sensor, the clock, waiting. Subclasses are the backends."""

    backend = cv2.CAP_ANY
    formats_default = ("MJPG", "YUYV")
    # the camera's controls (its own units), its auto exposure's target, its white balance's default
    exposure_start, exposure_settled, gain_start, focus_start, wb_start, wb_default = 166.0, 312.0, 0.0, 30.0, \
        4600.0, 6500.0

    def __init__(self, device, backend=None, *, frames=None, clock=None, fps=30.0, ignore_set=False, size=None,
                 rate_divisor=1, formats=None, busy=False, no_permission=False, no_stream=False, silent=False,
                 repeat_timestamp_at=None, stall_at=None, stall_s=0.0, vanish_after=None, bad_frames=(),
                 reported_fps=None, realtime=False, controls=True):
        self.frames = list(frames or [])
        if size and self.frames:  # a camera that offers only another size sends JPEGs of that size
            self.frames = [cv2.imencode(".jpg", cv2.resize(cv2.imdecode(np.frombuffer(f, np.uint8),
                                                                        cv2.IMREAD_COLOR), tuple(size)))[1].tobytes()
                           for f in self.frames]
        self.clock = clock or FakeClock()
        self.fps = float(fps)
        self.nominal_fps = float(reported_fps or fps)
        h, w = cv2.imdecode(np.frombuffer(self.frames[0], np.uint8), cv2.IMREAD_COLOR).shape[:2] if self.frames \
            else (0, 0)
        self.native_size = (w, h)
        self.formats = tuple(formats or self.formats_default)
        self.ignore_set = ignore_set
        self.has_controls = controls
        self.no_stream = no_stream
        self.repeat_timestamp_at = repeat_timestamp_at
        self.realtime = realtime
        self.sensor = Sensor(self.frames, fps, rate_divisor, stall_at, stall_s, vanish_after, silent, bad_frames)
        self.opened = bool(self.frames) and not busy and not no_permission
        self.delivered: list[tuple[int, float]] = []
        self._next = 0  # the next frame of the sensor not yet arrived
        # the camera's own state
        self.exposure_auto, self.exposure = True, self.exposure_start
        self.wb_auto, self.wb = True, self.wb_start
        self.focus_auto, self.focus = True, self.focus_start
        self.gain = self.gain_start

    # ---- the camera and the clock --------------------------------------------------------------------
    def _now(self) -> float:
        self.clock.advance(CALL_COST_S)
        return self.clock()

    def _start_stream(self) -> None:
        self.sensor.start_s = self.clock()
        self._next = 0

    def _settle(self) -> None:
        """The camera's auto exposure closes in on its target while it streams; off, the value stays."""
        if self.exposure_auto and self.sensor.start_s is not None:
            streamed = max(0.0, self.clock() - self.sensor.start_s)
            self.exposure = self.exposure_settled + (self.exposure_start - self.exposure_settled) * \
                math.exp(-streamed / SETTLE_TAU_S)

    def _catch_up(self) -> None:
        while self.sensor.arrival(self._next) <= self.clock():
            self._arrived(self._next, self.sensor.arrival(self._next))
            self._next += 1
        self._settle()

    def _arrived(self, k: int, t: float) -> None:
        raise NotImplementedError

    def _wait_until(self, ready, limit_s: float, ends_on_unplug: bool = False) -> bool:
        """Wait (the clock moves) until ready() or limit_s has passed; whether ready. ends_on_unplug: the wait
        returns (not ready) when the camera is pulled out."""
        deadline = self.clock() + limit_s
        while True:
            self._catch_up()
            if ready():
                return True
            if ends_on_unplug and self.sensor.unplugged(self.clock()):
                return False
            unplug = self.sensor.unplug_s() if ends_on_unplug else math.inf
            target = min(self.sensor.arrival(self._next), deadline, unplug)
            if self.realtime:
                time.sleep(max(0.0, target - self.clock()))
            self.clock.t = max(self.clock.t, target)
            if target >= deadline:
                self._catch_up()
                return ready()
            if target == unplug:
                return False

    def _image(self, k: int):
        return cv2.imdecode(np.frombuffer(self.sensor.jpeg(k), np.uint8), cv2.IMREAD_COLOR)

    def _hand_over(self, k: int, t: float) -> None:
        self.delivered.append((k, t))

    # ---- the cv2.VideoCapture methods ------------------------------------------------------------------
    def isOpened(self) -> bool:
        return self.opened

    def read(self):
        if not self.grab():
            return False, None
        return self.retrieve()

    def release(self) -> None:
        self.opened = False


# ======================================================================================================
class V4L2Capture(FakeDevice):
    """cv2.VideoCapture(index, cv2.CAP_V4L2) on a UVC webcam: cap_v4l.cpp, CvCaptureCAM_V4L."""

    backend = cv2.CAP_V4L2
    # autosetup_capture_mode_v4l2: the palettes tried, in this order, when none is asked or the asked one fails
    TRY_ORDER = ("BGR3", "RGB3", "YV12", "YU12", "411P", "YUYV", "UYVY", "NV12", "NV21", "BA81", "GBRG", "GRBG",
                 "XR24", "AR24", "S910", "MJPG", "JPEG", "Y16 ", "Y16B", "Y12 ", "Y10 ", "GREY")
    DEFAULT_BUFFERS, MAX_BUFFERS = 4, 10  # DEFAULT_V4L_BUFFERS, MAX_V4L_BUFFERS
    AUTO_EXPOSURE_MANUAL, AUTO_EXPOSURE_APERTURE = 1, 3  # V4L2_CID_EXPOSURE_AUTO's menu

    def __init__(self, device, backend=None, **quirks):
        super().__init__(device, backend, **quirks)
        self.buffer_size = self.DEFAULT_BUFFERS  # open(): bufferSize = DEFAULT_V4L_BUFFERS
        self.width, self.height = 640, 480  # open(): DEFAULT_V4L_WIDTH / HEIGHT
        self.width_set = self.height_set = 0
        self.palette = self._autosetup(None)
        self.convert_rgb = True
        self.first_capture = True
        self.queue: list[tuple[int, float]] = []  # buffers the driver filled, oldest first
        self.held: tuple[int, float] | None = None  # the buffer dequeued by grab(), queued again by retrieve()
        self.timestamp_ms = 0.0
        self.dropped_by_driver = 0
        # tryIoctl: select() waits OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT s (default 10) for a buffer; the real backend
        # reads it once per process (a static), the fake when the device is made
        self.select_timeout_s = float(os.environ.get("OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", "10"))
        self.controls = {cv2.CAP_PROP_AUTO_EXPOSURE, cv2.CAP_PROP_EXPOSURE, cv2.CAP_PROP_AUTO_WB,
                         cv2.CAP_PROP_WB_TEMPERATURE, cv2.CAP_PROP_AUTOFOCUS, cv2.CAP_PROP_FOCUS, cv2.CAP_PROP_GAIN} \
            if self.has_controls else set()

    def _autosetup(self, asked):
        """autosetup_capture_mode_v4l2 / try_palette_v4l2: the asked palette if the camera takes it (VIDIOC_S_FMT
        gives back the same pixelformat), else the first of TRY_ORDER it takes. The set says yes either way."""
        if asked in self.formats:
            return asked
        return next(p for p in self.TRY_ORDER if p in self.formats)

    def _reset(self) -> bool:
        """v4l2_reset: stream off, buffers released, initCapture again (the next grab starts the stream)."""
        self.first_capture = True
        self.queue.clear()
        self.held = None
        self.sensor.start_s = None
        return True

    def _arrived(self, k, t):
        # the driver fills a free buffer; with none free (all filled or held by the reader) the frame is lost
        free = self.buffer_size - len(self.queue) - (1 if self.held else 0)
        if free > 0:
            self.queue.append((k, t))
        else:
            self.dropped_by_driver += 1

    def set(self, prop, value) -> bool:
        if not self.opened:
            return False
        value = float(value)
        if prop == cv2.CAP_PROP_FRAME_WIDTH:  # icvSetFrameSize: the size changes when both are set
            self.width_set = int(round(value))
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            self.height_set = int(round(value))
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            if self.width_set > 0 and self.height_set > 0:
                self.width, self.height = self.width_set, self.height_set
                self.width_set = self.height_set = 0
                return self._reset()
            return True
        if prop == cv2.CAP_PROP_FPS:  # setFps: VIDIOC_S_PARM then G_PARM; the camera keeps its own rates
            return True
        if prop == cv2.CAP_PROP_FOURCC:  # setProperty: palette set, v4l2_reset; autosetup falls back silently
            asked = "".join(chr((int(value) >> (8 * i)) & 0xFF) for i in range(4))
            if asked != self.palette:
                self.palette = self._autosetup(asked)
                self._reset()
            return True
        if prop == cv2.CAP_PROP_CONVERT_RGB:  # convertableToRgb(): MJPG and YUYV are
            if self.ignore_set:
                return True  # the camera's: a driver that says yes and converts anyway
            self.convert_rgb = bool(value)
            return True
        if prop == cv2.CAP_PROP_BUFFERSIZE:  # 1..MAX_V4L_BUFFERS, then v4l2_reset
            if not 1 <= value <= self.MAX_BUFFERS:
                return False
            if int(value) != self.buffer_size:
                self.buffer_size = int(value)
                return self._reset()
            return True
        if prop not in self.controls:  # controlInfo: VIDIOC_QUERYCTRL fails: "property is not supported"
            return False
        if self.ignore_set:
            return True  # the camera's: VIDIOC_S_CTRL succeeds and nothing changes
        self._settle()
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:  # V4L2_CID_EXPOSURE_AUTO, raw menu value (1 manual, 3 auto)
            self.exposure_auto = int(value) != self.AUTO_EXPOSURE_MANUAL
        elif prop == cv2.CAP_PROP_EXPOSURE:  # V4L2_CID_EXPOSURE_ABSOLUTE, in 100 us
            self.exposure = float(int(value))
        elif prop == cv2.CAP_PROP_AUTO_WB:  # V4L2_CID_AUTO_WHITE_BALANCE: off keeps the temperature it had
            self.wb_auto = bool(int(value))
        elif prop == cv2.CAP_PROP_WB_TEMPERATURE:
            self.wb = float(int(value))
        elif prop == cv2.CAP_PROP_AUTOFOCUS:  # V4L2_CID_FOCUS_AUTO
            self.focus_auto = bool(int(value))
        elif prop == cv2.CAP_PROP_FOCUS:
            self.focus = float(int(value))
        elif prop == cv2.CAP_PROP_GAIN:
            self.gain = float(int(value))
        return True

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:  # form.fmt.pix.width: what VIDIOC_S_FMT gave back
            return float(self.native_size[0] if self.native_size != (self.width, self.height) else self.width)
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.native_size[1] if self.native_size != (self.width, self.height) else self.height)
        if prop == cv2.CAP_PROP_FOURCC:
            return fourcc(self.palette)
        if prop == cv2.CAP_PROP_FPS:  # VIDIOC_G_PARM: the camera's nominal rate
            return self.nominal_fps
        if prop == cv2.CAP_PROP_POS_MSEC:  # 0 before the first capture, else the last buffer's timestamp
            return 0.0 if self.first_capture else self.timestamp_ms
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            return float(self.convert_rgb)
        if prop == cv2.CAP_PROP_BUFFERSIZE:
            return float(self.buffer_size)
        if prop not in self.controls:
            return -1.0  # getProperty: controlInfo fails
        self._settle()
        return {cv2.CAP_PROP_AUTO_EXPOSURE: float(self.AUTO_EXPOSURE_APERTURE if self.exposure_auto
                                                  else self.AUTO_EXPOSURE_MANUAL),
                cv2.CAP_PROP_EXPOSURE: float(round(self.exposure)), cv2.CAP_PROP_AUTO_WB: float(self.wb_auto),
                cv2.CAP_PROP_WB_TEMPERATURE: self.wb, cv2.CAP_PROP_AUTOFOCUS: float(self.focus_auto),
                cv2.CAP_PROP_FOCUS: self.focus, cv2.CAP_PROP_GAIN: self.gain}[prop]

    def grab(self) -> bool:
        if not self.opened:
            return False
        self._now()
        if self.first_capture:  # grabFrame: queue every buffer, VIDIOC_STREAMON (ENOSPC: no USB bandwidth)
            if self.no_stream:
                return False
            self._start_stream()
            self.first_capture = False
        self.held = None  # a buffer grabbed and not retrieved goes back into the queue
        if self.sensor.unplugged(self.clock()):
            return False  # VIDIOC_DQBUF fails (ENODEV)
        # read_frame_v4l2: VIDIOC_DQBUF; EAGAIN -> select() for up to the select timeout, then it gives up
        if not self._wait_until(lambda: bool(self.queue), self.select_timeout_s, ends_on_unplug=True):
            return False  # select() timed out, or VIDIOC_DQBUF failed on the device gone (ENODEV)
        self.held = self.queue.pop(0)
        k, t = self.held
        # the driver's buffer timestamp (CLOCK_MONOTONIC: the clock the test owns); a driver may repeat one
        if self.repeat_timestamp_at is None or k != self.repeat_timestamp_at:
            self.timestamp_ms = t * 1000.0
        return True

    def retrieve(self):
        if self.held is None:
            return False, None
        k, t = self.held
        self.held = None  # VIDIOC_QBUF: the buffer goes back to the driver
        self._hand_over(k, t)
        data = self.sensor.jpeg(k)  # V4L2_BUF_FLAG_ERROR is never checked: a broken buffer comes through
        if self.palette == "MJPG":
            if not self.convert_rgb:
                return True, np.frombuffer(data, np.uint8).reshape(1, -1).copy()
            return True, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # None when it fails
        image = self._image(k)  # YUYV: the camera sent raw pixels; converted, or the raw buffer
        if not self.convert_rgb:
            return True, np.zeros((1, image.shape[0] * image.shape[1] * 2), np.uint8)
        return True, image


# ======================================================================================================
class DShowCapture(FakeDevice):
    """cv2.VideoCapture(index, cv2.CAP_DSHOW): cap_dshow.cpp, VideoCapture_DShow over videoInput."""

    backend = cv2.CAP_DSHOW
    formats_default = ("MJPG", "YUY2")
    # videoInput::videoInput: mediaSubtypes in order of preference; start() walks them when the asked one fails
    SUBTYPES = ("RGB24", "RGB32", "RGB555", "RGB565", "YUY2", "YVYU", "YUYV", "IYUV", "UYVY", "YV12", "YVU9",
                "Y411", "Y41P", "Y211", "AYUV", "MJPG", "Y800", "Y8", "GREY", "I420", "BY8", "Y16")
    # IAMCameraControl exposure is log2 seconds; the camera's values
    exposure_start, exposure_settled, focus_start, wb_start, wb_default = -6.0, -5.0, 30.0, 4600.0, 6500.0
    FLAGS_AUTO, FLAGS_MANUAL = 1, 2  # CameraControl_Flags_Auto / _Manual

    def __init__(self, device, backend=None, **quirks):
        super().__init__(device, backend, **quirks)
        self.m_width = self.m_height = self.m_fourcc = -1
        self.m_width_set = self.m_height_set = -1
        self.requested_frame_time = -1  # videoDevice(): requestedFrameTime = -1
        self.convert_rgb_flag = True
        self.focus_flags = self.FLAGS_AUTO
        self.pending: tuple[int, float] | None = None  # the sample grabber's buffer, with its event set
        self.setups = []  # each setupDevice: (w, h, subtype chosen)
        if self.opened:
            self._setup(640, 480, None)  # open(): setupDevice(index): tryWidth 640, tryHeight 480, RGB24 first

    def _setup(self, w, h, asked):
        """videoInput::start: the asked subtype at the asked size, else the first of SUBTYPES the camera takes;
        the graph runs from here (stopDevice before it dropped the stream)."""
        subtype = asked if asked in self.formats else next(s for s in self.SUBTYPES if s in self.formats)
        self.subtype = subtype
        self.width, self.height = (w, h) if (w, h) == self.native_size else self.native_size
        self.pending = None
        self.setups.append((self.width, self.height, subtype))
        self._start_stream()

    def _arrived(self, k, t):
        # SampleGrabberCallback::SampleCB: while the event is set (a frame not taken yet) a new sample is dropped;
        # a sample whose length is not the RGB24 frame's ("buffer sizes do not match") is dropped too
        if self.pending is None and k not in self.sensor.bad_frames:
            self.pending = (k, t)

    def _fourcc_name(self, value) -> str:
        code = int(value)
        return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))

    def set(self, prop, value) -> bool:
        if not self.opened:
            return False
        value = float(value)
        handled = False
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            self.m_width, handled = int(round(value)), True
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            self.m_height, handled = int(round(value)), True
        elif prop == cv2.CAP_PROP_FOURCC:  # the pending size is the current one: the format changes at once
            self.m_fourcc = self._fourcc_name(value)
            self.m_width, self.m_height = self.width, self.height
            handled = True
        elif prop == cv2.CAP_PROP_FPS:  # a new rate restarts the device: setupDevice(w, h) walks from RGB24
            fps = int(round(value))
            if fps != self._fps():
                self.requested_frame_time = -1  # stopDevice: a new videoDevice
                self.requested_frame_time = int(1e7 / fps)  # setIdealFramerate
                if self.m_width_set > 0 and self.m_height_set > 0:
                    self._setup(self.m_width_set, self.m_height_set, None)
                else:
                    self._setup(640, 480, None)
            return True
        elif prop == cv2.CAP_PROP_AUTOFOCUS:  # Set(Focus, current, enabled ? Auto | Manual : Manual)
            if not self.has_controls:
                return False
            if not self.ignore_set:
                enabled = int(round(value)) == 1
                self.focus_flags = self.FLAGS_AUTO | self.FLAGS_MANUAL if enabled else self.FLAGS_MANUAL
                self.focus_auto = enabled
            return True
        elif prop == cv2.CAP_PROP_CONVERT_RGB:  # setConvertRGB: true while set up; the grabber still gives RGB24
            self.convert_rgb_flag = int(round(value)) == 1
            return True
        if handled:  # a stream setting: applied when width and height are both pending
            if self.m_width > 0 and self.m_height > 0:
                wanted = None if self.m_fourcc == -1 else self.m_fourcc
                if (self.m_width, self.m_height) != (self.width, self.height) or wanted != self.subtype:
                    self._setup(self.m_width, self.m_height, wanted)  # setupDeviceFourcc(..., m_fourcc)
                self.m_width_set, self.m_height_set = self.m_width, self.m_height
                self.m_width = self.m_height = self.m_fourcc = -1
            return True
        if not self.has_controls:
            return False
        if self.ignore_set:
            return prop in (cv2.CAP_PROP_EXPOSURE, cv2.CAP_PROP_GAIN, cv2.CAP_PROP_FOCUS, cv2.CAP_PROP_AUTO_EXPOSURE,
                            cv2.CAP_PROP_AUTO_WB, cv2.CAP_PROP_WHITE_BALANCE_BLUE_U)
        self._settle()
        if prop == cv2.CAP_PROP_GAIN:  # setVideoSettingFilter(VideoProcAmp_Gain, (long)value)
            self.gain = float(int(value))
        elif prop == cv2.CAP_PROP_WHITE_BALANCE_BLUE_U:  # VideoProcAmp_WhiteBalance
            self.wb, self.wb_auto = float(int(value)), False
        elif prop == cv2.CAP_PROP_EXPOSURE:  # setVideoSettingCamera(CameraControl_Exposure, (long)value): log2 s
            self.exposure, self.exposure_auto = float(int(value)), False
        elif prop == cv2.CAP_PROP_FOCUS:
            self.focus, self.focus_auto, self.focus_flags = float(int(value)), False, self.FLAGS_MANUAL
        elif prop == cv2.CAP_PROP_AUTO_EXPOSURE:  # opencv PR #22635: 1 is auto, anything else manual, value kept
            self.exposure_auto = int(round(value)) == 1
        elif prop == cv2.CAP_PROP_AUTO_WB:  # opencv PR #23300: off sets the driver's default white balance
            self.wb_auto = int(round(value)) == 1
            if not self.wb_auto:
                self.wb = self.wb_default
        else:
            return False  # setProperty: no case, false
        return True

    def _fps(self) -> float:  # videoInput::getFPS: the asked rate (10^7 / requestedFrameTime), 0 before one
        return 1e7 / self.requested_frame_time if self.requested_frame_time > 0 else 0.0

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.width)
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.height)
        if prop == cv2.CAP_PROP_FOURCC:  # getFourccFromMediaSubtype(videoType): the subtype set up
            return fourcc(self.subtype) if len(self.subtype) == 4 else 0.0
        if prop == cv2.CAP_PROP_FPS:
            return self._fps()
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            return float(self.convert_rgb_flag)
        self._settle()
        if self.has_controls:
            if prop == cv2.CAP_PROP_AUTOFOCUS:  # the flags of CameraControl_Focus: 1 auto, 2 manual, 3 both
                return float(self.focus_flags)
            if prop == cv2.CAP_PROP_AUTO_WB:  # opencv PR #23300
                return float(self.wb_auto)
            if prop == cv2.CAP_PROP_WHITE_BALANCE_BLUE_U:
                return self.wb
            if prop == cv2.CAP_PROP_GAIN:
                return self.gain
            if prop == cv2.CAP_PROP_EXPOSURE:
                return float(round(self.exposure))
            if prop == cv2.CAP_PROP_FOCUS:
                return self.focus
        return -1.0  # getProperty: no case (AUTO_EXPOSURE, POS_MSEC, BUFFERSIZE, ...): "value not available"

    def grab(self) -> bool:
        # grabFrame: !isDeviceDisconnected(): it only reads the graph's events; it never waits for a frame
        self._now()
        self._catch_up()
        return self.opened and not self.sensor.unplugged(self.clock())

    def retrieve(self):
        # retrieveFrame -> getPixels: WaitForSingleObject(sample grabber's event, 1000 ms), then the frame
        # converted to RGB24 by the grabber (3 channels whatever CONVERT_RGB says), the event reset
        if not self.opened or not self._wait_until(lambda: self.pending is not None, 1.0):
            return False, None
        k, t = self.pending
        self.pending = None
        self._hand_over(k, t)
        return True, self._image(k)


# ======================================================================================================
class MSMFCapture(FakeDevice):
    """cv2.VideoCapture(index, cv2.CAP_MSMF): cap_msmf.cpp, CvCapture_MSMF with its async SourceReaderCB."""

    backend = cv2.CAP_MSMF
    formats_default = ("YUY2", "MJPG")  # the camera's: the order it lists its native types
    exposure_start, exposure_settled, focus_start, wb_start = -6.0, -5.0, 30.0, 4600.0
    exposure_default, gain_default, focus_default = -6.0, 0.0, 0.0  # the camera's GetRange defaults
    MAX_QUEUE = 3  # SourceReaderCB::MSMF_READER_MAX_QUEUE_SIZE
    RGB24 = 20.0  # MFVideoFormat_RGB24's Data1 (D3DFMT_R8G8B8)
    SAMPLE_CLOCK_START_S = 0.0  # the camera's: Media Foundation's sample times, not on time.monotonic()

    def __init__(self, device, backend=None, **quirks):
        super().__init__(device, backend, **quirks)
        self.convert = True  # convertFormat
        self.native = self.formats[0]  # configureVideoOutput: findBestVideoFormat compares size and rate only
        self.queue: list[tuple[int, float]] = []
        self.used: tuple[int, float] | None = None
        self.reading = False

    def _arrived(self, k, t):
        # OnReadSample: with MAX_QUEUE frames waiting, all of them are dropped before the new one is queued
        if len(self.queue) >= self.MAX_QUEUE:
            self.queue.clear()
        self.queue.append((k, t))

    def set(self, prop, value) -> bool:
        if not self.opened:
            return False
        value = float(value)
        if prop == cv2.CAP_PROP_FOURCC:  # configureVideoOutput(format, fourcc): the fourcc taken as an output
            return not self.convert  # mode; converting, no such mode ("default: return false")
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FPS):
            return True  # configureVideoOutput: the best native type for the size / rate asked
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            self.convert = value != 0
            return True
        if not self.has_controls:
            return False
        if self.ignore_set:
            return prop in (cv2.CAP_PROP_EXPOSURE, cv2.CAP_PROP_GAIN, cv2.CAP_PROP_FOCUS, cv2.CAP_PROP_AUTO_EXPOSURE,
                            cv2.CAP_PROP_AUTOFOCUS)
        self._settle()
        # writeComplexProperty(prop, (long)value, flags)
        if prop == cv2.CAP_PROP_EXPOSURE:  # Set(CameraControl_Exposure, value, Manual)
            self.exposure, self.exposure_auto = float(int(value)), False
        elif prop == cv2.CAP_PROP_AUTO_EXPOSURE:  # Set(CameraControl_Exposure, (long)value, value ? Auto : Manual):
            self.exposure_auto = value != 0  # the exposure itself becomes the value given
            self.exposure = float(int(value))
        elif prop == cv2.CAP_PROP_FOCUS:
            self.focus, self.focus_auto = float(int(value)), False
        elif prop == cv2.CAP_PROP_AUTOFOCUS:  # likewise: the focus becomes the value given
            self.focus_auto, self.focus = value != 0, float(int(value))
        elif prop == cv2.CAP_PROP_GAIN:
            self.gain = float(int(value))
        else:
            return False  # AUTO_WB and others: no case
        return True

    def get(self, prop) -> float:
        if not self.opened:
            return -1.0
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.native_size[0])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.native_size[1])
        if prop == cv2.CAP_PROP_FOURCC:  # captureVideoFormat.subType.Data1: RGB24 when converting
            return self.RGB24 if self.convert else fourcc(self.native)
        if prop == cv2.CAP_PROP_FPS:
            return self.nominal_fps
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            return float(self.convert)
        if prop == cv2.CAP_PROP_POS_MSEC:  # usedVideoSampleTime / 1e4: the sample's time, in ms
            return 0.0 if self.used is None else (self.used[1] - self.sensor.start_s + self.SAMPLE_CLOCK_START_S) \
                * 1000.0
        if not self.has_controls:
            return -1.0
        # readComplexPropery: Get() then GetRange(), whose default overwrites what Get() read: always the default
        if prop == cv2.CAP_PROP_EXPOSURE:
            return self.exposure_default
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:  # cVal == VideoProcAmp_Flags_Auto, cVal being that default value
            return float(self.exposure_default == 1)
        if prop == cv2.CAP_PROP_GAIN:
            return self.gain_default
        if prop == cv2.CAP_PROP_FOCUS:
            return self.focus_default
        if prop == cv2.CAP_PROP_AUTOFOCUS:
            return float(self.focus_default == 1)
        return -1.0

    def grab(self) -> bool:
        if not self.opened:
            return False
        self._now()
        if not self.reading:  # the first grab issues the first async ReadSample: the stream starts
            self.reading = True
            self._start_stream()
        # reader->Wait(10000 ms): the oldest queued frame, or up to 10 s for one; a device gone ends the async
        # reads (OnReadSample with an error status, the next ReadSample fails: m_bEOS) and the wait
        if not self._wait_until(lambda: bool(self.queue), 10.0, ends_on_unplug=True):
            return False
        self.used = self.queue.pop(0)
        return True

    def retrieve(self):
        if self.used is None:
            return False, None
        k, t = self.used
        self._hand_over(k, t)
        if not self.convert:  # the native buffer as it is, (1, N) bytes
            if self.native == "MJPG":
                return True, np.frombuffer(self.sensor.jpeg(k), np.uint8).reshape(1, -1).copy()
            h, w = self.native_size[1], self.native_size[0]
            return True, np.zeros((1, w * h * 2), np.uint8)
        image = cv2.imdecode(np.frombuffer(self.sensor.jpeg(k), np.uint8), cv2.IMREAD_COLOR)
        if image is None:  # the decoder gives no RGB24 sample: retrieveVideoFrame returns !frame.empty()
            return False, None
        return True, image


# ======================================================================================================
class AVFoundationCapture(FakeDevice):
    """cv2.VideoCapture(index, cv2.CAP_AVFOUNDATION) on macOS: cap_avfoundation_mac.mm, CvCaptureCAM."""

    backend = cv2.CAP_AVFOUNDATION
    PRESET_SIZE = (480, 360)  # the camera's size at AVCaptureSessionPresetMedium (startCaptureDevice)

    def __init__(self, device, backend=None, **quirks):
        super().__init__(device, backend, **quirks)
        self.size = self.PRESET_SIZE
        self.setting = [None, None]
        self.current: tuple[int, float] | None = None  # the delegate's mCurrentImageBuffer
        self.signalled = False
        self.grabbed: tuple[int, float] | None = None
        if self.opened:
            self._start_stream()  # startCaptureDevice: [mCaptureSession startRunning]; grabFrame(1) flushes
            self._grab(1.0)

    def _arrived(self, k, t):
        # captureOutput:didOutputSampleBuffer: the newest buffer replaces the one before; signal the condition
        self.current = (k, t)
        self.signalled = True

    def set(self, prop, value) -> bool:
        if not self.opened:
            return False
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):  # both set: setWidthHeight matches
            self.setting[0 if prop == cv2.CAP_PROP_FRAME_WIDTH else 1] = int(value)  # the device's active format
            if None not in self.setting:
                self.size = self.native_size
                self.setting = [None, None]
                self._grab(1.0)  # flush old size image
            return True
        if prop == cv2.CAP_PROP_FPS:  # lockForConfiguration, the closest frame rate range
            return True
        return False  # setProperty: nothing else (no exposure, white balance, focus, fourcc, conversion)

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.size[0])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.size[1])
        if prop == cv2.CAP_PROP_FPS:  # activeVideoMaxFrameDuration
            return self.nominal_fps
        if prop == cv2.CAP_PROP_FORMAT:
            return float(cv2.CV_8UC3)
        return 0.0  # getProperty: retval = 0 for every other property (FOURCC, POS_MSEC, EXPOSURE, ...)

    def _grab(self, limit_s):
        # grabImageUntilDate: waits on the condition for a new signal: a frame that came while nobody waited
        # woke nobody; the buffer current when woken is taken
        self._catch_up()
        self.signalled = False
        if not self._wait_until(lambda: self.signalled, limit_s):
            return False
        self.grabbed = self.current
        return True

    def grab(self) -> bool:
        if not self.opened:
            return False
        self._now()
        return self._grab(1.0)  # grabFrame(): grabFrame(1)

    def retrieve(self):
        if self.grabbed is None:
            return False, None
        k, t = self.grabbed
        self._hand_over(k, t)
        image = self._image(k)  # 32BGRA converted to BGR
        if image is None:
            return True, None
        if image.shape[1::-1] != tuple(self.size):
            image = cv2.resize(image, tuple(self.size))
        return True, image


class FakeFileCapture:
    """cv2.VideoCapture(path) on a video file (the contract tests): its frames, decoded, and no settings."""

    def __init__(self, path, backend=None, **_):
        self.frames = jpeg_frames(path)
        self.opened = bool(self.frames)
        self.n = 0
        h, w = cv2.imdecode(np.frombuffer(self.frames[0], np.uint8), cv2.IMREAD_COLOR).shape[:2] if self.frames \
            else (0, 0)
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: float(w), cv2.CAP_PROP_FRAME_HEIGHT: float(h),
                      cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FOURCC: fourcc("MJPG")}

    def isOpened(self):
        return self.opened

    def set(self, prop, value):
        return False

    def get(self, prop):
        return self.props.get(prop, 0.0)

    def grab(self):
        if not self.opened or self.n >= len(self.frames):
            return False
        self.n += 1
        return True

    def retrieve(self):
        if self.n == 0:
            return False, None
        return True, cv2.imdecode(np.frombuffer(self.frames[self.n - 1], np.uint8), cv2.IMREAD_COLOR)

    def read(self):
        return self.retrieve() if self.grab() else (False, None)

    def release(self):
        self.opened = False


CLASSES = {"v4l2": V4L2Capture, "dshow": DShowCapture, "msmf": MSMFCapture, "avfoundation": AVFoundationCapture}
BACKENDS = {"v4l2": cv2.CAP_V4L2, "dshow": cv2.CAP_DSHOW, "msmf": cv2.CAP_MSMF, "avfoundation": cv2.CAP_AVFOUNDATION}


class Factory:
    """A capture factory for OpenCvCamera(capture=...): the device made last is kept (`made`) for the test."""

    def __init__(self, profile: str, quirks: dict):
        self.profile, self.quirks, self.made = profile, quirks, None

    def __call__(self, dev, backend=None):
        if isinstance(dev, str):
            self.made = FakeFileCapture(dev)
        else:
            self.made = CLASSES[self.profile](dev, backend, **self.quirks)
        return self.made


def device(profile: str = "v4l2", **quirks) -> Factory:
    """A capture factory for one backend's fake device, with its frames, clock and quirks."""
    return Factory(profile, quirks)
