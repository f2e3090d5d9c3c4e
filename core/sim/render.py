"""Rendering the virtual lab into real 640x480 BGR frames: the calibration rig (every board drawn exactly
through its ray-plane mapping, box-filtered so edges are anti-aliased), a subject with green markers, and a
webcam-like sensor (blur, noise, JPEG compression).

Images are (H, W, 3) BGR. Scene radiance is float in [0, 1] until the sensor turns it into uint8.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from core.geometry.rig import Rig
from core.sim.virtual_lab import TrueCamera

WALL_BGR = np.array([0.78, 0.80, 0.80])
FLOOR_BGR = np.array([0.45, 0.47, 0.50])
BOX_BGR = np.array([0.55, 0.62, 0.70])
BLACK_LEVEL = 0.08
WHITE_LEVEL = 0.92
MARKER_BGR = np.array([0.25, 0.88, 0.35])  # fluorescent green
WALL_DISTANCE_MM = 1500.0  # the wall behind the rig / subject, along +x and +y


@dataclass(frozen=True)
class SensorModel:
    """A cheap webcam: optical blur, shot-like noise and MJPG compression (jpeg_quality 0 = none)."""

    blur_sigma_px: float = 0.6
    noise_sd_dn: float = 2.0
    jpeg_quality: int = 90


def pixel_rays(camera: TrueCamera) -> np.ndarray:
    """(H, W, 3) unit ray directions in world coordinates through every pixel centre (distortion undone)."""
    return _pixel_rays_cached(_camera_key(camera))


def _camera_key(camera: TrueCamera):
    return (camera.K.tobytes(), camera.R.tobytes(), camera.center_mm.tobytes(), camera.image_size,
            camera.k1, camera.k2)


@lru_cache(maxsize=8)
def _pixel_rays_cached(key) -> np.ndarray:
    K = np.frombuffer(key[0]).reshape(3, 3)
    R = np.frombuffer(key[1]).reshape(3, 3)
    (w, h), k1, k2 = key[3], key[4], key[5]
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    xn = (xs - K[0, 2]) / K[0, 0]
    yn = (ys - K[1, 2]) / K[1, 1]
    if k1 or k2:  # invert the radial model by fixed-point iteration
        xu, yu = xn.copy(), yn.copy()
        for _ in range(20):
            r2 = xu * xu + yu * yu
            f = 1.0 + k1 * r2 + k2 * r2 * r2
            xu, yu = xn / f, yn / f
        xn, yn = xu, yu
    d_cam = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
    d = d_cam @ R  # R is world->camera, so rows of R map back
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d.setflags(write=False)
    return d


def _square_wave_integral(x: np.ndarray) -> np.ndarray:
    """Integral of the +-1 square wave of period 2 (+1 on [0, 1)): a triangle wave."""
    return 1.0 - np.abs(np.mod(x, 2.0) - 1.0)


def _box_filtered_square_wave(x: np.ndarray, width: np.ndarray) -> np.ndarray:
    width = np.maximum(width, 1e-6)
    return (_square_wave_integral(x + width / 2) - _square_wave_integral(x - width / 2)) / width


def _box_filtered_inside(x: np.ndarray, lo: float, hi: float, width: np.ndarray) -> np.ndarray:
    width = np.maximum(width, 1e-6)
    return np.clip((x - lo) / width + 0.5, 0.0, 1.0) * np.clip((hi - x) / width + 0.5, 0.0, 1.0)


def _plane_coordinates(camera: TrueCamera, origin, u_axis, v_axis):
    """Ray-plane intersection for every pixel: depth (H, W) mm along the ray (inf = misses or behind),
    plane coordinates u, v (H, W) mm and their per-pixel footprints du, dv (H, W) mm."""
    rays = pixel_rays(camera)
    normal = np.cross(u_axis, v_axis)
    denom = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = ((np.asarray(origin) - camera.center_mm) @ normal) / denom
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf)
    hit = camera.center_mm + np.where(np.isfinite(depth), depth, 0.0)[..., None] * rays
    rel = hit - origin
    u, v = rel @ u_axis, rel @ v_axis
    du = np.abs(np.gradient(u, axis=1)) + np.abs(np.gradient(u, axis=0))
    dv = np.abs(np.gradient(v, axis=1)) + np.abs(np.gradient(v, axis=0))
    return depth, u, v, du, dv


def _composite(image, zbuf, depth, coverage, colour):
    """Paint colour (3,) or (H, W, 3) where the surface is nearer than what is there, by coverage (H, W)."""
    nearer = depth < zbuf
    a = np.where(nearer, coverage, 0.0)[..., None]
    image[:] = image * (1 - a) + a * colour
    zbuf[:] = np.where(nearer & (coverage > 0.5), depth, zbuf)


def render_lab_background(camera: TrueCamera) -> np.ndarray:
    """The empty lab (floor z = 0, two walls behind the capture volume): (H, W, 3) float BGR."""
    w, h = camera.image_size
    image = np.zeros((h, w, 3))
    image[:] = WALL_BGR * 0.9
    zbuf = np.full((h, w), np.inf)
    big = 1e5
    surfaces = [  # origin, u_axis, v_axis, u range, v range, colour
        (np.array([-big / 2, -big / 2, 0.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), FLOOR_BGR),
        (np.array([WALL_DISTANCE_MM, -big / 2, 0.0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), WALL_BGR),
        (np.array([-big / 2, WALL_DISTANCE_MM, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
         WALL_BGR * 0.95),
    ]
    for origin, ua, va, colour in surfaces:
        depth, u, v, du, dv = _plane_coordinates(camera, origin, ua, va)
        cov = _box_filtered_inside(u, 0, big, du) * _box_filtered_inside(v, 0, big, dv)
        # a faint texture so the floor and walls are not flat fields
        shade = 1.0 + 0.03 * np.sin(u / 97.0) * np.sin(v / 131.0)
        _composite(image, zbuf, depth, cov, colour * shade[..., None])
    return image


def render_rig(camera: TrueCamera, rig: Rig, *, background: np.ndarray | None = None,
               box_depth_mm: float = 400.0) -> np.ndarray:
    """The rig in the empty lab: the box carrying the boards, every board printed black on white.

    Returns (H, W, 3) float BGR radiance in [0, 1]."""
    image = (render_lab_background(camera) if background is None else background).copy()
    h, w = image.shape[:2]
    zbuf = np.full((h, w), np.inf)
    pts = np.concatenate([b.all_corners()[0] for b in rig.boards])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    top = hi[2] + 60.0
    # the box's two front faces on the planes of the boards (x = lo_x and y = lo_y)
    faces = [(np.array([lo[0], lo[1], 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
              max(hi[0] - lo[0], box_depth_mm)),
             (np.array([lo[0], lo[1], 0.0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
              max(hi[1] - lo[1], box_depth_mm))]
    for origin, ua, va, width in faces:
        depth, u, v, du, dv = _plane_coordinates(camera, origin, ua, va)
        cov = _box_filtered_inside(u, 0, width, du) * _box_filtered_inside(v, 0, top, dv)
        _composite(image, zbuf, depth - 0.5, cov, BOX_BGR)  # boards sit on the face: the face loses ties
    for board in rig.boards:
        depth, u, v, du, dv = _plane_coordinates(camera, board.origin_mm, board.col_axis, board.row_axis)
        s = board.square_mm
        su = _box_filtered_square_wave(u / s, du / s)
        sv = _box_filtered_square_wave(v / s, dv / s)
        black = 0.5 + 0.5 * su * sv  # 1 on square (0, 0)
        grey = WHITE_LEVEL - (WHITE_LEVEL - BLACK_LEVEL) * black
        cov = (_box_filtered_inside(u, 0, board.cols * s, du) * _box_filtered_inside(v, 0, board.rows * s, dv))
        _composite(image, zbuf, depth - 1.0, cov, grey[..., None] * np.ones(3))
    return image


class Sensor:
    """Turns scene radiance into webcam frames. Noise comes from a bank drawn once from the seed, then
    offset at random per frame: cheap and reproducible."""

    def __init__(self, model: SensorModel, image_size=(640, 480), seed: int = 0, bank: int = 6):
        self.model = model
        self.rng = np.random.default_rng(seed)
        w, h = image_size
        self._pad = 32
        # noise as (positive, negative) uint8 parts: two saturating cv2 adds, fast and GIL-free
        self._bank = []
        for _ in range(bank if model.noise_sd_dn > 0 else 0):
            n = np.round(self.rng.normal(0.0, model.noise_sd_dn, (h + self._pad, w + self._pad, 3)))
            self._bank.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))

    def expose(self, radiance: np.ndarray, *, decode: bool = True) -> tuple[np.ndarray, bytes | None]:
        """(H, W, 3) float radiance (or uint8) -> (H, W, 3) uint8 BGR, blurred, noisy, compressed, and the
        JPEG it was decoded from (None without compression): an MJPG webcam's frame, bytes and all, which a
        recorder stores as they are instead of encoding the image again. decode=False skips decoding the
        JPEG (for a recorder that keeps only the bytes): the image is then the one before compression."""
        img = radiance if radiance.dtype == np.uint8 else np.clip(radiance * 255.0 + 0.5, 0, 255).astype(np.uint8)
        if self.model.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.model.blur_sigma_px)
        if self._bank:
            h, w = img.shape[:2]
            pos, neg = self._bank[int(self.rng.integers(len(self._bank)))]
            dy, dx = self.rng.integers(0, self._pad, size=2)
            img = cv2.subtract(cv2.add(img, pos[dy:dy + h, dx:dx + w]), neg[dy:dy + h, dx:dx + w])
        if self.model.jpeg_quality > 0:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(self.model.jpeg_quality)])
            return (cv2.imdecode(buf, cv2.IMREAD_COLOR) if decode else img), buf.tobytes()
        return img, None


def to_uint8(radiance: np.ndarray) -> np.ndarray:
    return np.clip(radiance * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---- the subject -------------------------------------------------------------------------------------------

def draw_sphere(image: np.ndarray, camera: TrueCamera, center_mm: np.ndarray, radius_mm: float,
                colour_bgr, *, supersample: int = 4) -> None:
    """Draw an exactly projected sphere into a uint8 (H, W, 3) image in place, anti-aliased by supersampling
    (ray-sphere coverage per sub-pixel, distortion included)."""
    center_mm = np.asarray(center_mm, float)
    c = camera.project(center_mm[None])[0]
    depth = float(camera.depth_mm(center_mm[None])[0])
    if not np.all(np.isfinite(c)) or depth <= radius_mm:
        return
    r_px = camera.K[0, 0] * radius_mm / depth
    h, w = image.shape[:2]
    x0, x1 = int(np.floor(c[0] - r_px - 2)), int(np.ceil(c[0] + r_px + 2)) + 1
    y0, y1 = int(np.floor(c[1] - r_px - 2)), int(np.ceil(c[1] + r_px + 2)) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return
    n = supersample
    off = (np.arange(n) + 0.5) / n - 0.5
    ys = (np.arange(y0, y1)[:, None] + off[None, :]).ravel()
    xs = (np.arange(x0, x1)[:, None] + off[None, :]).ravel()
    gx, gy = np.meshgrid(xs, ys)
    rays = _rays_for_pixels(camera, gx.ravel(), gy.ravel())
    to_c = center_mm - camera.center_mm
    along = rays @ to_c
    miss2 = to_c @ to_c - along ** 2
    inside = (miss2 <= radius_mm ** 2) & (along > 0)
    # mild, symmetric shading: the limb is darker, so the blob's centroid stays on the projected centre
    shade = np.where(inside, 1.0 - 0.25 * miss2 / radius_mm ** 2, 0.0)
    cov = inside.reshape(len(ys), len(xs)).astype(float)
    sh = shade.reshape(len(ys), len(xs))
    cov = cov.reshape(y1 - y0, n, x1 - x0, n).mean(axis=(1, 3))
    sh = sh.reshape(y1 - y0, n, x1 - x0, n).sum(axis=(1, 3)) / np.maximum(
        inside.reshape(y1 - y0, n, x1 - x0, n).sum(axis=(1, 3)), 1)
    patch = image[y0:y1, x0:x1].astype(float)
    colour = np.asarray(colour_bgr, float) * 255.0
    patch = patch * (1 - cov[..., None]) + cov[..., None] * (colour * sh[..., None])
    image[y0:y1, x0:x1] = np.clip(patch + 0.5, 0, 255).astype(np.uint8)


def _rays_for_pixels(camera: TrueCamera, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    pts = camera.as_dlt_camera().undistort(np.column_stack([xs, ys])) if (camera.k1 or camera.k2) else \
        np.column_stack([xs, ys])
    K = camera.K
    xn = (pts[:, 0] - K[0, 2]) / K[0, 0]
    yn = (pts[:, 1] - K[1, 2]) / K[1, 1]
    d = np.column_stack([xn, yn, np.ones_like(xn)]) @ camera.R
    return d / np.linalg.norm(d, axis=1, keepdims=True)


_ANGLES = np.linspace(0, 2 * np.pi, 24, endpoint=False)
_CIRCLE = np.column_stack([np.cos(_ANGLES), np.sin(_ANGLES)])  # each end disc's outline, unit radius


def draw_capsules(image: np.ndarray, camera: TrueCamera, ends_mm: np.ndarray, radii_mm, colours_bgr) -> None:
    """Segments ends_mm (K, 2, 3) mm with radii (K,) mm and colours (K, 3) BGR in [0, 1], far ones first
    (painter's order, by the depth of each segment's middle); all projected in one call."""
    ends = np.asarray(ends_mm, float).reshape(-1, 3)
    radii = np.asarray(radii_mm, float)
    c = camera.project(ends).reshape(-1, 2, 2)
    depth = camera.depth_mm(ends).reshape(-1, 2)
    order = np.argsort(-depth.mean(axis=1), kind="stable")
    scale = camera.K[0, 0] * radii[:, None] / depth  # (K, 2) each end disc's radius in pixels
    for i in order:
        if not np.all(np.isfinite(c[i])) or np.any(depth[i] <= radii[i]):
            continue
        pts = (c[i][:, None, :] + _CIRCLE[None] * scale[i][:, None, None]).reshape(-1, 2)
        hull = cv2.convexHull((pts * 16).astype(np.int32))
        colour = tuple(float(v) * 255.0 for v in colours_bgr[i])
        cv2.fillConvexPoly(image, hull, colour, lineType=cv2.LINE_AA, shift=4)
