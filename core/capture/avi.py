"""An MJPEG AVI writer that stores each frame's JPEG bytes as given: a webcam's own compressed frames go into the
recording untouched (what the camera saw, and no JPEG encode per frame); a frame that has no bytes of its own
is encoded once, at high quality.

OpenCV cannot write frames it has not encoded itself, and PyAV, which can, brings a second copy of FFmpeg
beside OpenCV's; the AVI container for one MJPEG stream is small (RIFF lists, one chunk per frame, an index),
so it is written here and read back by OpenCV's own reader in the tests. The header is written first with
room for the counts, each frame is flushed as it comes, and close() fills in the counts and the index: a
recording killed mid-write keeps every frame written (readers scan an AVI without its index).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from core.errors import CameraError, InputError

AVIF_HASINDEX = 0x10
AVIIF_KEYFRAME = 0x10
MAX_AVI_BYTES = 2**31 - 2**24  # AVI 1.0 offsets are 32-bit: a file ends well before them (the recording goes
# on in the next part, see camera.VideoRecorder)
ENCODE_QUALITY = 95


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF segment, or None when the bytes are no JPEG."""
    if len(data) < 4 or data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack(">HH", data[i + 5:i + 9])
            return width, height
        i += 2 + length
    return None


def encode_jpeg(image: np.ndarray, quality: int = ENCODE_QUALITY) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CameraError("a frame could not be encoded as JPEG")
    return buf.tobytes()


class MjpegAviWriter:
    """size: (width, height) px; fps: the nominal rate written in the header (the true times are in the
    timestamp sidecar). write(jpeg_bytes) appends one frame."""

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float):
        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self.fps = float(fps) if fps and fps > 0 else 30.0
        try:
            self._fh = open(self.path, "wb")
        except OSError as exc:
            raise InputError(f"cannot write the video {self.path}: {exc.strerror or exc}") from exc
        self._index: list[tuple[int, int]] = []  # (offset from the 'movi' fourcc, size)
        self._largest = 0
        self._write_headers()

    # layout: RIFF(4) size(4) 'AVI '(4) | LIST size 'hdrl' avih(8+56) LIST size 'strl' strh(8+56) strf(8+40) |
    # LIST size 'movi' ...
    def _headers(self, frames: int) -> bytes:
        w, h = self.size
        usec = int(round(1e6 / self.fps))
        avih = struct.pack("<14I", usec, self._largest * int(round(self.fps)), 0, AVIF_HASINDEX, frames, 0, 1,
                           self._largest, w, h, 0, 0, 0, 0)
        rate_scale = 1000
        strh = struct.pack("<4s4sIHHIIIIIIIIhhhh", b"vids", b"MJPG", 0, 0, 0, 0, rate_scale,
                           int(round(self.fps * rate_scale)), 0, frames, self._largest, 0xFFFFFFFF, 0, 0, 0, w, h)
        strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
        strl = b"strl" + b"strh" + struct.pack("<I", len(strh)) + strh + b"strf" + struct.pack("<I", len(strf)) + strf
        hdrl = (b"hdrl" + b"avih" + struct.pack("<I", len(avih)) + avih + b"LIST" + struct.pack("<I", len(strl))
                + strl)
        return b"LIST" + struct.pack("<I", len(hdrl)) + hdrl

    def _write_headers(self) -> None:
        headers = self._headers(0)
        self._movi_at = 12 + len(headers)  # where the movi LIST starts
        try:
            self._fh.write(b"RIFF" + struct.pack("<I", 0) + b"AVI " + headers + b"LIST" + struct.pack("<I", 4)
                           + b"movi")
            self._fh.flush()
        except OSError as exc:
            raise InputError(f"cannot write the video {self.path}: {exc.strerror or exc}") from exc
        self._position = self._movi_at + 12

    def write(self, jpeg: bytes) -> None:
        size = jpeg_size(jpeg)
        if size is None:
            raise CameraError("a frame to record is not a JPEG image")
        if size != self.size:
            raise CameraError(f"frame of {size[0]}x{size[1]} cannot go into a {self.size[0]}x{self.size[1]} "
                              "recording")
        if self.is_full(jpeg):
            raise CameraError(f"the recording {self.path} has reached the 2 GB an AVI file can hold; stop it")
        chunk = b"00dc" + struct.pack("<I", len(jpeg)) + jpeg + (b"\x00" if len(jpeg) % 2 else b"")
        try:
            self._fh.write(chunk)
            self._fh.flush()
        except OSError as exc:
            raise InputError(f"cannot write the video {self.path}: {exc.strerror or exc}") from exc
        self._index.append((self._position - (self._movi_at + 8), len(jpeg)))
        self._position += len(chunk)
        self._largest = max(self._largest, len(jpeg))

    def is_full(self, jpeg: bytes) -> bool:
        """Whether this frame no longer fits in an AVI 1.0 file (with its index entry)."""
        return self._position + len(jpeg) + 8 + 16 * (len(self._index) + 1) + 8 > MAX_AVI_BYTES

    def sync(self) -> None:
        """What is written reaches the disk (a power cut keeps it)."""
        try:
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError as exc:
            raise InputError(f"cannot write the video {self.path}: {exc.strerror or exc}") from exc

    @property
    def frames(self) -> int:
        return len(self._index)

    def close(self) -> None:
        if self._fh is None:
            return
        try:
            idx = b"".join(struct.pack("<4sIII", b"00dc", AVIIF_KEYFRAME, off, size) for off, size in self._index)
            self._fh.write(b"idx1" + struct.pack("<I", len(idx)) + idx)
            end = self._fh.tell()
            self._fh.seek(4)
            self._fh.write(struct.pack("<I", end - 8))
            self._fh.seek(12)
            self._fh.write(self._headers(len(self._index)))
            self._fh.seek(self._movi_at + 4)
            self._fh.write(struct.pack("<I", self._position - (self._movi_at + 8)))
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError as exc:
            raise InputError(f"cannot finish the video {self.path}: {exc.strerror or exc}") from exc
        finally:
            self._fh.close()
            self._fh = None
