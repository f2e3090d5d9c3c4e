"""Camera sources: one protocol for the OpenCV (UVC) camera, the video file reader and the virtual lab camera.

A source is opened, read frame by frame and closed (also as a context manager). `read()` returns the next
Frame, or None at the end of a stream (a video file that has run out); a device that fails raises
CameraError. Timestamps come from the monotonic clock, taken right after the grab.
"""

from __future__ import annotations

import csv
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from core.errors import CameraError, InputError
from core.tables import parse_count, parse_float, read_csv_rows

REQUESTED_SIZE = (640, 480)
REQUESTED_FPS = 30.0
TIMESTAMP_SUFFIX = ".timestamps.csv"


@dataclass(frozen=True)
class Frame:
    """One grabbed image. image: (H, W, 3) uint8 BGR; t_capture_s: monotonic seconds at grab; index counts
    the frames the source delivered (a gap in index means a frame lost by the source)."""

    camera_id: int
    index: int
    t_capture_s: float
    image: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class CameraInfo:
    """What a source really delivers (it may differ from what was asked for; notes say how)."""

    name: str
    width: int
    height: int
    fps: float
    fourcc: str
    simulated: bool = False
    notes: tuple[str, ...] = ()


def check_against_calibration(info: CameraInfo, calibrated_size, slot: int, *, fps: float = REQUESTED_FPS
                              ) -> tuple[list[str], list[str]]:
    """What is wrong with a camera's delivered format for live use: (errors, warnings), messages.

    calibrated_size: (width, height) px of the calibration of this camera, or None (unknown). A different
    image size makes every 3D point wrong (the DLT is in the calibrated pixels): an error. A different frame
    rate only makes the record coarser: a warning."""
    errors, warnings = [], []
    if calibrated_size is not None and (info.width, info.height) != tuple(calibrated_size):
        errors.append(f"camera {slot} gives {info.width}x{info.height} images but was calibrated at "
                        f"{calibrated_size[0]}x{calibrated_size[1]}: set it back to that size, or calibrate again")
    if info.fps and abs(info.fps - fps) > 0.5 and not info.simulated:
        warnings.append(f"camera {slot} runs at {info.fps:g} fps instead of {fps:g}: the record will be coarser "
                        "(check its USB port and lighting; many webcams slow down in dim light)")
    return errors, warnings


@runtime_checkable
class CameraSource(Protocol):
    camera_id: int

    def open(self) -> CameraInfo: ...

    def read(self) -> Frame | None: ...

    def close(self) -> None: ...

    def __enter__(self): ...

    def __exit__(self, *exc) -> None: ...


class CameraSourceBase:
    """Context manager plumbing shared by the sources."""

    camera_id: int = 0
    info: CameraInfo | None = None

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _require_open(self):
        if self.info is None:
            raise CameraError(f"camera {self.camera_id} is not open; call open() first")


def _fourcc_text(value: float) -> str:
    code = int(value)
    text = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return text if text.isprintable() and text.strip() else "?"


def default_backend() -> int:
    system = platform.system()
    if system == "Linux":
        return cv2.CAP_V4L2
    if system == "Windows":
        return cv2.CAP_DSHOW
    if system == "Darwin":
        return cv2.CAP_AVFOUNDATION
    return cv2.CAP_ANY


class OpenCvCamera(CameraSourceBase):
    """A UVC webcam through OpenCV (V4L2 / DirectShow / AVFoundation). Asks for 640x480 MJPG at 30 fps and
    reports what the camera really gives. `device` may also be a path or URL OpenCV can open (the contract
    tests use a video file)."""

    def __init__(self, device: int | str, camera_id: int = 0, *, size=REQUESTED_SIZE, fps: float = REQUESTED_FPS,
                 fourcc: str = "MJPG", backend: int | None = None, lock_exposure: bool = True):
        self.device = device
        self.camera_id = camera_id
        self.size = tuple(size)
        self.fps = float(fps)
        self.fourcc = fourcc
        self.backend = backend
        self.lock_exposure = lock_exposure
        self._cap: cv2.VideoCapture | None = None
        self._index = 0
        self.info = None

    def open(self) -> CameraInfo:
        is_device = isinstance(self.device, int)
        backend = self.backend if self.backend is not None else (default_backend() if is_device else cv2.CAP_ANY)
        cap = cv2.VideoCapture(self.device, backend)
        if not cap.isOpened():
            cap.release()
            what = f"camera {self.device}" if is_device else f"{self.device}"
            raise CameraError(f"cannot open {what} (camera {self.camera_id}): is it plugged in and not used by "
                              "another program? Run `anklecam cameras` to list the cameras")
        notes = []
        if is_device:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
            cap.set(cv2.CAP_PROP_FPS, self.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            if self.lock_exposure:  # auto exposure makes fluorescent markers flicker
                if not cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1 if backend == cv2.CAP_V4L2 else 0.25):
                    notes.append("this camera does not let its exposure be locked")
                if not cap.set(cv2.CAP_PROP_AUTO_WB, 0):
                    notes.append("this camera does not let its white balance be locked")
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        fourcc = _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        if is_device:
            if (w, h) != self.size:
                notes.append(f"asked for {self.size[0]}x{self.size[1]}, the camera gives {w}x{h}")
            if fps and abs(fps - self.fps) > 0.5:
                notes.append(f"asked for {self.fps:g} fps, the camera gives {fps:g} fps")
        self._cap = cap
        self._index = 0
        name = f"camera {self.device}" if is_device else Path(str(self.device)).name
        self.info = CameraInfo(name=name, width=w, height=h, fps=fps, fourcc=fourcc, notes=tuple(notes))
        return self.info

    def read(self) -> Frame | None:
        self._require_open()
        if not self._cap.grab():
            if isinstance(self.device, int):
                raise CameraError(f"camera {self.camera_id} ({self.info.name}) stopped delivering frames: "
                                  "check its cable, then reconnect")
            return None
        t = time.monotonic()
        ok, image = self._cap.retrieve()
        if not ok or image is None:
            raise CameraError(f"camera {self.camera_id} ({self.info.name}) delivered a frame that cannot be "
                              "decoded")
        frame = Frame(self.camera_id, self._index, t, image)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self.info = None


def list_cameras(max_index: int = 8) -> list[CameraInfo]:
    """Probe device indices 0..max_index-1 and describe the ones that open (slow on some systems)."""
    found = []
    for index in range(max_index):
        cam = OpenCvCamera(index, index, lock_exposure=False)
        try:
            found.append(cam.open())
        except CameraError:
            continue
        finally:
            cam.close()
    return found


def timestamps_path(video_path: str | Path) -> Path:
    p = Path(video_path)
    return p.with_name(p.name + TIMESTAMP_SUFFIX)


def write_timestamps(path: str | Path, indices, t_capture_s) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "t_capture_s"])
        for i, t in zip(indices, t_capture_s):
            w.writerow([int(i), f"{float(t):.6f}"])


MAX_FRAME_PERIOD_S = 1.0  # no webcam runs below 1 fps: frames further apart are times in the wrong unit


def read_timestamps(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A sidecar timestamp CSV (index, t_capture_s): ((N,) int, (N,) float s). Raises InputError."""
    rows, _ = read_csv_rows(path, ["index", "t_capture_s"])
    rows = [r for r in rows if r["index"] or r["t_capture_s"]]  # a row of blank cells holds nothing
    if not rows:
        raise InputError(f"{path} lists no frames; it belongs to a recording that holds none")
    idx = np.array([parse_count(r["index"], path, r, "index") for r in rows], dtype=np.int64)
    t = np.array([parse_float(r["t_capture_s"], path, r, "t_capture_s") for r in rows])
    for values, what in ((t, "time"), (idx, "frame index")):
        back = np.flatnonzero(np.diff(values) <= 0)
        if back.size:
            r = rows[int(back[0]) + 1]
            raise InputError(f"{path} line {r['__line__']}: the {what} does not increase from the row before (a "
                             "repeated or earlier row is a damaged file)")
    if t.size > 2 and np.median(np.diff(t)) > MAX_FRAME_PERIOD_S:
        raise InputError(f"{path}: the frames are a median {np.median(np.diff(t)):g} apart in t_capture_s, so the "
                         "times look like milliseconds; t_capture_s is in seconds (divide the column by 1000)")
    return idx.astype(int), t


# the first bytes of the image files a video path is most often mistaken for
_IMAGE_MAGIC = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"BM": "a BMP image",
                b"II*\x00": "a TIFF image", b"MM\x00*": "a TIFF image", b"GIF8": "a GIF image"}


def _check_video_file(path: Path) -> None:
    """Refuse, by name, what is not a video file: missing, a folder, a device, an image, empty."""
    if not path.exists():
        raise InputError(f"video {path} does not exist; check the path")
    if path.is_dir():
        raise InputError(f"video {path} is a folder; give the video file inside it (e.g. cam0.avi)")
    if not path.is_file():
        raise InputError(f"video {path} is not a regular file (a device or a pipe); give a recorded video file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise InputError(f"cannot read the video {path}: {exc.strerror or exc}") from exc
    if not head:
        raise InputError(f"video {path} is empty (0 bytes); the recording holds nothing")
    for magic, what in _IMAGE_MAGIC.items():
        if head.startswith(magic):
            raise InputError(f"{path} is {what}, not a video (whatever its name says); give the trial's video")


class VideoFileCamera(CameraSourceBase):
    """Frames from a recorded video. Timestamps come from the sidecar '<video>.timestamps.csv' (written when
    we record), else from the frame rate (t = index / fps)."""

    def __init__(self, path: str | Path, camera_id: int = 0, *, timestamps: str | Path | None = None):
        self.path = Path(path)
        self.camera_id = camera_id
        self.timestamps_file = Path(timestamps) if timestamps else timestamps_path(self.path)
        self._cap = None
        self._t = None
        self._source_index = None
        self._n = 0
        self._header_frames = 0
        self.info = None

    def open(self) -> CameraInfo:
        _check_video_file(self.path)
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            raise InputError(f"{self.path} is not a video OpenCV can read (truncated, or not a video file)")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        notes = []
        if self.timestamps_file.is_file():
            self._source_index, self._t = read_timestamps(self.timestamps_file)
            notes.append(f"timestamps from {self.timestamps_file.name}")
        else:
            if not fps or fps <= 0 or fps > 1000:
                cap.release()
                raise InputError(f"{self.path} has no usable frame rate and no {TIMESTAMP_SUFFIX} sidecar; "
                                 "give the timestamps file")
            notes.append(f"no timestamp file: times from the frame rate ({fps:g} fps)")
        self._cap = cap
        self._n = 0
        count = float(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        self._header_frames = int(count) if 0 < count < 1e9 else 0
        self.info = CameraInfo(name=self.path.name, width=w, height=h, fps=fps,
                               fourcc=_fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)), notes=tuple(notes))
        return self.info

    @property
    def frames_listed(self) -> int | None:
        """How many frames the timestamp sidecar lists, else the container's header (None when neither says):
        more than were decoded means the video file was cut short."""
        if self._t is not None:
            return len(self._t)
        return self._header_frames or None

    @property
    def has_timestamps(self) -> bool:
        return self._t is not None

    @property
    def frames_read(self) -> int:
        return self._n

    def read(self) -> Frame | None:
        self._require_open()
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        n = self._n
        self._n += 1
        if self._t is not None:
            if n >= len(self._t):
                raise InputError(f"{self.path} holds more frames than its timestamp file "
                                 f"{self.timestamps_file.name} ({len(self._t)})")
            return Frame(self.camera_id, int(self._source_index[n]), float(self._t[n]), image)
        return Frame(self.camera_id, n, n / self.info.fps, image)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self.info = None


class VideoRecorder:
    """Writes frames to an MJPG AVI plus its timestamp sidecar, flushing the sidecar as it goes, so a
    recording cut short is still readable up to the last frame written."""

    def __init__(self, path: str | Path, size=REQUESTED_SIZE, fps: float = REQUESTED_FPS, quality: int = 95):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the folder for {self.path}: {exc.strerror or exc}") from exc
        # OpenCV's own MJPEG writer honours the quality setting (the FFmpeg one ignores it); re-encoding
        # webcam MJPG costs centroid accuracy, so record at high quality
        self._writer = cv2.VideoWriter(str(self.path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"),
                                       float(fps), tuple(size))
        if not self._writer.isOpened():
            raise InputError(f"cannot write the video {self.path}: is the folder writable?")
        self._writer.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        self.size = tuple(size)
        try:
            self._ts = open(timestamps_path(self.path), "w", newline="", encoding="utf-8")
        except OSError as exc:
            self._writer.release()
            raise InputError(f"cannot write {timestamps_path(self.path)}: {exc.strerror or exc}") from exc
        self._ts.write("index,t_capture_s\n")
        self.frames_written = 0

    def write(self, frame: Frame) -> None:
        h, w = frame.image.shape[:2]
        if (w, h) != self.size:
            raise CameraError(f"frame of {w}x{h} cannot go into a {self.size[0]}x{self.size[1]} recording")
        self._writer.write(frame.image)
        self._ts.write(f"{frame.index},{frame.t_capture_s:.6f}\n")
        self._ts.flush()
        self.frames_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if not self._ts.closed:
            self._ts.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
