"""Camera sources: one protocol for the OpenCV (UVC) camera, the video file reader and the virtual lab camera.

A source is opened, read frame by frame and closed (also as a context manager). `read()` returns the next
Frame, or None at the end of a stream (a video file that has run out); a device that fails raises
CameraError. Timestamps come from the monotonic clock, taken right after the grab.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from core.errors import CameraError, InputError
from core.files import check_regular_file
from core.tables import parse_count, parse_float, read_csv_rows

REQUESTED_SIZE = (640, 480)
REQUESTED_FPS = 30.0
TIMESTAMP_SUFFIX = ".timestamps.csv"


@dataclass(frozen=True)
class Frame:
    """One grabbed image. image: (H, W, 3) uint8 BGR; t_capture_s: monotonic seconds (the driver's stamp or the
    grab); index counts the camera's frames (a gap in index means frames lost by the source); encoded: the
    camera's own JPEG bytes of this frame when the source has them (recorded as they are), else None."""

    camera_id: int
    index: int
    t_capture_s: float
    image: np.ndarray = field(repr=False)
    encoded: bytes | None = field(default=None, repr=False)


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
    clock: str = "monotonic"  # "driver": frame times are the driver's buffer stamps
    compressed: bool = False  # the frames carry the camera's own JPEG bytes (recorded without re-encoding)
    settings: dict = field(default_factory=dict)  # exposure, gain, focus, ... as read back from the camera
    backend: str = ""  # the OpenCV backend a webcam is read through ("V4L2", "DirectShow", "MSMF", "AVFoundation")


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


_FORMAT_CODES = {20: "RGB24", 21: "ARGB32", 22: "RGB32"}  # Media Foundation's RGB subtypes (D3DFORMAT numbers)


def fourcc_text(value: float) -> str:
    code = int(value)
    if code in _FORMAT_CODES:
        return _FORMAT_CODES[code]
    text = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return text if text.isprintable() and text.strip() else "?"


def timestamps_path(video_path: str | Path) -> Path:
    p = Path(video_path)
    return p.with_name(p.name + TIMESTAMP_SUFFIX)


MAX_VIDEO_PARTS = 99  # 2 GB each: 99 parts is over 30 h of one camera at 30 fps


def video_part_path(video_path: str | Path, part: int) -> Path:
    """Where a recording goes on once its AVI file is full: cam0.avi, then cam0.avi.part2, cam0.avi.part3, ...
    (not named *.avi, so a trial's cameras are still its cam*.avi files)."""
    p = Path(video_path)
    return p if part <= 1 else p.with_name(f"{p.name}.part{part}")


def video_parts(video_path: str | Path) -> list[Path]:
    """The files of one camera's recording, in order: the video, then each continuation that is there."""
    parts = [Path(video_path)]
    for part in range(2, MAX_VIDEO_PARTS + 1):
        nxt = video_part_path(video_path, part)
        if not nxt.is_file() or nxt.is_symlink():
            break
        parts.append(nxt)
    return parts


def sync_folder(folder: Path) -> None:
    """The folder's entries (new files, renames) reach the disk; systems that cannot open a folder skip it."""
    if not hasattr(os, "O_DIRECTORY"):
        return
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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

    def __init__(self, path: str | Path, camera_id: int = 0, *, timestamps: str | Path | None = None,
                 compressed: bool = False):
        """compressed: hand over each frame's own JPEG bytes too (an MJPG video), as a webcam that records
        its compressed frames does."""
        self.compressed = compressed
        self.path = Path(path)
        self.camera_id = camera_id
        self.timestamps_file = Path(timestamps) if timestamps else timestamps_path(self.path)
        self._cap = None
        self._t = None
        self._source_index = None
        self._n = 0
        self._header_frames = 0
        self._parts: list[Path] = []
        self.info = None

    def _open_part(self, path: Path):
        _check_video_file(path)
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG if self.compressed else cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            raise InputError(f"{path} is not a video OpenCV can read (truncated, or not a video file)")
        if self.compressed and (fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)) != "MJPG"
                                or not cap.set(cv2.CAP_PROP_FORMAT, -1)):
            cap.release()
            raise InputError(f"{path} is not an MJPG video, so it has no JPEG frames to hand over")
        return cap

    def open(self) -> CameraInfo:
        cap = self._open_part(self.path)
        self._parts = video_parts(self.path)[1:]  # a recording past 2 GB goes on in cam0.avi.part2, ...
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        notes = []
        if os.path.lexists(self.timestamps_file) and not self.timestamps_file.is_file():
            cap.release()  # a FIFO, a device, a folder or a dangling link: named, never waited on nor ignored
            check_regular_file(self.timestamps_file, "the timestamp file", follow_links=True)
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
                               fourcc=fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)), notes=tuple(notes),
                               compressed=self.compressed)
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
        while (not ok or image is None) and self._parts:
            self._cap.release()
            self._cap = self._open_part(self._parts.pop(0))
            ok, image = self._cap.read()
        if not ok or image is None:
            return None
        encoded = None
        if self.compressed:
            encoded = image.tobytes()
            image = cv2.imdecode(image.reshape(-1), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError(f"{self.path}: frame {self._n} is not a JPEG image that decodes")
        n = self._n
        self._n += 1
        if self._t is not None:
            if n >= len(self._t):
                raise InputError(f"{self.path} holds more frames than its timestamp file "
                                 f"{self.timestamps_file.name} ({len(self._t)})")
            return Frame(self.camera_id, int(self._source_index[n]), float(self._t[n]), image, encoded=encoded)
        return Frame(self.camera_id, n, n / self.info.fps, image, encoded=encoded)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self.info = None


class VideoRecorder:
    """Writes frames to an MJPG AVI plus its timestamp sidecar, flushing both as it goes and syncing them to the
    disk every SYNC_EVERY_FRAMES frames and at close, so a recording cut short (killed, or a power cut) is still
    readable up to the last frame written. A recording past what an AVI file holds (2 GB, 17-24 min at 30 fps)
    goes on in the next part (video_part_path); the sidecar lists every frame of every part. A frame with the
    camera's own JPEG bytes is stored as it came (byte for byte); one without is encoded once at high quality
    (re-encoding a webcam's MJPG costs centroid accuracy). frames_reencoded counts the latter; parts: files
    written."""

    SYNC_EVERY_FRAMES = 150  # 5 s at 30 fps

    def __init__(self, path: str | Path, size=REQUESTED_SIZE, fps: float = REQUESTED_FPS, quality: int = 95):
        from core.capture.avi import MjpegAviWriter

        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the folder for {self.path}: {exc.strerror or exc}") from exc
        self.quality = int(quality)
        self.fps = float(fps)
        self._writer = MjpegAviWriter(self.path, tuple(size), self.fps)
        self.size = tuple(size)
        try:
            self._ts = open(timestamps_path(self.path), "w", newline="", encoding="utf-8")
        except OSError as exc:
            self._writer.close()
            raise InputError(f"cannot write {timestamps_path(self.path)}: {exc.strerror or exc}") from exc
        self._ts.write("index,t_capture_s\n")
        self.frames_written = 0
        self.frames_reencoded = 0
        self.parts = 1

    def write(self, frame: Frame) -> None:
        from core.capture.avi import MjpegAviWriter, encode_jpeg

        h, w = frame.image.shape[:2]
        if (w, h) != self.size:
            raise CameraError(f"frame of {w}x{h} cannot go into a {self.size[0]}x{self.size[1]} recording")
        if frame.encoded is not None:
            jpeg = frame.encoded
        else:
            jpeg = encode_jpeg(frame.image, self.quality)
            self.frames_reencoded += 1
        if self._writer.is_full(jpeg):
            if self.parts >= MAX_VIDEO_PARTS:
                raise CameraError(f"the recording {self.path} fills {MAX_VIDEO_PARTS} files of 2 GB; stop it")
            self._writer.close()
            self.parts += 1
            self._writer = MjpegAviWriter(video_part_path(self.path, self.parts), self.size, self.fps)
        self._writer.write(jpeg)
        self._ts.write(f"{frame.index},{frame.t_capture_s:.6f}\n")
        self._ts.flush()
        self.frames_written += 1
        if self.frames_written % self.SYNC_EVERY_FRAMES == 0:
            self._sync()

    def _sync(self) -> None:
        self._writer.sync()
        try:
            os.fsync(self._ts.fileno())
        except OSError as exc:
            raise InputError(f"cannot write {timestamps_path(self.path)}: {exc.strerror or exc}") from exc

    def close(self) -> None:
        """Finish the video (its index), sync it and the sidecar to the disk, and the folder's entries."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if not self._ts.closed:
            try:
                self._ts.flush()
                os.fsync(self._ts.fileno())
                sync_folder(self.path.parent)
            except OSError as exc:
                raise InputError(f"cannot write {timestamps_path(self.path)}: {exc.strerror or exc}") from exc
            finally:
                self._ts.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
