"""Calibration files: AnkleCam's readable JSON, and the 11-row x N-camera DLT coefficient CSV that DLTdv and
Argus read and write.

The JSON file (format "anklecam-calibration", format_version 1) holds per camera the 11 DLT coefficients,
the decomposition K / R / centre, distortion, image size and RMS, plus the leave-one-out figures, the rig
and the date. World units are millimetres, image coordinates pixels with the origin at the centre of the
top-left pixel and y down.

DLT CSV: no header, 11 rows (L1..L11), one column per camera. DLTdv8 and Argus put the image origin at the
bottom-left (y_bottom_left = image_height - y_top_left); `image_origin="bottom-left"` converts on read and
write, which needs the image height.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.capture.view_check import CameraRecord
from core.geometry.dlt import DltCamera
from core.errors import CalibrationError, InputError
from core.files import read_text_file, write_text_atomic
from core.jsonutil import parse_json

FORMAT_NAME = "anklecam-calibration"
FORMAT_VERSION = 1
IMAGE_ORIGINS = ("top-left", "bottom-left")


@dataclass(frozen=True)
class Calibration:
    """A set of calibrated cameras and how good they are.

    rms_px: per camera RMS reprojection error (pixels), NaN when unknown (e.g. imported CSV).
    loo: leave-one-out summary {"mean", "sd", "max", "n", "per_point"} in mm, or None.
    """

    cameras: list[DltCamera]
    rms_px: list[float] = field(default_factory=list)
    n_points: list[int] = field(default_factory=list)
    loo: dict | None = None
    rig: dict | None = None
    created_utc: str = ""
    source: str = ""
    hardware: tuple = ()  # per camera, the CameraRecord (core.capture.view_check) it was calibrated as, or None

    def __post_init__(self) -> None:
        if len(self.cameras) < 1:
            raise CalibrationError("a calibration needs at least one camera")
        if not self.rms_px:
            object.__setattr__(self, "rms_px", [math.nan] * len(self.cameras))
        if not self.n_points:
            object.__setattr__(self, "n_points", [0] * len(self.cameras))
        if not self.created_utc:
            object.__setattr__(self, "created_utc", utc_now())
        centres = []
        for k, cam in enumerate(self.cameras):
            M = cam.matrix[:, :3]
            with np.errstate(all="ignore"):
                cond = np.linalg.cond(M) if np.all(np.isfinite(M)) else np.inf
            if not np.isfinite(cond) or cond > 1e15:
                raise CalibrationError(f"camera {k}: the DLT coefficients do not describe a camera (singular matrix); "
                                       "check the calibration file, or calibrate again")
            centres.append(cam.decompose().center)
        for a in range(len(centres)):
            for b in range(a + 1, len(centres)):
                if np.linalg.norm(centres[a] - centres[b]) < 1.0:
                    raise CalibrationError(f"cameras {a} and {b} are the same camera (centres under 1 mm apart): "
                                           "two views of one place cannot triangulate; check the calibration file")

    def summary(self) -> str:
        loo = f"LOO mean {self.loo['mean']:.2f} mm" if self.loo else "no LOO figure"
        return f"{len(self.cameras)} cameras, {loo}, {self.created_utc[:16].replace('T', ' ')} UTC"


# What a calibration must reach, by level: (LOO mean mm, LOO worst point mm, per-camera RMS px). The paper's
# webcams reached a LOO mean of 1.89 mm (SD 0.95) at 2.5 m; 1 mm at the marker is about 1 mrad of theta.
CALIBRATION_LEVELS = {"good": (2.0, 6.0, 0.5), "acceptable": (4.0, 12.0, 1.0)}


@dataclass(frozen=True)
class CalibrationVerdict:
    """level: 'good', 'acceptable' or 'redo'; reasons: what decided it (the figures against the thresholds);
    advice: what to do (empty when good)."""

    level: str
    reasons: tuple[str, ...]
    advice: str

    def text(self) -> str:
        return f"{self.level}: " + "; ".join(self.reasons) + (f". {self.advice}" if self.advice else "")


def calibration_verdict(cal: Calibration) -> CalibrationVerdict:
    """Good, acceptable or redo, from the LOO 3D error (mean and worst point) and each camera's RMS
    reprojection error, against CALIBRATION_LEVELS."""
    loo = cal.loo or {}
    mean, worst = loo.get("mean"), loo.get("max")
    if mean is None:
        return CalibrationVerdict("redo", ("no leave-one-out 3D error (an imported calibration without one)",),
                                  "calibrate from the rig with the wizard, which measures it")
    figures = [("LOO mean", mean, 0, "mm"), ("LOO worst point", worst, 1, "mm")] + \
        [(f"camera {i} RMS", r, 2, "px") for i, r in enumerate(cal.rms_px) if math.isfinite(r)]
    for level, limits in CALIBRATION_LEVELS.items():
        over = [f"{name} {v:.2f} {unit} > {limits[i]:g} {unit}" for name, v, i, unit in figures
                if v is not None and v > limits[i]]
        if not over:
            reasons = tuple(f"{name} {v:.2f} {unit} <= {limits[i]:g} {unit}" for name, v, i, unit in figures
                            if v is not None)
            advice = "" if level == "good" else (
                "usable; a recalibration with the rig filling more of each view and still, sharp images would "
                "make it good")
            return CalibrationVerdict(level, reasons, advice)
    return CalibrationVerdict("redo", tuple(over), "calibrate again: keep the rig still and in focus, fill more of "
                              "each view, and check the rig's corner coordinates (square size)")


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def flip_image_origin(camera: DltCamera, image_height: float) -> DltCamera:
    """Convert between top-left and bottom-left image origins (y' = H - y); the map is its own inverse."""
    L = camera.dlt.copy()
    H = float(image_height)
    L[4:7] = H * L[8:11] - L[4:7]
    L[7] = H - L[7]
    return DltCamera(dlt=L, image_size=camera.image_size, k1=camera.k1, k2=camera.k2)


def _camera_json(camera: DltCamera, rms: float, n_points: int, camera_id: int) -> dict:
    dec = camera.decompose()
    return {
        "camera_id": camera_id,
        "image_size": list(camera.image_size) if camera.image_size else None,
        "dlt": [float(v) for v in camera.dlt],
        "distortion": {"model": "radial-k1k2", "k1": camera.k1, "k2": camera.k2} if camera.has_distortion
        else None,
        "K": dec.K.tolist(),
        "R": dec.R.tolist(),
        "center": dec.center.tolist(),
        "rms_px": None if not math.isfinite(rms) else float(rms),
        "n_points": int(n_points),
    }


def calibration_to_json(cal: Calibration) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "created_utc": cal.created_utc,
        "units": {"world": "mm", "image": "px, origin at the top-left pixel centre, x right, y down"},
        "source": cal.source,
        "rig": cal.rig,
        "cameras": [_camera_json(c, r, n, i) for i, (c, r, n) in
                    enumerate(zip(cal.cameras, cal.rms_px, cal.n_points))],
        "loo": cal.loo,
        "hardware": [r.as_json() if r is not None else None for r in cal.hardware],
    }


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """The calibration JSON written whole or not at all (an exclusive temporary in the folder, then a rename)."""
    path = Path(path)
    text = json.dumps(calibration_to_json(cal), indent=2)
    return write_text_atomic(path, text, "the calibration")


def _read_text(path: Path, what: str, follow_links: bool = True) -> str:
    return read_text_file(path, what, follow_links=follow_links)


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CalibrationError(f"{where} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise CalibrationError(f"{where} is not finite ({value!r})")
    return v


def calibration_from_json(data, source: str = "") -> Calibration:
    where = source or "calibration"
    if not isinstance(data, dict):
        raise CalibrationError(f"{where}: the top level must be a JSON object")
    if data.get("format") != FORMAT_NAME:
        raise CalibrationError(f"{where}: not an AnkleCam calibration (format {data.get('format')!r}, expected "
                               f"{FORMAT_NAME!r})")
    version = data.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise CalibrationError(f"{where}: format_version {version!r} is not valid")
    if version > FORMAT_VERSION:
        raise CalibrationError(f"{where}: format_version {version} is newer than this AnkleCam reads "
                               f"({FORMAT_VERSION}); update AnkleCam")
    cams_json = data.get("cameras")
    if not isinstance(cams_json, list) or not cams_json:
        raise CalibrationError(f"{where}: 'cameras' must be a non-empty list")
    cameras, rms, npts = [], [], []
    for i, cj in enumerate(cams_json):
        w = f"{where}: camera {i}"
        if not isinstance(cj, dict):
            raise CalibrationError(f"{w} must be an object")
        dlt = cj.get("dlt")
        if not isinstance(dlt, list) or len(dlt) != 11:
            raise CalibrationError(f"{w}: 'dlt' must be a list of 11 numbers")
        dlt = [_number(v, f"{w} dlt[{j}]") for j, v in enumerate(dlt)]
        size = cj.get("image_size")
        if size is not None:
            if not (isinstance(size, list) and len(size) == 2 and all(isinstance(s, int) and not
                                                                       isinstance(s, bool) and s > 0
                                                                       for s in size)):
                raise CalibrationError(f"{w}: 'image_size' must be [width, height] in pixels")
            size = (size[0], size[1])
        k1 = k2 = 0.0
        dist = cj.get("distortion")
        if dist is not None:
            if not isinstance(dist, dict) or dist.get("model") != "radial-k1k2":
                raise CalibrationError(f"{w}: unknown distortion model; expected 'radial-k1k2' or null")
            k1 = _number(dist.get("k1"), f"{w} distortion k1")
            k2 = _number(dist.get("k2"), f"{w} distortion k2")
        cameras.append(DltCamera(dlt=np.array(dlt), image_size=size, k1=k1, k2=k2))
        r = cj.get("rms_px")
        rms.append(math.nan if r is None else _number(r, f"{w} rms_px"))
        n = cj.get("n_points", 0)
        npts.append(int(n) if isinstance(n, int) and not isinstance(n, bool) else 0)
    loo = data.get("loo")
    if loo is not None and not (isinstance(loo, dict) and all(k in loo for k in ("mean", "sd", "max", "n"))):
        raise CalibrationError(f"{where}: 'loo' must hold mean, sd, max and n")
    if loo is not None and not all(isinstance(loo[k], (int, float)) and not isinstance(loo[k], bool)
                                   and math.isfinite(loo[k]) for k in ("mean", "sd", "max")):
        loo = None  # figures that are not numbers are no figures: the calibration is shown without its LOO
    rig = data.get("rig") if isinstance(data.get("rig"), dict) else None
    created = data.get("created_utc") if isinstance(data.get("created_utc"), str) else ""
    # what each camera was when calibrated; an entry not well formed is not compared (never trusted)
    hardware = data.get("hardware") if isinstance(data.get("hardware"), list) else []
    records = tuple(CameraRecord.from_json(h) for h in hardware[:len(cameras)])
    return Calibration(cameras=cameras, rms_px=rms, n_points=npts, loo=loo, rig=rig, created_utc=created,
                       source=str(source), hardware=records)


def load_calibration_json(path: str | Path, *, follow_links: bool = True) -> Calibration:
    """follow_links=False for a study's own calibration (a link there is refused, never read through)."""
    path = Path(path)
    text = _read_text(path, "calibration file", follow_links)
    try:
        data = parse_json(text, f"calibration file {path}")
    except InputError as exc:
        raise CalibrationError(f"{exc}; re-export it or recalibrate") from None
    return calibration_from_json(data, source=str(path))


def read_dlt_csv(path: str | Path, *, image_origin: str = "top-left", image_height: float | None = None,
                 image_sizes: list | None = None) -> Calibration:
    """Read an 11-row x N-camera DLT coefficient CSV (no header)."""
    path = Path(path)
    if image_origin not in IMAGE_ORIGINS:
        raise InputError(f"image origin {image_origin!r} is not one of {', '.join(IMAGE_ORIGINS)}")
    if image_origin == "bottom-left" and image_height is None:
        raise InputError("a bottom-left DLT CSV needs the image height to convert (give --image-height)")
    text = _read_text(path, "DLT coefficient file")
    try:
        rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    except csv.Error as exc:  # a quote left open, a field over the csv module's limit
        raise CalibrationError(f"DLT coefficient file {path} is not a CSV table ({exc}); give the calibration JSON "
                               "or the 11-row DLT CSV") from None
    if len(rows) != 11:
        raise CalibrationError(f"DLT coefficient file {path} has {len(rows)} rows; it must have exactly 11 "
                               "(L1..L11), one column per camera, no header")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise CalibrationError(f"DLT coefficient file {path}: rows have different numbers of columns")
    try:
        L = np.array([[float(c) for c in r] for r in rows])
    except ValueError as exc:
        raise CalibrationError(f"DLT coefficient file {path} holds a value that is not a number ({exc}); "
                               "it must be 11 rows of numbers with no header") from exc
    if not np.all(np.isfinite(L)):
        raise CalibrationError(f"DLT coefficient file {path} holds NaN or infinity")
    cams = []
    for c in range(L.shape[1]):
        size = tuple(image_sizes[c]) if image_sizes else None
        cam = DltCamera(dlt=L[:, c], image_size=size)
        if image_origin == "bottom-left":
            cam = flip_image_origin(cam, image_height)
        cams.append(cam)
    return Calibration(cameras=cams, source=str(path))


def write_dlt_csv(cal: Calibration, path: str | Path, *, image_origin: str = "top-left",
                  image_height: float | None = None) -> Path:
    path = Path(path)
    if image_origin not in IMAGE_ORIGINS:
        raise InputError(f"image origin {image_origin!r} is not one of {', '.join(IMAGE_ORIGINS)}")
    cams = cal.cameras
    if image_origin == "bottom-left":
        if image_height is None:
            heights = {c.image_size[1] for c in cams if c.image_size}
            if len(heights) != 1:
                raise InputError("a bottom-left DLT CSV needs the image height (give --image-height)")
            image_height = heights.pop()
        cams = [flip_image_origin(c, image_height) for c in cams]
    if any(c.has_distortion for c in cams):
        # The CSV format has no place for distortion: say so rather than write a silently worse camera.
        raise CalibrationError("this calibration models lens distortion, which the 11-row DLT CSV cannot hold; "
                               "share the AnkleCam JSON, or recalibrate without --distortion for DLTdv/Argus")
    L = np.stack([c.dlt for c in cams], axis=1)
    text = "\n".join(",".join(repr(float(v)) for v in row) for row in L) + "\n"
    return write_text_atomic(path, text, "the DLT coefficient file")


def load_calibration(path: str | Path, *, image_origin: str = "top-left",
                     image_height: float | None = None) -> Calibration:
    """Our JSON, or a DLT coefficient CSV (by content: JSON starts with '{')."""
    path = Path(path)
    text = _read_text(path, "calibration file")
    if text.lstrip().startswith("{"):
        return load_calibration_json(path)
    return read_dlt_csv(path, image_origin=image_origin, image_height=image_height)
