"""A fake capture device: what cv2.VideoCapture is on a V4L2 webcam, fed from an MJPG video's own JPEG frames, on
a clock the test owns (so a 2 s stall takes no time), with the quirks real webcams have.

quirks: ignore_set (set() says yes and changes nothing), size (the camera delivers another size), rate_divisor
(it delivers every n-th frame period: half rate in dim light), open_errno (the device cannot be opened: ENOSPC,
EBUSY), no_stream (it opens but its stream never starts), repeat_timestamp_at (the driver stamps frame k like
the one before), stall_at / stall_s (nothing for a while), vanish_after (unplugged after n frames), reported_fps;
realtime: each grab takes a frame period of real time too (for the app's threads).
"""

from __future__ import annotations

import errno
import os
import time

import cv2
import numpy as np


class FakeClock:
    """Monotonic seconds that only move when the fake camera delivers a frame."""

    def __init__(self, start_s: float = 1000.0):
        self.t = start_s

    def __call__(self) -> float:
        return self.t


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


class FakeCapture:
    """Made like cv2.VideoCapture(device, backend). device: a video file path (then it is just that file, as
    cv2 opens it), or a device index (then it is a webcam playing `frames` in a loop)."""

    def __init__(self, device, backend=None, *, frames: list[bytes] | None = None, clock: FakeClock | None = None,
                 fps: float = 30.0, ignore_set: bool = False, size=None, rate_divisor: int = 1,
                 open_errno: int | None = None, no_stream: bool = False, repeat_timestamp_at: int | None = None,
                 stall_at: int | None = None, stall_s: float = 0.0, vanish_after: int | None = None,
                 reported_fps: float | None = None, realtime: bool = False):
        if open_errno is not None:
            raise OSError(open_errno, os.strerror(open_errno))
        if isinstance(device, str):
            frames = jpeg_frames(device)
            self.is_file = True
        else:
            self.is_file = False
        self.frames = frames or []
        if size and self.frames:  # a camera that delivers another size sends JPEGs of that size
            self.frames = [cv2.imencode(".jpg", cv2.resize(cv2.imdecode(np.frombuffer(f, np.uint8),
                                                                        cv2.IMREAD_COLOR), tuple(size)))[1].tobytes()
                           for f in self.frames]
        self.clock = clock or FakeClock()
        self.fps = fps
        self.ignore_set = ignore_set
        self.size = tuple(size) if size else None
        self.rate_divisor = rate_divisor
        self.no_stream = no_stream
        self.repeat_timestamp_at = repeat_timestamp_at
        self.stall_at, self.stall_s = stall_at, stall_s
        self.vanish_after = vanish_after
        self.realtime = realtime  # each grab waits a frame period, as a webcam does (for the app's threads)
        self.opened = bool(self.frames)
        self.delivered = 0
        self._current = None
        self._stamp_ms = 0.0
        h, w = cv2.imdecode(np.frombuffer(self.frames[0], np.uint8), cv2.IMREAD_COLOR).shape[:2] if self.frames \
            else (0, 0)
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: float(w), cv2.CAP_PROP_FRAME_HEIGHT: float(h),
                      cv2.CAP_PROP_FPS: float(reported_fps or fps),
                      cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*"MJPG")),
                      cv2.CAP_PROP_AUTO_EXPOSURE: 3.0, cv2.CAP_PROP_AUTO_WB: 1.0, cv2.CAP_PROP_AUTOFOCUS: 1.0,
                      cv2.CAP_PROP_EXPOSURE: 166.0, cv2.CAP_PROP_GAIN: 0.0, cv2.CAP_PROP_FOCUS: 30.0,
                      cv2.CAP_PROP_CONVERT_RGB: 1.0, cv2.CAP_PROP_BUFFERSIZE: 4.0}

    def isOpened(self) -> bool:
        return self.opened

    def set(self, prop, value) -> bool:
        if not self.opened or self.is_file:
            return False
        if self.ignore_set:
            return True  # says yes, changes nothing: only reading back tells
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FPS):
            return True  # the camera keeps its own format; get() says which
        self.props[prop] = float(value)
        return True

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self._stamp_ms
        if self.size and prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.size[0])
        if self.size and prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.size[1])
        return self.props.get(prop, 0.0)

    def grab(self) -> bool:
        if not self.opened or self.no_stream:
            return False
        if self.is_file and self.delivered >= len(self.frames):
            return False
        if self.vanish_after is not None and self.delivered >= self.vanish_after:
            self.opened = False
            return False
        step = self.rate_divisor / self.fps
        if self.realtime:
            time.sleep(step)
        if self.stall_at is not None and self.delivered == self.stall_at:
            step += self.stall_s
        self.clock.t += step
        if self.repeat_timestamp_at is None or self.delivered != self.repeat_timestamp_at:
            self._stamp_ms = self.clock.t * 1000.0
        self._current = self.frames[self.delivered % len(self.frames)]
        self.delivered += 1
        return True

    def retrieve(self):
        if self._current is None:
            return False, None
        if self.props[cv2.CAP_PROP_CONVERT_RGB] == 0 and not self.is_file:
            return True, np.frombuffer(self._current, np.uint8).reshape(1, -1).copy()
        return True, cv2.imdecode(np.frombuffer(self._current, np.uint8), cv2.IMREAD_COLOR)

    def read(self):
        if not self.grab():
            return False, None
        return self.retrieve()

    def release(self) -> None:
        self.opened = False


def device(**quirks):
    """A capture factory for OpenCvCamera(capture=...), with its frames and clock given in quirks."""
    return lambda dev, backend=None: FakeCapture(dev, backend, **quirks)


ENOSPC = errno.ENOSPC
EBUSY = errno.EBUSY
