"""Still images from a file (a rig photo, a marker snapshot): checked before they are decoded, so a mistyped
path, a huge or a disguised file is refused by name instead of taking the memory of the machine."""

from __future__ import annotations

import os
import struct
from pathlib import Path

MAX_IMAGE_PIXELS = 50_000_000  # a camera still is at most a few MP; a bigger picture is not of our cameras
MAX_IMAGE_BYTES = 256 * 1024 * 1024
# OpenCV's own bound for every format it reads (TIFF, WebP, ... whose headers are not parsed here), read when
# cv2 loads: the CLI sets it first thing (app.cli.quiet_libraries); here it helps when this module is first
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_IMAGE_PIXELS))

import cv2  # noqa: E402  (after the bound above is set)
import numpy as np  # noqa: E402

from core.errors import InputError  # noqa: E402


def image_size_from_header(head: bytes) -> tuple[int, int] | None:
    """(width, height) px from the first bytes of a PNG, BMP or JPEG file, else None (unknown or cut)."""
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR" and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head.startswith(b"BM") and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    if head.startswith(b"\xff\xd8"):
        i = 2
        while i + 9 <= len(head):
            if head[i] != 0xFF:
                return None
            marker = head[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
                i += 2
                continue
            length = struct.unpack(">H", head[i + 2:i + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
                h, w = struct.unpack(">HH", head[i + 5:i + 9])
                return w, h
            i += 2 + length
    return None


def read_image(path: str | Path, what: str = "image") -> np.ndarray:
    """An image file as (H, W, 3) uint8 BGR. InputError naming the problem: missing, a folder, empty, larger
    than MAX_IMAGE_BYTES or MAX_IMAGE_PIXELS, not an image."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{what} {path} does not exist; check the path")
    if not path.is_file():
        raise InputError(f"{what} {path} is not a file (a folder or a device); give an image file")
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(256 * 1024)  # a JPEG's frame header can follow large metadata blocks
    except OSError as exc:
        raise InputError(f"cannot read the {what} {path}: {exc.strerror or exc}") from exc
    if size == 0:
        raise InputError(f"{what} {path} is empty (0 bytes)")
    if size > MAX_IMAGE_BYTES:
        raise InputError(f"{what} {path} is {size / 1e6:.0f} MB, more than the {MAX_IMAGE_BYTES / 1e6:.0f} MB a "
                         "camera still can be; check that it is the right file")
    dims = image_size_from_header(head)
    if dims is not None and dims[0] * dims[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"{what} {path} is {dims[0]}x{dims[1]} pixels, more than the "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP a camera still can be; give the camera's own image")
    try:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    except cv2.error:  # OpenCV's own pixel bound, for formats whose header is not read above
        image = None
    if image is None:
        raise InputError(f"{path} is not an image OpenCV can read (PNG, JPEG, BMP, ...), or is over "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP")
    return image
