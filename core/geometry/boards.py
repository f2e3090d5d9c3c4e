"""Finding a calibration rig's checkerboards in an image and naming every corner.

A rig holds several identical boards, so a board found in the image says nothing about which board it is.
The pipeline:

1. free detection: OpenCV's sector-based detector on a 2x upsampled image, masking each board found and
   looking again, until no more are found;
2. assignment: every way of naming two boards on different planes gives a linear DLT, extended to the
   other detections it predicts; each distinct naming is then checked against the image (step 3) and the
   one under which the most rig boards are really seen wins. A runner-up that does as well means the view
   is ambiguous (refused);
3. model-based refinement: each board of the rig (found or not) is resampled through the current camera
   model into a fronto-parallel image, where its corners are refined with cornerSubPix and mapped back.
   Boards the free detector missed (strongly foreshortened ones) are recovered this way; a board counts as
   found only if its rectified image really is a checkerboard.

Images: (H, W) or (H, W, 3) uint8 or float. Corners: (N, 2) float pixels, origin at the centre of the
top-left pixel.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import cv2
import numpy as np

from core.geometry import dlt
from core.errors import CalibrationError
from core.geometry.rig import Board, Rig

RECT_PX_PER_SQUARE = 12
RECT_MARGIN_SQUARES = 0.5
MATCH_TOLERANCE_PX = 3.0
MIN_CHECKER_SCORE = 0.5
MAX_STILL_CHANGE_DN = 6.0  # sensor noise and MJPG leave about 2 grey levels between frames of a still view


@dataclass(frozen=True)
class RigDetection:
    """Corners of the rig seen in one camera.

    points_2d: (N, 2) float pixels; points_3d: (N, 3) mm; ids: N corner ids ('board:i:j');
    boards_found / boards_missing: board ids; fit: the DLT fitted to exactly these corners (with radial
    distortion when asked for), the camera model the corners were refined through."""

    points_2d: np.ndarray
    points_3d: np.ndarray
    ids: list[str]
    boards_found: list[str]
    boards_missing: list[str]
    fit: dlt.DltFit
    free_detections: int
    notes: list[str] = field(default_factory=list)

    @property
    def camera(self) -> dlt.DltCamera:
        return self.fit.camera


MIN_IMAGE_SIDE_PX = 120


def to_gray_float(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.float32) if img.dtype != np.uint8 else img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32)


def average_frames(frames: list[np.ndarray]) -> np.ndarray:
    """Average still frames of a still rig (sensor noise falls as 1/sqrt(n)): (H, W) float32 grey."""
    if not frames:
        raise CalibrationError("no frames to average; capture at least one frame of the rig")
    shapes = {np.asarray(f).shape[:2] for f in frames}
    if len(shapes) != 1:
        raise CalibrationError(f"the frames to average differ in size ({sorted(shapes)}); use one camera mode")
    grays = [to_gray_float(f) for f in frames]
    median = np.median(grays, axis=0)
    for k, g in enumerate(grays):
        change = float(np.mean(np.abs(g - median)))
        if change > MAX_STILL_CHANGE_DN:
            raise CalibrationError(
                f"the view changed while the frames were captured (frame {k + 1} differs from the others by "
                f"{change:.1f} grey levels on average): keep the rig, the cameras and people still, then capture "
                "again")
    return np.mean(grays, axis=0).astype(np.float32)


def _board_grid(board: Board) -> np.ndarray:
    """(M, 2) board coordinates (in squares) of the inner corners, in OpenCV's order."""
    jj, ii = np.mgrid[1:board.rows, 1:board.cols]
    return np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)


# (detector, x scale, y scale, most new boards), cheap first; stretching x helps oblique boards. The sector
# detector is slow, and its last search, the one that finds nothing more, costs the most: so first one board
# at a time, as a single board on the rig's other face is often all the naming needs.
FREE_ATTEMPTS = (
    ("classic", 2.0, 2.0, None),
    ("classic", 3.0, 2.0, None),
    ("sector", 2.0, 2.0, 1),
    ("sector", 2.0, 2.0, None),
)


def detect_free(gray: np.ndarray, pattern: tuple[int, int], max_boards: int = 16, *,
                detector: str = "classic", scale=(2.0, 2.0), known: list[np.ndarray] | None = None,
                max_new: int | None = None) -> list[np.ndarray]:
    """Boards of inner-corner pattern (cols-1, rows-1) found without the rig's help: list of (M, 2) px.

    Each board found is painted over (white, a quiet zone for its neighbours) and the search repeats.
    detector: 'classic' (fast) or 'sector' (OpenCV's sector-based one: slower, finds some the classic
    misses); scale: the upsampling (x, y) used for the search; known: boards found before, painted over
    first, so only new ones are returned; max_new: stop after this many new boards (None: until no more)."""
    sx, sy = scale
    img8 = np.clip(gray, 0, 255).astype(np.uint8)
    work = cv2.resize(img8, None, fx=sx, fy=sy, interpolation=cv2.INTER_CUBIC)
    cols, rows = pattern[0] + 1, pattern[1] + 1
    jj, ii = np.mgrid[1:rows, 1:cols]
    grid = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float32)
    outer = np.array([[[-0.15, -0.15], [cols + 0.15, -0.15], [cols + 0.15, rows + 0.15], [-0.15, rows + 0.15]]],
                     np.float32)
    to_work = np.array([sx, sy])
    offset = (1.0 / to_work - 1.0) / 2.0  # cv2.resize keeps pixel centres: src = dst / s + (1 / s - 1) / 2

    def paint(corners_work: np.ndarray) -> bool:
        H, _ = cv2.findHomography(grid, corners_work.astype(np.float32))
        if H is None:
            return False
        quad = cv2.perspectiveTransform(outer, H)[0]
        cv2.fillConvexPoly(work, np.round(quad).astype(np.int32), 255)
        return True

    for c in known or []:
        paint((c - offset) * to_work)
    if detector == "classic":
        def find(im):
            return cv2.findChessboardCorners(im, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH |
                                             cv2.CALIB_CB_NORMALIZE_IMAGE)
    elif detector == "sector":
        def find(im):
            return cv2.findChessboardCornersSB(im, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    else:
        raise ValueError(f"unknown detector {detector!r}")
    found = []
    while len(found) + len(known or []) < max_boards and (max_new is None or len(found) < max_new):
        ok, corners = find(work)
        if not ok:
            break
        c = corners.reshape(-1, 2).astype(np.float64)
        found.append(c / to_work + offset)
        if not paint(c):
            break
    return found


def _orientations(board: Board) -> list[np.ndarray]:
    """Index permutations taking a detected board's corners to the board's own order. A detector may start
    at any outer corner and run either way along the rows; the camera check rules out the wrong ones."""
    n_per_row, n_rows = board.cols - 1, board.rows - 1
    idx = np.arange(n_per_row * n_rows).reshape(n_rows, n_per_row)
    return [idx.ravel(), idx[::-1, ::-1].ravel(), idx[::-1, :].ravel(), idx[:, ::-1].ravel()]


@dataclass
class _Hypothesis:
    names: dict  # detection index -> (board index, orientation index)
    camera: dlt.DltCamera
    rms_px: float


MAX_CAMERA_DISTANCE_MM = 50_000.0


def camera_is_plausible(camera: dlt.DltCamera, X: np.ndarray) -> bool:
    """A fitted camera that could be a webcam looking at these points: a real camera (see _camera_is_sane)
    within 50 m of them. An affine (centre at infinity) fit can reach a small RMS on a small rig."""
    if not _camera_is_sane(camera.matrix, X):
        return False
    centre = camera.decompose().center
    return bool(np.all(np.isfinite(centre)) and np.linalg.norm(centre - X.mean(axis=0)) < MAX_CAMERA_DISTANCE_MM)


def _camera_is_sane(P: np.ndarray, X: np.ndarray) -> bool:
    """A real camera: roughly square pixels, little skew, and (cheirality) every point in front of it. A
    mirror-image or degenerate naming of the boards can fit the linear DLT as well as the right one, but
    not as a real camera."""
    M = P[:, :3]
    sv = np.linalg.svd(M, compute_uv=False)
    if not np.all(np.isfinite(sv)) or sv[-1] < 1e-6 * sv[0]:
        return False
    dec = dlt.decompose_projection(P)
    fx, fy, skew = dec.K[0, 0], dec.K[1, 1], dec.K[0, 1]
    if not (fx > 0 and 0.67 < fy / fx < 1.5 and abs(skew) < 0.1 * fx):
        return False
    w = (X @ P[2, :3] + P[2, 3]) * np.sign(np.linalg.det(M))
    return bool(np.all(w > 0))


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _project_batch(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(B, 3, 4), (N, 3) or (B, N, 3) -> (B, N, 2)."""
    Xh = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)
    h = np.einsum("bij,nj->bni", P, Xh) if X.ndim == 2 else np.einsum("bij,bnj->bni", P, Xh)
    return h[..., :2] / h[..., 2:3]


@dataclass(frozen=True)
class _PairTable:
    """What seeding needs of the rig alone, computed once per naming search: every ordered pair of
    non-coplanar boards (coplanar boards fix no DLT) with the 16 orientation pairs of each.
    pairs: (P, 2) board indices; X: (P * 16, 2 n, 3) mm, the two boards' corners stacked per problem;
    perms: (nb, 4, n) each board's orientation permutations (see _orientations)."""

    pairs: np.ndarray
    X: np.ndarray
    perms: np.ndarray


_COMBOS = list(itertools.product(range(4), range(4)))


def _pair_table(boards, grids3d) -> _PairTable:
    nb = len(boards)
    pairs = np.array([(b1, b2) for b1, b2 in itertools.permutations(range(nb), 2)
                      if abs(abs(boards[b1].normal @ boards[b2].normal) - 1.0) >= 1e-6], dtype=int).reshape(-1, 2)
    grids = np.stack(grids3d)  # one pattern for every board (detect_rig checks)
    X = np.concatenate([grids[pairs[:, 0]], grids[pairs[:, 1]]], axis=1)  # (P, 2n, 3)
    X = np.repeat(X, len(_COMBOS), axis=0)
    perms = np.stack([np.stack(_orientations(b)) for b in boards])
    return _PairTable(pairs=pairs, X=X, perms=perms)


def _seed_hypotheses(detections, d1: int, d2: int, boards, grids3d, table: _PairTable) -> list[_Hypothesis]:
    """Every naming of detections d1, d2 as two non-coplanar boards gives a DLT; extend each by naming the
    other detections after the boards it predicts, and refit."""
    out = []
    nb = len(boards)
    if not len(table.pairs):
        return out
    # every (board pair, orientation pair) in one batched linear DLT: the Python loop, not the SVDs, was the cost
    first = detections[d1][table.perms[table.pairs[:, 0]]]  # (P, 4, n, 2): d1 read in each orientation of b1
    second = detections[d2][table.perms[table.pairs[:, 1]]]
    P, _, n, _ = first.shape
    x_all = np.concatenate([np.broadcast_to(first[:, :, None], (P, 4, 4, n, 2)),
                            np.broadcast_to(second[:, None], (P, 4, 4, n, 2))], axis=3).reshape(P * 16, 2 * n, 2)
    X_all = table.X
    P_all = dlt.linear_projection(X_all, x_all)
    with np.errstate(divide="ignore", invalid="ignore"):
        err_all = np.sqrt(np.mean(np.sum((_project_batch(P_all, X_all) - x_all) ** 2, axis=2), axis=1))
    for flat in np.flatnonzero(err_all < MATCH_TOLERANCE_PX):
        (b1, b2), c = table.pairs[flat // len(_COMBOS)], flat % len(_COMBOS)
        X, Pc = X_all[flat], P_all[flat]
        if abs(Pc[2, 3]) < 1e-12 * np.abs(Pc).max():
            continue
        cam = dlt.DltCamera((Pc / Pc[2, 3]).reshape(-1)[:11])
        if not _camera_is_sane(cam.matrix, X):
            continue
        o1, o2 = _COMBOS[c]
        names = {d1: (int(b1), o1), d2: (int(b2), o2)}
        used = {int(b1), int(b2)}
        for d in range(len(detections)):
            if d in names:
                continue
            best = None
            for b in range(nb):
                if b in used:
                    continue
                proj = cam.project(grids3d[b])
                for o, perm in enumerate(table.perms[b]):
                    e = _rms(proj, detections[d][perm])
                    if best is None or e < best[0]:
                        best = (e, b, o)
            if best is not None and best[0] < MATCH_TOLERANCE_PX * 2:
                names[d] = (best[1], best[2])
                used.add(best[1])
        items = sorted(names.items())
        Xa = np.vstack([grids3d[b] for d, (b, o) in items])
        xa = np.vstack([detections[d][table.perms[b][o]] for d, (b, o) in items])
        try:
            cam_a = dlt.DltCamera(dlt.linear_dlt(Xa, xa))
        except (np.linalg.LinAlgError, CalibrationError):
            continue
        out.append(_Hypothesis(names=names, camera=cam_a, rms_px=_rms(cam_a.project(Xa), xa)))
    return out


def candidate_namings(detections: list[np.ndarray], rig: Rig, max_candidates: int = 6,
                      all_anchors: bool = False) -> list[_Hypothesis]:
    """Ways of naming the free detections with rig boards, best fitting first, one per distinct naming.
    They are only candidates: detect_rig keeps the one under which the most rig boards are really seen."""
    boards = rig.boards
    grids3d = [b.inner_corners()[0] for b in boards]
    if len(detections) < 2:
        raise CalibrationError(
            f"only {len(detections)} board(s) found in the image; the camera must see boards on both faces of "
            "the rig (check lighting, focus and that the rig fills a good part of the view)")
    enough = min(3, len(detections))
    # Seed from one anchor detection at a time: every naming of the anchor is tried against every other
    # detection, so the right naming of the whole view is among these if the anchor is a real board (a
    # spurious detection, e.g. two boards merged across the rig's edge, names nothing and the next is tried).
    hyps: list[_Hypothesis] = []
    table = _pair_table(boards, grids3d)
    for anchor in range(len(detections)):
        for d2 in range(len(detections)):
            if d2 != anchor:
                hyps.extend(_seed_hypotheses(detections, anchor, d2, boards, grids3d, table))
        if not all_anchors and hyps and max(len(h.names) for h in hyps) >= enough:
            break
    if not hyps:
        raise CalibrationError(
            "the boards found do not fit the rig file as one camera view: check that the rig file matches the "
            "rig (board sizes and positions) and that no other checkerboard is in view")
    hyps.sort(key=lambda h: (-len(h.names), h.rms_px))
    distinct, seen = [], set()
    for h in hyps:
        key = tuple(sorted((d, b) for d, (b, _) in h.names.items()))
        if key not in seen:
            seen.add(key)
            distinct.append(h)
        if len(distinct) >= max_candidates:
            break
    return distinct


def _rectify_board(gray: np.ndarray, camera: dlt.DltCamera, board: Board):
    """Resample the board through the camera model: (rect image, map from rect px -> board squares)."""
    ppsq, margin = RECT_PX_PER_SQUARE, RECT_MARGIN_SQUARES
    w = int(round((board.cols + 2 * margin) * ppsq))
    h = int(round((board.rows + 2 * margin) * ppsq))
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = xs / ppsq - margin, ys / ppsq - margin
    world = board.corner(u.ravel(), v.ravel())
    img_pts = camera.project(world).reshape(h, w, 2).astype(np.float32)
    rect = cv2.remap(gray, img_pts[..., 0], img_pts[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0)
    return rect


def _checker_score(rect: np.ndarray, board: Board) -> float:
    """Correlation of the rectified image with the ideal checker pattern (1 = perfect, 0 = unrelated)."""
    ppsq, margin = RECT_PX_PER_SQUARE, RECT_MARGIN_SQUARES
    h, w = rect.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = xs / ppsq - margin, ys / ppsq - margin
    inside = (u > 0.2) & (v > 0.2) & (u < board.cols - 0.2) & (v < board.rows - 0.2)
    frac_u, frac_v = np.mod(u, 1.0), np.mod(v, 1.0)
    away = (np.abs(frac_u - 0.5) < 0.3) & (np.abs(frac_v - 0.5) < 0.3)  # square centres only
    sel = inside & away
    ideal = -((np.floor(u) + np.floor(v)) % 2 == 0).astype(float)  # black on (0, 0)
    a, b = rect[sel] - rect[sel].mean(), ideal[sel] - ideal[sel].mean()
    denom = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 0 else 0.0


def refine_board(gray: np.ndarray, camera: dlt.DltCamera, board: Board) -> tuple[np.ndarray, float]:
    """Model-based sub-pixel corners of one board: ((M, 2) pixels in the board's order, checker score)."""
    rect = _rectify_board(gray, camera, board)
    score = _checker_score(rect, board)
    grid = _board_grid(board)
    ppsq, margin = RECT_PX_PER_SQUARE, RECT_MARGIN_SQUARES
    start = ((grid + margin) * ppsq).astype(np.float32).reshape(-1, 1, 2)
    win = ppsq // 2 - 1
    refined = cv2.cornerSubPix(rect, start.copy(), (win, win), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)).reshape(-1, 2)
    uv = refined.astype(np.float64) / ppsq - margin
    moved = np.linalg.norm(uv - grid, axis=1)
    if np.any(moved > 0.35):  # a corner that wandered off is not a corner of this board
        score = min(score, 0.0)
    return camera.project(board.corner(uv[:, 0], uv[:, 1])), score


def _measure(gray: np.ndarray, camera: dlt.DltCamera, rig: Rig, distortion: bool, passes: int):
    """Refine every board through the camera model and refit: (found {board index: (M, 2)}, camera, RMS px,
    the last fit or None). A board counts as found when its resampled image is a checkerboard and it lies
    inside the image."""
    found: dict[int, np.ndarray] = {}
    rms = float("inf")
    fit = None
    for _ in range(passes):
        found = {}
        for k, board in enumerate(rig.boards):
            corners, score = refine_board(gray, camera, board)
            if score >= MIN_CHECKER_SCORE and _inside_image(corners, gray.shape):
                found[k] = corners
        if len(found) < 2:
            return found, camera, rms, None
        X = np.vstack([rig.boards[k].inner_corners()[0] for k in sorted(found)])
        x = np.vstack([found[k] for k in sorted(found)])
        try:
            fit = dlt.fit_dlt(X, x, distortion=distortion and len(found) >= 3)
        except CalibrationError:  # e.g. every board found lies on one plane
            return {}, camera, rms, None
        if not camera_is_plausible(fit.camera, X):
            return {}, camera, rms, None  # a degenerate (e.g. affine) fit: this naming is not a view of the rig
        camera, rms = fit.camera, fit.rms_px
    return found, camera, rms, fit


def detect_rig(image_or_frames, rig: Rig, *, distortion: bool = False, passes: int = 3) -> RigDetection:
    """Find and name every corner of the rig in one camera's view (one image, or a list of still frames
    that are averaged first). distortion: refine through a model with radial distortion (k1, k2), so
    boards far from the image centre of a wide lens resample right. Raises CalibrationError, saying what to
    change, when it cannot."""
    gray = average_frames(image_or_frames) if isinstance(image_or_frames, (list, tuple)) else \
        to_gray_float(image_or_frames)
    if min(gray.shape[:2]) < MIN_IMAGE_SIDE_PX:
        raise CalibrationError(f"the image is {gray.shape[1]}x{gray.shape[0]} px, too small to show a rig (at least "
                               f"{MIN_IMAGE_SIDE_PX} px a side); give the camera's own frames (640x480)")
    patterns = {(b.cols - 1, b.rows - 1) for b in rig.boards}
    if len(patterns) != 1:
        raise CalibrationError("rigs whose boards differ in pattern are not supported yet; use one board design")
    pattern = patterns.pop()
    problem = None
    free: list[np.ndarray] = []
    corners_3d = np.vstack([b.inner_corners()[0] for b in rig.boards])
    best = None  # (found, missing in view, camera, hypothesis)
    for attempt, (detector, sx, sy, max_new) in enumerate(FREE_ATTEMPTS):
        new = detect_free(gray, pattern, max_boards=len(rig.boards) + 2, detector=detector, scale=(sx, sy),
                          known=free, max_new=max_new)
        if not new and attempt > 0:
            continue
        free = free + new
        try:
            candidates = candidate_namings(free, rig, all_anchors=attempt == len(FREE_ATTEMPTS) - 1)
        except CalibrationError as exc:
            problem = exc
            continue
        scored = []
        for hyp in candidates:
            found, camera, rms, _ = _measure(gray, hyp.camera, rig, distortion, passes=1)
            # boards the camera model puts well inside the image but that are not there count against it
            in_view = [k for k, b in enumerate(rig.boards)
                       if _inside_image(camera.project(b.inner_corners()[0]), gray.shape, margin=10.0)]
            missing = sum(1 for k in in_view if k not in found)
            scored.append((len(found), missing, rms, hyp, camera))
        scored.sort(key=lambda s: (-s[0], s[1], s[2]))
        n_best, miss_best, rms_best, hyp, camera = scored[0]
        if n_best < 3:
            problem = CalibrationError(
                f"only {n_best} board(s) of the rig could be measured; the camera must see boards at several "
                "heights on both faces of the rig")
            continue
        view = camera.project(corners_3d)
        rival = next((s for s in scored[1:] if s[0] == n_best and s[1] == miss_best and
                      s[2] < 1.5 * rms_best + 0.2 and
                      np.max(np.abs(s[4].project(corners_3d) - view)) > 2.0), None)  # a different solution
        if rival is not None:
            problem = CalibrationError(
                "the boards in view can be matched to the rig in more than one way; make sure boards at several "
                "heights on both faces are visible to this camera")
            continue
        if best is None or (n_best, -miss_best) > (best[0], -best[1]):
            best = (n_best, miss_best, camera, hyp)
        if miss_best == 0:
            break
    if best is not None:
        n_best, miss_best, camera, hyp = best
        found, camera, rms, fit = _measure(gray, camera, rig, distortion, passes=passes)
        if len(found) >= 3 and fit is not None:
            pts3d, pts2d, ids = [], [], []
            for k in sorted(found):
                p3, names = rig.boards[k].inner_corners()
                pts3d.append(p3)
                pts2d.append(found[k])
                ids.extend(names)
            notes = [f"{len(free)} board(s) found directly, {len(hyp.names)} matched to the rig, "
                     f"{len(found)} measured"]
            return RigDetection(points_2d=np.vstack(pts2d), points_3d=np.vstack(pts3d), ids=ids,
                                boards_found=[rig.boards[k].id for k in sorted(found)],
                                boards_missing=[b.id for k, b in enumerate(rig.boards) if k not in found],
                                fit=fit, free_detections=len(free), notes=notes)
    raise problem or CalibrationError("the rig could not be measured in this view")


def _inside_image(points: np.ndarray, shape, margin: float = 3.0) -> bool:
    h, w = shape[:2]
    return bool(np.all(np.isfinite(points)) and np.all(points[:, 0] > margin) and np.all(points[:, 1] > margin)
                and np.all(points[:, 0] < w - 1 - margin) and np.all(points[:, 1] < h - 1 - margin))
