"""Is a camera where, and as, it was when it was calibrated? What is kept of each camera with its calibration
(its name and USB path, its delivered size, its settings as read back, and a small grey picture of its view)
and the comparison at start: another size, another focus (or autofocus back on), or a view that has moved,
each says to calibrate again.

The view check matches ORB features between the calibration's picture and a frame now and takes the median
displacement of the matches that agree on it: the room's fixed features dominate, while whatever changed (the
rig taken away, a person in view) does not agree and is left out. Too few agreeing features: nothing is
claimed."""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass

import cv2
import numpy as np

VIEW_WIDTH = 640  # the kept picture: grey, PNG (some 100 kB in the calibration JSON); smaller keeps too few of
# a plain room's features
MOVED_PX = 3.0  # a view shifted by more than this (full-size pixels) has moved: every 3D point would be off
MIN_AGREEING = 20
FOCUS_TOLERANCE = 1.0


def view_picture(image: np.ndarray) -> np.ndarray:
    """(h, VIEW_WIDTH) uint8 grey picture of a BGR (H, W, 3) frame."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    h, w = grey.shape
    return cv2.resize(grey, (VIEW_WIDTH, int(round(h * VIEW_WIDTH / w))), interpolation=cv2.INTER_AREA)


def picture_to_text(picture: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", picture)
    return base64.b64encode(buf.tobytes()).decode("ascii") if ok else ""


def picture_from_text(text: str) -> np.ndarray | None:
    """The kept picture, or None when the text is not one (an edited or damaged calibration)."""
    try:
        data = base64.b64decode(text.encode("ascii"), validate=True)
    except (ValueError, UnicodeEncodeError):
        return None
    if len(data) > 4_000_000 or not data.startswith(b"\x89PNG"):
        return None
    picture = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return picture if picture is not None and picture.shape[1] == VIEW_WIDTH else None


def view_shift_px(before: np.ndarray, now: np.ndarray, full_width: int) -> float | None:
    """How far the view moved between two kept pictures, in full-size pixels; None when too few features
    agree to tell."""
    orb = cv2.ORB_create(nfeatures=3000, fastThreshold=8)  # a low threshold: plain walls have faint texture
    kp1, d1 = orb.detectAndCompute(before, None)
    kp2, d2 = orb.detectAndCompute(now, None)
    if d1 is None or d2 is None or len(kp1) < MIN_AGREEING or len(kp2) < MIN_AGREEING:
        return None
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d1, d2, k=2)
    good = [m for m, *rest in (p for p in pairs if p) if not rest or m.distance < 0.75 * rest[0].distance]
    if len(good) < MIN_AGREEING:
        return None
    moves = np.array([np.subtract(kp2[m.trainIdx].pt, kp1[m.queryIdx].pt) for m in good])
    median = np.median(moves, axis=0)
    agree = np.linalg.norm(moves - median, axis=1) < 1.5
    if agree.sum() < MIN_AGREEING:
        return None
    scale = full_width / before.shape[1]
    return float(np.linalg.norm(np.median(moves[agree], axis=0)) * scale)


@dataclass(frozen=True)
class CameraRecord:
    """One camera as it was calibrated: name, USB path ('' when unknown), size (px), settings as read back,
    picture: the kept grey view (or None)."""

    name: str
    usb_path: str
    width: int
    height: int
    settings: dict
    picture: np.ndarray | None

    def as_json(self) -> dict:
        return {"name": self.name, "usb_path": self.usb_path, "width": self.width, "height": self.height,
                "settings": dict(self.settings),
                "view_png_base64": picture_to_text(self.picture) if self.picture is not None else None}

    @staticmethod
    def from_json(data) -> "CameraRecord | None":
        """None when the entry is not well formed (it is then not compared, never trusted)."""
        if not isinstance(data, dict):
            return None
        w, h = data.get("width"), data.get("height")
        settings = data.get("settings") if isinstance(data.get("settings"), dict) else {}
        settings = {k: float(v) for k, v in settings.items() if isinstance(k, str) and isinstance(v, (int, float))
                    and not isinstance(v, bool) and math.isfinite(v)}
        if not (isinstance(w, int) and isinstance(h, int) and 0 < w < 100000 and 0 < h < 100000):
            return None
        view = data.get("view_png_base64")
        return CameraRecord(name=str(data.get("name") or "")[:200], usb_path=str(data.get("usb_path") or "")[:200],
                            width=w, height=h, settings=settings,
                            picture=picture_from_text(view) if isinstance(view, str) else None)


def camera_record(info, image: np.ndarray, usb_path: str = "") -> CameraRecord:
    """What to keep of a camera (its CameraInfo and a frame of its view now) with a calibration."""
    return CameraRecord(name=info.name, usb_path=usb_path, width=info.width, height=info.height,
                        settings=dict(info.settings or {}), picture=view_picture(image))


def compare_with_calibration(slot: int, record: CameraRecord, info, image: np.ndarray) -> list[str]:
    """What no longer matches the camera as it was calibrated, each with what to do (empty when all does)."""
    problems = []
    if (info.width, info.height) != (record.width, record.height):
        problems.append(f"camera {slot} now gives {info.width}x{info.height} images, not the "
                        f"{record.width}x{record.height} it was calibrated at")
    now = dict(info.settings or {})
    if record.settings.get("autofocus") == 0.0 and now.get("autofocus", 0.0) != 0.0:
        problems.append(f"camera {slot}'s autofocus is on again (it was off when calibrated): its lens may have "
                        "refocused")
    elif "focus" in record.settings and "focus" in now and \
            abs(now["focus"] - record.settings["focus"]) > FOCUS_TOLERANCE:
        problems.append(f"camera {slot}'s focus is {now['focus']:g}, not the {record.settings['focus']:g} it was "
                        "calibrated at")
    if record.picture is not None:
        shift = view_shift_px(record.picture, view_picture(image), info.width)
        if shift is not None and shift > MOVED_PX:
            problems.append(f"camera {slot}'s view has moved by {shift:.0f} px since it was calibrated (the camera "
                            "was knocked or moved)")
    return [p + ": calibrate again" for p in problems]


def usb_path(device_index: int) -> str:
    """Linux: the USB port a /dev/videoN hangs off (its sysfs path), so a camera is known by where it is plugged
    in as well as by its name; '' elsewhere or when unknown."""
    from pathlib import Path

    link = Path(f"/sys/class/video4linux/video{int(device_index)}/device")
    try:
        return link.resolve().name if link.exists() else ""
    except OSError:
        return ""
