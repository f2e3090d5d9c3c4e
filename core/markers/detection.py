"""Green marker detection and tracking (II.E: "filtering all colours except green and computing the centroid
of the detected pixel clusters").

Detection: an HSV range picks candidate pixels; a small opening removes sensor speckle; connected clusters
are gated by area and shape. The centroid is sub-pixel: pixels around each cluster are weighted by their
alpha of the mix of marker colour and the background behind it (filled in from around), so a pixel half covered
by the marker counts half.

Tracking: two identities, the ankle marker (the lower one in the image) and the COG marker (above the
navel). Each is predicted from its last positions and takes the nearest candidate inside a gate, so a stray
green object or a missed frame does not swap them.

Images are (H, W, 3) uint8 BGR; positions are pixels, origin at the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from core.compiled import compiled
from core.errors import InputError

MARKER_NAMES = ("ankle", "cog")


@dataclass(frozen=True)
class HsvRange:
    """OpenCV's HSV scale: H 0..179, S and V 0..255. The default takes lime to emerald green under dim or
    bright light and leaves yellow (H about 20-25), cyan (H 85 and up, also its dark edges) out."""

    h_lo: int = 30
    h_hi: int = 80
    s_lo: int = 70
    s_hi: int = 255
    v_lo: int = 45
    v_hi: int = 255

    def __post_init__(self):
        for name, lo, hi, top in (("H", self.h_lo, self.h_hi, 179), ("S", self.s_lo, self.s_hi, 255),
                                  ("V", self.v_lo, self.v_hi, 255)):
            if not (0 <= lo <= hi <= top):
                raise InputError(f"HSV range: {name} must satisfy 0 <= low <= high <= {top} (got {lo}..{hi})")

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class DetectorSettings:
    hsv: HsvRange = HsvRange()
    min_area_px: int = 6
    max_area_px: int = 40000
    min_fill: float = 0.3     # cluster area / bounding-box area
    max_aspect: float = 4.0   # long side / short side of the bounding box
    open_px: int = 1          # radius of the morphological opening (0 = none)


@dataclass(frozen=True)
class Blob:
    """A green cluster: sub-pixel centroid (x, y) px, area_px, bbox (x, y, w, h), fill, aspect."""

    x: float
    y: float
    area_px: int
    bbox: tuple[int, int, int, int]
    fill: float
    aspect: float

    def as_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "area_px": self.area_px, "bbox": list(self.bbox), "fill": self.fill,
                "aspect": self.aspect}


def one_opencv_thread_per_caller() -> None:
    """Let OpenCV run each call on the calling thread, without its own worker threads. The app's GUI process
    already runs its OpenCV work on four threads (two capture threads, two writers), and on 640x480 images a
    second layer of threads costs more in waking and waiting than it gains: measured 2.0-2.1 ms against
    2.3-2.8 ms per live frame pair, and 10 % less CPU for the whole app while recording. (The calibration
    fit, one image at a time, is 15 % faster with OpenCV's threads, so the analysis process keeps them.)
    Process-wide: call it in the process's start-up, not from library code."""
    cv2.setNumThreads(1)


def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise InputError(f"marker detection needs an (H, W, 3) uint8 BGR image, got {img.shape} {img.dtype}")
    return img


def green_mask(image: np.ndarray, hsv: HsvRange = HsvRange()) -> np.ndarray:
    """(H, W) uint8 mask (255 = inside the range)."""
    img = _check_image(image)
    hsv_img = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv_img, (hsv.h_lo, hsv.s_lo, hsv.v_lo), (hsv.h_hi, hsv.s_hi, hsv.v_hi))


# BGR -> (luma, chroma). MJPG keeps luma at full resolution but halves chroma and quantises it in
# 8x8 blocks; measuring the mix in this space (rather than BGR) halved the centroid scatter on MJPG frames.
_TO_YCC = np.array([[0.114, 0.587, 0.299],
                    [0.5, -0.331, -0.169],
                    [-0.081, -0.419, 0.5]]).T  # (3, 3): BGR row vector @ _TO_YCC = (Y, Cb, Cr)

# The background behind the marker is a normalised convolution of the pixels around it: a Gaussian-weighted
# mean of the nearest background pixels. Against cv2.inpaint (Telea) it halved the side view's centroid bias
# (0.18 -> 0.09 px), where the marker sits on the body's outline; deep inside a large marker it fades to dark,
# where it does not matter (those pixels are the marker's own colour, alpha 1 whatever lies behind).
_BACKGROUND_SIGMA_PX = 2.0
_BACKGROUND_TAPS = np.exp(-0.5 * (np.arange(-8, 9) / _BACKGROUND_SIGMA_PX) ** 2)  # to 4 sigma, as OpenCV's
_BACKGROUND_TAPS /= _BACKGROUND_TAPS.sum()
# The mix is measured within 2 px of the cluster (a 3 px reach was worse on the virtual lab's side view: other
# edges of the body come into it).
_NEAR_PX = 2
# Each channel of the mix is weighted by how well it is known: 1 / (its floor^2 + the variance of the background
# in a ring 4 px wide around the marker). The floor is the error of a channel on a plain background: MJPG
# halves chroma and quantises it more coarsely than luma (with the background known, the chroma's centroid of
# rendered markers at quality 60-90 scattered about 5x the luma's). A background of two colours (the marker at
# the end of a limb, on the body's outline) is not known behind the marker in the channels where they differ, and
# the ring's variance says so. On rendered spheres of 3.5-8 px radius at the end of a limb of any colour, with
# blur, noise and MJPG 60-95, these weights took the centroid's RMS error from 0.23-0.24 px (equal weights) to
# 0.14-0.15 px, and without MJPG from 0.09-0.17 px to 0.04-0.07 px (tests/test_markers.py holds one). On the
# virtual lab's side view the steady bias fell from 0.09 to 0.08 px and the frame-to-frame scatter rose from 0.05
# to 0.06 px: where the trunk and the wall differ, that channel counts less.
_RING_PX = 4
_CHANNEL_FLOOR = np.array([2.0, 6.0, 6.0])  # Y, Cb, Cr: DN
_MIN_CONTRAST2 = 25.0  # squared YCC distance of marker to background below which the mix cannot be told


@compiled(nogil=True)
def _dilate_rows(mask, radius):
    """(h, w) bool: within radius px along its row of a True of mask (h, w)."""
    h, w = mask.shape
    out = np.zeros((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            if mask[i, j]:
                out[i, max(j - radius, 0):min(j + radius + 1, w)] = True
    return out


@compiled(nogil=True)
def _dilate(mask, radius):
    """(h, w) bool: within radius px (a square) of a True of mask (h, w): a row pass, then one over the columns."""
    return _dilate_rows(np.ascontiguousarray(_dilate_rows(mask, radius).T), radius).T


@compiled(nogil=True)
def _alpha_sums(patch, inside, to_ycc, taps, floor, near_px, ring_px, min_contrast2):
    """Alpha-weighted sums over a patch around one cluster: (sum alpha, sum alpha x, sum alpha y), x and y the
    patch's column and row. patch: (h, w, 3) uint8 BGR; inside: (h, w) uint8, 1 = the cluster's pixels;
    floor: (3,) the channels' error on a plain background (Y, Cb, Cr DN).

    Each pixel near the cluster (within near_px) is a mix alpha M + (1 - alpha) B of the marker's colour M (the
    median of the cluster's core, a 3x3 erosion) and the background B behind it, filled in from the pixels beyond
    `near` (so a marker in front of an edge between two colours is still measured right); alpha is the weighted
    least-squares mix, each channel weighted by 1 / (floor^2 + the variance of the background in a ring ring_px
    wide beyond `near`)."""
    h, w = inside.shape
    cluster = inside > 0
    near = _dilate(cluster, near_px)
    ring = _dilate(cluster, near_px + ring_px)
    core = np.zeros((h, w), np.bool_)
    n_core = 0
    for i in range(1, h - 1):
        for j in range(1, w - 1):
            if cluster[i - 1:i + 2, j - 1:j + 2].all():
                core[i, j] = True
                n_core += 1
    if n_core == 0:  # a cluster too thin to erode: all of it is its core
        core = cluster.copy()
        n_core = int(cluster.sum())
    pix = np.empty((h, w, 3))
    for i in range(h):
        for j in range(w):
            for c in range(3):
                pix[i, j, c] = (patch[i, j, 0] * to_ycc[0, c] + patch[i, j, 1] * to_ycc[1, c]
                                + patch[i, j, 2] * to_ycc[2, c])
    core_pix = np.empty((3, n_core))
    n = 0
    for i in range(h):
        for j in range(w):
            if core[i, j]:
                for c in range(3):
                    core_pix[c, n] = pix[i, j, c]
                n += 1
    marker = np.array([np.median(core_pix[0]), np.median(core_pix[1]), np.median(core_pix[2])])
    ring_sum, ring_sq, n_ring = np.zeros(3), np.zeros(3), 0
    for i in range(h):
        for j in range(w):
            if ring[i, j] and not near[i, j]:
                n_ring += 1
                for c in range(3):
                    ring_sum[c] += pix[i, j, c]
                    ring_sq[c] += pix[i, j, c] * pix[i, j, c]
    weight_c = np.empty(3)
    for c in range(3):
        spread = ring_sq[c] / n_ring - (ring_sum[c] / n_ring) ** 2 if n_ring > 3 else 0.0
        weight_c[c] = 1.0 / (floor[c] * floor[c] + max(spread, 0.0))
    r = taps.size // 2
    near_cols = np.nonzero(near.sum(axis=0))[0]
    rows = np.zeros((h, w, 4))  # the convolution along rows of (background pixels, their weight); 0 beyond
    for i in range(h):
        for j in range(near_cols[0], near_cols[-1] + 1):  # only where a near pixel's column pass reads it
            for k in range(-r, r + 1):
                jj = j + k
                if 0 <= jj < w and not near[i, jj]:
                    g = taps[k + r]
                    for c in range(3):
                        rows[i, j, c] += g * pix[i, jj, c]
                    rows[i, j, 3] += g
    total = sum_x = sum_y = 0.0
    background = np.empty(3)
    for i in range(h):
        for j in range(w):
            if not near[i, j]:
                continue
            acc = np.zeros(4)
            for k in range(-r, r + 1):
                ii = i + k
                if 0 <= ii < h:
                    for c in range(4):
                        acc[c] += taps[k + r] * rows[ii, j, c]
            weight = max(acc[3], 1e-3)
            contrast2 = weighted2 = mix = 0.0
            for c in range(3):
                background[c] = acc[c] / weight
                diff = marker[c] - background[c]
                contrast2 += diff * diff
                weighted2 += weight_c[c] * diff * diff
                mix += weight_c[c] * (pix[i, j, c] - background[c]) * diff
            alpha = mix / weighted2 if contrast2 > min_contrast2 else float(inside[i, j])
            alpha = min(max(alpha, 0.0), 1.0)
            total += alpha
            sum_x += alpha * j
            sum_y += alpha * i
    return total, sum_x, sum_y


def _subpixel_centroid(image: np.ndarray, labels: np.ndarray, label: int, bbox) -> tuple[float, float]:
    """Alpha-weighted centroid (x, y) px of cluster `label` with bounding box bbox (x, y, w, h), from a patch
    beyond the box by the mix's reach and the background ring (_alpha_sums)."""
    x, y, w, h = bbox
    m = _NEAR_PX + _RING_PX + 1
    H, W = labels.shape
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, W), min(y + h + m, H)
    inside = (labels[y0:y1, x0:x1] == label).view(np.uint8)
    patch = np.array(image[y0:y1, x0:x1], order="C")  # a writable C copy: one compiled signature for any frame
    total, sum_x, sum_y = _alpha_sums(patch, inside, _TO_YCC, _BACKGROUND_TAPS, _CHANNEL_FLOOR, _NEAR_PX, _RING_PX,
                                      _MIN_CONTRAST2)
    if not total > 0:  # no contrast anywhere: the cluster's own pixels
        ys, xs = np.nonzero(inside)
        return float(x0 + xs.mean()), float(y0 + ys.mean())
    return x0 + sum_x / total, y0 + sum_y / total


def warm_up() -> None:
    """Compile (or load from numba's cache) the centroid kernel now, not on a capture thread's first frame."""
    image = np.zeros((24, 24, 3), np.uint8)
    image[8:16, 8:16] = (40, 200, 40)
    detect_markers(image)


def detect_markers(image: np.ndarray, settings: DetectorSettings = DetectorSettings(), *,
                   roi: tuple[int, int, int, int] | None = None) -> list[Blob]:
    """Green clusters that pass the gates, largest first. roi: (x, y, w, h) to search only part of the
    image (positions are still full-image pixels)."""
    img = _check_image(image)
    ox = oy = 0
    if roi is not None:
        rx, ry, rw, rh = (int(v) for v in roi)
        H, W = img.shape[:2]
        rx0, ry0, rx1, ry1 = max(rx, 0), max(ry, 0), min(rx + rw, W), min(ry + rh, H)
        if rx1 <= rx0 or ry1 <= ry0:
            return []
        img = img[ry0:ry1, rx0:rx1]
        ox, oy = rx0, ry0
    mask = green_mask(img, settings.hsv)
    if settings.open_px > 0:
        k = 2 * settings.open_px + 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs = []
    for lab in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[lab])
        if not settings.min_area_px <= area <= settings.max_area_px:
            continue
        fill = area / float(w * h)
        aspect = max(w, h) / float(min(w, h))
        if fill < settings.min_fill or aspect > settings.max_aspect:
            continue
        cx, cy = _subpixel_centroid(img, labels, lab, (x, y, w, h))
        blobs.append(Blob(x=cx + ox, y=cy + oy, area_px=area, bbox=(x + ox, y + oy, w, h), fill=fill,
                          aspect=aspect))
    blobs.sort(key=lambda b: -b.area_px)
    return blobs


def tune_from_click(image: np.ndarray, x: float, y: float, *, radius_px: int = 3) -> HsvRange:
    """An HSV range for the marker under a click at (x, y): its hue +- 12, saturation and value down to
    half of the marker's own, so shading and motion blur stay inside."""
    img = _check_image(image)
    H, W = img.shape[:2]
    xi, yi = int(round(x)), int(round(y))
    if not (0 <= xi < W and 0 <= yi < H):
        raise InputError(f"the click ({x:.0f}, {y:.0f}) is outside the {W}x{H} image")
    patch = img[max(yi - radius_px, 0):yi + radius_px + 1, max(xi - radius_px, 0):xi + radius_px + 1]
    hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(float)
    h, s, v = np.median(hsv, axis=0)
    if s < 40 or v < 25:
        raise InputError("the clicked point is not a coloured marker (too grey or too dark); click the middle "
                         "of a marker")
    return HsvRange(h_lo=int(max(h - 12, 0)), h_hi=int(min(h + 12, 179)), s_lo=int(max(s * 0.5, 30)), s_hi=255,
                    v_lo=int(max(v * 0.45, 20)), v_hi=255)


# ---- tracking --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MarkerFix:
    """Both markers in one frame: positions (2, 2) px [ankle, cog] (NaN = not seen), predicted: which are
    predictions only, candidates: how many blobs passed the gates."""

    positions: np.ndarray
    seen: tuple[bool, bool]
    candidates: int


class MarkerTracker:
    """Keeps the ankle and COG identities across frames of one camera."""

    def __init__(self, *, gate_px: float = 25.0, max_missed: int = 10, min_separation_px: float = 30.0):
        self.gate_px = gate_px
        self.max_missed = max_missed
        self.min_separation_px = min_separation_px
        self.reset()

    def reset(self) -> None:
        self._pos = np.full((2, 2), np.nan)
        self._vel = np.zeros((2, 2))
        self._missed = np.zeros(2, int)
        self.initialised = False

    @property
    def missed(self) -> np.ndarray:
        return self._missed.copy()

    def predicted(self) -> np.ndarray:
        """(2, 2) where the ankle and COG markers are expected next (NaN before initialisation)."""
        return self._pos + self._vel

    def _initialise(self, pts: np.ndarray, areas: np.ndarray) -> bool:
        best, best_score = None, -np.inf
        for i in range(len(pts)):
            for j in range(len(pts)):
                if i == j:
                    continue
                dx, dy = pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1]  # i below j
                if dy < self.min_separation_px or abs(dx) > dy:
                    continue  # a standing body: the COG marker is well above the ankle marker
                size = min(areas[i], areas[j]) / max(areas[i], areas[j])
                score = dy - 2.0 * abs(dx) + 50.0 * size
                if score > best_score:
                    best, best_score = (i, j), score
        if best is None:
            return False
        self._pos = np.array([pts[best[0]], pts[best[1]]])
        self._vel[:] = 0.0
        self._missed[:] = 0
        self.initialised = True
        return True

    def update(self, blobs: list[Blob]) -> MarkerFix:
        pts = np.array([[b.x, b.y] for b in blobs]).reshape(-1, 2)
        areas = np.array([b.area_px for b in blobs], float)
        if not self.initialised:
            if not self._initialise(pts, areas):
                return MarkerFix(np.full((2, 2), np.nan), (False, False), len(blobs))
            return MarkerFix(self._pos.copy(), (True, True), len(blobs))
        pred = self._pos + self._vel
        seen = [False, False]
        out = np.full((2, 2), np.nan)
        if len(pts):
            d = np.linalg.norm(pred[:, None, :] - pts[None, :, :], axis=2)  # (2, B)
            gates = self.gate_px + 2.0 * np.linalg.norm(self._vel, axis=1) + 5.0 * self._missed
            taken = set()
            for m in np.argsort(d.min(axis=1)):
                order = np.argsort(d[m])
                for b in order:
                    if b in taken or d[m, b] > gates[m]:
                        continue
                    taken.add(int(b))
                    new = pts[b]
                    if self._missed[m] == 0:
                        self._vel[m] = 0.5 * self._vel[m] + 0.5 * (new - self._pos[m])
                    else:
                        self._vel[m] *= 0.5
                    self._pos[m] = new
                    self._missed[m] = 0
                    out[m] = new
                    seen[m] = True
                    break
        for m in range(2):
            if not seen[m]:
                self._missed[m] += 1
                self._pos[m] = pred[m]
        if np.all(self._missed > self.max_missed):
            self.reset()
        return MarkerFix(out, (seen[0], seen[1]), len(blobs))


def detect_and_track(image: np.ndarray, tracker: MarkerTracker,
                     settings: DetectorSettings = DetectorSettings(), *, window_px: int = 40) -> MarkerFix:
    """One frame: once both markers are tracked, search only windows of +-window_px around their predicted
    positions (fast, and blind to green things elsewhere); otherwise the whole image."""
    if tracker.initialised and np.all(tracker.missed <= 2):
        blobs = []
        for x, y in tracker.predicted():
            if not (np.isfinite(x) and np.isfinite(y)):
                break
            found = detect_markers(image, settings, roi=(int(x) - window_px, int(y) - window_px,
                                                         2 * window_px + 1, 2 * window_px + 1))
            blobs.extend(b for b in found if all(abs(b.x - o.x) > 0.5 or abs(b.y - o.y) > 0.5 for o in blobs))
        else:
            return tracker.update(blobs)
    return tracker.update(detect_markers(image, settings))


def with_hsv(settings: DetectorSettings, hsv: HsvRange) -> DetectorSettings:
    return replace(settings, hsv=hsv)
