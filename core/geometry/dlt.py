"""The 11-parameter DLT camera ("general linear camera", paper eq. 1-4), triangulation (eq. 5 as corrected
in READING-NOTES) and the leave-one-out accuracy check of section II.D.

Conventions: world points in millimetres (any consistent unit works; reports say mm), image points in pixels
with the origin at the centre of the top-left pixel, x right, y down.

    u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

Optional radial distortion (k1, k2) acts about the principal point on radii normalised by the focal length
(as OpenCV's k1, k2): observed = p + (ideal - p) * (1 + k1 r^2 + k2 r^4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import CalibrationError

MIN_POINTS = 6
DEFAULT_MAX_RMS_PX = 25.0


@dataclass(frozen=True)
class Decomposition:
    """C = K R [I | -D] (eq. 1-2). K: (3, 3) with K[2, 2] = 1 (pixels); R: (3, 3) rotation world->camera;
    center: (3,) camera centre D in world units (mm)."""

    K: np.ndarray
    R: np.ndarray
    center: np.ndarray

    @property
    def focal_px(self) -> tuple[float, float]:
        return float(self.K[0, 0]), float(self.K[1, 1])


@dataclass(frozen=True)
class DltCamera:
    """One calibrated camera.

    dlt: (11,) float, the coefficients L1..L11 (L12 = 1).
    image_size: (width, height) in pixels, or None when unknown.
    k1, k2: radial distortion (0 = the paper's pure DLT).
    """

    dlt: np.ndarray
    image_size: tuple[int, int] | None = None
    k1: float = 0.0
    k2: float = 0.0

    def __post_init__(self) -> None:
        dlt = np.asarray(self.dlt, dtype=float).reshape(-1)
        if dlt.shape != (11,):
            raise CalibrationError(f"a DLT camera needs 11 coefficients, got {dlt.size}")
        if not np.all(np.isfinite(dlt)):
            raise CalibrationError("the DLT coefficients hold NaN or infinity; recalibrate the camera")
        object.__setattr__(self, "dlt", dlt)

    @property
    def has_distortion(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    @property
    def matrix(self) -> np.ndarray:
        """(3, 4) projection matrix with P[2, 3] = 1."""
        return np.append(self.dlt, 1.0).reshape(3, 4)

    def decompose(self) -> Decomposition:
        return decompose_projection(self.matrix)

    def project_ideal(self, points_3d: np.ndarray) -> np.ndarray:
        """points_3d: (N, 3) world -> (N, 2) undistorted pixels (NaN rows stay NaN)."""
        return _project_dlt(self.dlt, points_3d)

    def project(self, points_3d: np.ndarray) -> np.ndarray:
        """points_3d: (N, 3) world -> (N, 2) observed (distorted) pixels."""
        ideal = self.project_ideal(points_3d)
        if not self.has_distortion:
            return ideal
        return _distort(ideal, self.dlt, self.k1, self.k2)

    def undistort(self, points_2d: np.ndarray) -> np.ndarray:
        """points_2d: (N, 2) observed pixels -> (N, 2) ideal pixels that the linear DLT maps to."""
        points_2d = np.asarray(points_2d, dtype=float)
        if not self.has_distortion:
            return points_2d
        return _undistort(points_2d, self.dlt, self.k1, self.k2)


def _project_dlt(dlt: np.ndarray, points_3d: np.ndarray) -> np.ndarray:
    X = np.asarray(points_3d, dtype=float).reshape(-1, 3)
    w = X @ dlt[8:11] + 1.0
    u = (X @ dlt[0:3] + dlt[3]) / w
    v = (X @ dlt[4:7] + dlt[7]) / w
    return np.column_stack([u, v])


def _principal_points_and_focals(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal points and focal lengths straight from the coefficients (no RQ). L: (M, 11). Returns (M, 2),
    (M, 2) px."""
    a1, a2, a3 = L[:, 0:3], L[:, 4:7], L[:, 8:11]
    n2 = np.sum(a3 * a3, axis=1)
    px = np.sum(a1 * a3, axis=1) / n2
    py = np.sum(a2 * a3, axis=1) / n2
    fx = np.sqrt(np.maximum(np.sum(a1 * a1, axis=1) / n2 - px * px, 1e-12))
    fy = np.sqrt(np.maximum(np.sum(a2 * a2, axis=1) / n2 - py * py, 1e-12))
    return np.stack([px, py], axis=1), np.stack([fx, fy], axis=1)


def _distort(ideal: np.ndarray, dlt: np.ndarray, k1: float, k2: float) -> np.ndarray:
    return _distort_each(ideal[None], np.asarray(dlt, float)[None], np.array([[k1, k2]]))[0]


def _distort_each(ideal: np.ndarray, L: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Radial distortion about each camera's principal point. ideal: (M, N, 2) px; L: (M, 11); k: (M, 2)
    [k1, k2]. Returns (M, N, 2) observed px."""
    pp, f = _principal_points_and_focals(L)
    offset = ideal - pp[:, None]
    d = offset / f[:, None]
    r2 = np.sum(d * d, axis=-1, keepdims=True)
    return pp[:, None] + offset * (1.0 + k[:, None, 0:1] * r2 + k[:, None, 1:2] * r2 * r2)


def _undistort(observed: np.ndarray, dlt: np.ndarray, k1: float, k2: float, iterations: int = 20) -> np.ndarray:
    return _undistort_each(observed[None], np.asarray(dlt, float)[None], np.array([[k1, k2]]), iterations)[0]


def _undistort_each(observed: np.ndarray, L: np.ndarray, k: np.ndarray, iterations: int = 20) -> np.ndarray:
    """The inverse of _distort_each by fixed-point iteration. observed: (M, N, 2) px; L: (M, 11); k: (M, 2)."""
    pp, f = _principal_points_and_focals(L)
    offset = observed - pp[:, None]
    ideal = offset.copy()
    for _ in range(iterations):
        d = ideal / f[:, None]
        r2 = np.sum(d * d, axis=-1, keepdims=True)
        ideal = offset / (1.0 + k[:, None, 0:1] * r2 + k[:, None, 1:2] * r2 * r2)
    return ideal + pp[:, None]


def _rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M (3, 3) = K R with K upper triangular and R orthogonal (scipy.linalg.rq's factors, up to the signs
    decompose_projection fixes), by numpy's QR of the row-reversed transpose: a camera process that only
    projects never imports scipy (half a second of its start)."""
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    return flip @ r.T @ flip, flip @ q.T


def decompose_projection(P: np.ndarray) -> Decomposition:
    """RQ-decompose a (3, 4) projection matrix into K (positive diagonal, K[2,2] = 1), a proper rotation R
    and the camera centre D (eq. 1)."""
    P = np.asarray(P, dtype=float)
    M = P[:, :3]
    if np.linalg.det(M) < 0:
        P = -P
        M = P[:, :3]
    K, R = _rq(M)
    signs = np.diag(np.sign(np.diag(K)))
    K = K @ signs
    R = signs @ R
    center = -np.linalg.solve(M, P[:, 3])
    return Decomposition(K=K / K[2, 2], R=R, center=center)


IMAGE_SPOT_RATIO = 1e-4  # image points spread less than this part of their distance from the origin: one spot
IMAGE_LINE_RATIO = 5e-3  # the narrow direction's spread under this part of the wide one's: one line


def validate_correspondences(points_3d: np.ndarray, points_2d: np.ndarray, ids: list | None = None) -> None:
    """Refuse what cannot give a camera: shapes, NaN, too few, duplicated, coplanar or collinear points."""
    if points_3d.ndim != 2 or points_3d.shape[1] != 3:
        raise CalibrationError(f"3D points must be an (N, 3) array, got shape {points_3d.shape}")
    if points_2d.shape != (points_3d.shape[0], 2):
        raise CalibrationError(
            f"need one 2D point per 3D point: {points_3d.shape[0]} 3D points but 2D shape {points_2d.shape}")
    bad = ~(np.all(np.isfinite(points_3d), axis=1) & np.all(np.isfinite(points_2d), axis=1))
    if bad.any():
        names = _names(np.flatnonzero(bad), ids)
        raise CalibrationError(f"points {names} hold NaN or infinity; remove them or fix the file")
    n = points_3d.shape[0]
    if n < MIN_POINTS:
        raise CalibrationError(
            f"only {n} calibration points; the 11-parameter DLT needs at least {MIN_POINTS} non-coplanar "
            "points (the rig gives over 100): add points")
    rounded = np.round(points_3d, 9)
    _, inverse, counts = np.unique(rounded, axis=0, return_inverse=True, return_counts=True)
    dup_rows = np.flatnonzero(counts[inverse.reshape(-1)] > 1)
    if dup_rows.size:
        raise CalibrationError(
            f"points {_names(dup_rows, ids)} share a 3D position; each calibration point must be a distinct "
            "corner: remove the duplicates")
    centered = points_3d - points_3d.mean(axis=0)
    s = np.linalg.svd(centered, compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < 1e-3:
        raise CalibrationError(
            "the calibration points are collinear; the DLT needs points spread in 3D (use the whole rig)")
    if s[2] / s[0] < 1e-2:
        raise CalibrationError(
            "the calibration points are (nearly) coplanar; the 11-parameter DLT needs points off one plane: "
            "use boards on both faces of the rig, or at least two planes")
    # against the points' own scale, never a pixel figure: image coordinates may be normalised (x, y of order 1)
    spread = np.linalg.svd(points_2d - points_2d.mean(axis=0), compute_uv=False) / np.sqrt(n)
    scale = float(np.sqrt(np.mean(np.sum(points_2d ** 2, axis=1))))
    spot = spread[0] <= IMAGE_SPOT_RATIO * scale
    if spot or spread[1] < IMAGE_LINE_RATIO * spread[0]:
        raise CalibrationError(
            f"the image points lie {'on one spot' if spot else 'on one line'} (spread {spread[0]:.3g} x "
            f"{spread[1]:.3g} around {scale:.3g} in image units): they cannot be views of points spread in 3D; "
            "check the x and y columns")


def _names(rows, ids) -> str:
    rows = list(rows)
    labels = [str(ids[i]) if ids is not None else str(i) for i in rows[:8]]
    more = f" and {len(rows) - 8} more" if len(rows) > 8 else ""
    return ", ".join(labels) + more


def linear_projection(points_3d: np.ndarray, points_2d: np.ndarray) -> np.ndarray:
    """Normalised linear DLT (Hartley & Zisserman) for one or B problems at once (the rig's board naming tries
    many). points_3d: (N, 3) shared by every problem, or (B, N, 3); points_2d: (N, 2) or (B, N, 2) px.
    Returns the (3, 4) or (B, 3, 4) projection matrices, at any scale."""
    X = np.asarray(points_3d, float)
    x = np.asarray(points_2d, float)
    single = x.ndim == 2 and X.ndim == 2
    x = x[None] if x.ndim == 2 else x
    X = X[None] if X.ndim == 2 else X
    B = max(x.shape[0], X.shape[0])
    x = np.broadcast_to(x, (B,) + x.shape[1:])
    X = np.broadcast_to(X, (B,) + X.shape[1:])
    n = X.shape[1]
    c3 = X.mean(axis=1, keepdims=True)
    s3 = np.sqrt(3.0) / np.mean(np.linalg.norm(X - c3, axis=2), axis=1)  # (B,)
    Xn = np.concatenate([(X - c3) * s3[:, None, None], np.ones((B, n, 1))], axis=2)  # (B, N, 4)
    c2 = x.mean(axis=1, keepdims=True)
    s2 = np.sqrt(2.0) / np.mean(np.linalg.norm(x - c2, axis=2), axis=1)  # (B,)
    xn = (x - c2) * s2[:, None, None]
    # The null vector from the 12x12 normal matrix A^T A: on normalised coordinates as exact as the SVD of A,
    # and twice as fast for the thousands of small problems the board naming solves. A's rows are
    # [X, 0, -u X] and [0, X, -v X], so A^T A is made of four 4x4 moment sums, without forming A.
    Xt = Xn.transpose(0, 2, 1)
    u, v = xn[:, :, 0:1], xn[:, :, 1:2]
    S = np.matmul(Xt, Xn)
    Su = np.matmul(Xt, u * Xn)
    Sv = np.matmul(Xt, v * Xn)
    normal = np.zeros((B, 12, 12))
    normal[:, 0:4, 0:4] = normal[:, 4:8, 4:8] = S
    normal[:, 0:4, 8:12] = normal[:, 8:12, 0:4] = -Su
    normal[:, 4:8, 8:12] = normal[:, 8:12, 4:8] = -Sv
    normal[:, 8:12, 8:12] = np.matmul(Xt, (u * u + v * v) * Xn)
    _, vecs = np.linalg.eigh(normal)
    Pn = vecs[:, :, 0].reshape(B, 3, 4)
    T3 = np.zeros((B, 4, 4))
    T3[:, [0, 1, 2], [0, 1, 2]] = s3[:, None]
    T3[:, :3, 3] = -s3[:, None] * c3[:, 0, :]
    T3[:, 3, 3] = 1.0
    T2inv = np.zeros((B, 3, 3))
    T2inv[:, 0, 0] = T2inv[:, 1, 1] = 1.0 / s2
    T2inv[:, :2, 2] = c2[:, 0, :]
    T2inv[:, 2, 2] = 1.0
    P = T2inv @ Pn @ T3
    return P[0] if single else P


def linear_dlt(points_3d: np.ndarray, points_2d: np.ndarray) -> np.ndarray:
    """Normalised linear DLT: returns the 11 coefficients (L12 = 1)."""
    P = linear_projection(points_3d, points_2d)
    if abs(P[2, 3]) < 1e-12 * np.abs(P).max():
        raise CalibrationError(
            "the world origin lies on the camera's principal plane, so the 11-parameter form (L12 = 1) does "
            "not exist; move the world origin into the calibrated volume")
    return (P / P[2, 3]).reshape(-1)[:11]


def _residuals_no_distortion(dlt: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    return (_project_dlt(dlt, X) - x).reshape(-1)


def _jacobian_no_distortion(dlt: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    uv, w = _project_each(dlt[None], np.asarray(X, float)[None])
    return _reprojection_jacobians(X, uv, w)[0]


def _reprojection_jacobians(X: np.ndarray, uv: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(M, 2N, 11) Jacobians of the reprojection (u, v interleaved) of X (N, 3) by M cameras with respect to
    their 11 coefficients, given their projections uv (M, N, 2) and homogeneous depths w (M, N)."""
    M, N = w.shape
    Xh = np.concatenate([np.broadcast_to(X, (M, N, 3)), np.ones((M, N, 1))], axis=2)
    J = np.zeros((M, N, 2, 11))
    J[:, :, 0, 0:4] = Xh / w[..., None]
    J[:, :, 1, 4:8] = Xh / w[..., None]
    J[:, :, 0, 8:11] = -uv[..., [0]] * Xh[..., :3] / w[..., None]
    J[:, :, 1, 8:11] = -uv[..., [1]] * Xh[..., :3] / w[..., None]
    return J.reshape(M, 2 * N, 11)


def _residuals_distortion(params: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    dlt, k1, k2 = params[:11], params[11], params[12]
    return (_distort(_project_dlt(dlt, X), dlt, k1, k2) - x).reshape(-1)


@dataclass(frozen=True)
class DltFit:
    """A fitted camera and how well it fits. residuals_px: (N, 2) observed - reprojected, pixels."""

    camera: DltCamera
    rms_px: float
    residuals_px: np.ndarray = field(repr=False)


def fit_dlt(points_3d, points_2d, *, distortion: bool = False, image_size: tuple[int, int] | None = None,
            refine: bool = True, max_rms_px: float = DEFAULT_MAX_RMS_PX, ids: list | None = None,
            initial: DltCamera | None = None) -> DltFit:
    """Fit one camera from >= 6 non-coplanar correspondences.

    points_3d: (N, 3) float, world (mm); points_2d: (N, 2) float, observed pixels.
    Normalised linear DLT, then Levenberg-Marquardt on the reprojection error (jointly with k1, k2 when
    `distortion`). Raises CalibrationError when the data cannot give a trustworthy camera.
    """
    X = np.asarray(points_3d, dtype=float)
    x = np.asarray(points_2d, dtype=float)
    validate_correspondences(X, x, ids)
    if initial is not None:
        dlt0 = initial.dlt
    else:
        dlt0 = linear_dlt(X, x)
    dlt = dlt0
    k1 = k2 = 0.0
    if distortion and len(X) < 8:
        raise CalibrationError("fitting lens distortion needs at least 8 points; add points or fit without "
                               "distortion")
    if refine and len(X) > MIN_POINTS:
        import scipy.optimize  # here, not at the top: the camera and rendering processes never fit

        if distortion and initial is not None and initial.has_distortion:
            start = np.concatenate([dlt0, [initial.k1, initial.k2]])
        else:
            res = scipy.optimize.least_squares(_residuals_no_distortion, dlt0, jac=_jacobian_no_distortion,
                                               args=(X, x), method="lm", x_scale="jac")
            dlt = res.x
            start = np.concatenate([dlt, [0.0, 0.0]])
        if distortion:
            res = scipy.optimize.least_squares(_residuals_distortion, start, args=(X, x), method="lm",
                                               x_scale="jac")
            dlt, k1, k2 = res.x[:11], float(res.x[11]), float(res.x[12])
    elif distortion:
        raise CalibrationError("fitting lens distortion needs the non-linear refinement (refine=True)")
    camera = DltCamera(dlt=dlt, image_size=image_size, k1=k1, k2=k2)
    w = X @ dlt[8:11] + 1.0
    if not (np.all(w > 0) or np.all(w < 0)):
        raise CalibrationError(
            "the fitted camera puts some calibration points behind it; the 3D and 2D points do not match "
            "(check point ids, units and the image origin)")
    residuals = x - camera.project(X)
    rms = float(np.sqrt(np.mean(np.sum(residuals ** 2, axis=1))))
    if not np.isfinite(rms) or rms > max_rms_px:
        worst = int(np.argmax(np.linalg.norm(residuals, axis=1)))
        raise CalibrationError(
            f"the camera fit is absurd: RMS reprojection error {rms:.1f} px (limit {max_rms_px:g} px; worst "
            f"point {_names([worst], ids)}); the 3D and 2D points probably do not match: check point ids, "
            "units and the image origin")
    return DltFit(camera=camera, rms_px=rms, residuals_px=residuals)


# --- triangulation -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Triangulation:
    """points_3d: (N, 3) world (mm), NaN where fewer than 2 cameras saw the point.
    residuals_px: (N, C) reprojection distance per camera in pixels, NaN where not seen.
    n_cameras: (N,) int, cameras used per point."""

    points_3d: np.ndarray
    residuals_px: np.ndarray
    n_cameras: np.ndarray


def triangulate(cameras: list[DltCamera], points_2d, *, refine: bool = True, iterations: int = 5) -> Triangulation:
    """Triangulate N points seen by C >= 2 cameras.

    points_2d: (C, N, 2) float, observed pixels, NaN = not detected in that camera.
    Linear least squares of eq. 5 (corrected), per camera and coordinate
    (c1 - x c9) X + (c2 - x c10) Y + (c3 - x c11) Z = x - c4, on undistorted points; then Gauss-Newton on
    the reprojection error through each camera's full model when `refine`.
    """
    obs = np.asarray(points_2d, dtype=float)
    if obs.ndim == 2:
        obs = obs[:, None, :]
    C, N = obs.shape[0], obs.shape[1]
    if C != len(cameras):
        raise CalibrationError(f"{len(cameras)} cameras but observations for {C}")
    seen = np.all(np.isfinite(obs), axis=2)  # (C, N)
    n_cams = seen.sum(axis=0)
    ok = n_cams >= 2
    X = np.full((N, 3), np.nan)
    if ok.any():
        M = int(ok.sum())
        L = np.broadcast_to(np.stack([cam.dlt for cam in cameras]), (M, C, 11))
        k = np.broadcast_to(np.array([[cam.k1, cam.k2] for cam in cameras]), (M, C, 2))
        X[ok] = _triangulate_many(L, k, np.where(seen[..., None], obs, 0.0)[:, ok].transpose(1, 0, 2),
                                  seen[:, ok].T, iterations if refine else 0)
    residuals = np.full((C, N), np.nan)
    for c, cam in enumerate(cameras):
        proj = cam.project(np.where(ok[:, None], X, 0.0))
        r = np.linalg.norm(proj - obs[c], axis=1)
        residuals[c] = np.where(seen[c] & ok, r, np.nan)
    return Triangulation(points_3d=X, residuals_px=residuals.T, n_cameras=n_cams)


def _triangulate_many(L: np.ndarray, k: np.ndarray, obs: np.ndarray, seen: np.ndarray,
                      iterations: int) -> np.ndarray:
    """The one triangulation: M points, each seen through its own C cameras (rows may share cameras).

    L: (M, C, 11) DLT coefficients; k: (M, C, 2) [k1, k2]; obs: (M, C, 2) observed px (any finite value where
    not seen); seen: (M, C) bool, at least 2 per point. The linear least squares of eq. 5 on undistorted
    points, (c1 - x c9) X + (c2 - x c10) Y + (c3 - x c11) Z = x - c4 per camera and coordinate, then
    `iterations` of Gauss-Newton on the reprojection error through each camera's full model (analytic
    Jacobian, the distortion's included). Returns (M, 3) world points (mm)."""
    M, C = seen.shape
    mask = seen[..., None].astype(float)  # (M, C, 1)
    distorted = bool(np.any(k))
    if distorted:
        pp, f = (a.reshape(M, C, 2) for a in _principal_points_and_focals(L.reshape(M * C, 11)))
        ideal = _undistort_each(obs.reshape(M * C, 1, 2), L.reshape(M * C, 11), k.reshape(M * C, 2))
        ideal = ideal.reshape(M, C, 2)
    else:
        ideal = obs
    xs, ys = ideal[..., 0], ideal[..., 1]
    A = np.concatenate([L[..., 0:3] - xs[..., None] * L[..., 8:11],
                        L[..., 4:7] - ys[..., None] * L[..., 8:11]], axis=1) * np.tile(mask, (1, 2, 1))
    rhs = np.concatenate([xs - L[..., 3], ys - L[..., 7]], axis=1) * np.tile(mask[..., 0], (1, 2))  # (M, 2C)
    X = np.linalg.solve(np.einsum("mri,mrj->mij", A, A), np.einsum("mri,mr->mi", A, rhs)[..., None])[..., 0]
    for _ in range(iterations):
        w = np.einsum("mk,mck->mc", X, L[..., 8:11]) + 1.0
        uv = np.stack([np.einsum("mk,mck->mc", X, L[..., 0:3]) + L[..., 3],
                       np.einsum("mk,mck->mc", X, L[..., 4:7]) + L[..., 7]], axis=-1) / w[..., None]
        J = np.stack([L[..., 0:3] - uv[..., 0:1] * L[..., 8:11],
                      L[..., 4:7] - uv[..., 1:2] * L[..., 8:11]], axis=2) / w[..., None, None]  # (M, C, 2, 3)
        if distorted:
            offset = uv - pp
            r2 = np.sum(offset * offset / (f * f), axis=-1, keepdims=True)
            scale = 1.0 + k[..., 0:1] * r2 + k[..., 1:2] * r2 * r2
            slope = k[..., 0:1] + 2.0 * k[..., 1:2] * r2  # d scale / d r2
            by_ideal = (scale[..., None] * np.eye(2)
                        + (offset * slope)[..., :, None] * (2.0 * offset / (f * f))[..., None, :])
            J = np.einsum("mcab,mcbi->mcai", by_ideal, J)
            r = pp + offset * scale - obs
        else:
            r = uv - obs
        J = (J * mask[..., None]).reshape(M, 2 * C, 3)
        r = (r * mask).reshape(M, 2 * C)
        delta = np.linalg.solve(np.einsum("mri,mrj->mij", J, J) + np.eye(3) * 1e-12,
                                np.einsum("mri,mr->mi", J, r)[..., None])[..., 0]
        X = X - delta
        if np.max(np.abs(delta)) < 1e-9 * max(1.0, float(np.max(np.abs(X)))):
            break
    return X


# --- leave-one-out (section II.D) -----------------------------------------------------------------------


@dataclass(frozen=True)
class LooReport:
    """Leave-one-out 3D error (II.D). errors_mm: (n,) per point, in world units; point_ids: the ids."""

    errors_mm: np.ndarray
    point_ids: list

    @property
    def n(self) -> int:
        return int(self.errors_mm.size)

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors_mm))

    @property
    def sd(self) -> float:
        return float(np.std(self.errors_mm, ddof=1)) if self.n > 1 else 0.0

    @property
    def max(self) -> float:
        return float(np.max(self.errors_mm))

    def worst(self, count: int = 5) -> list[tuple[object, float]]:
        order = np.argsort(self.errors_mm)[::-1][:count]
        return [(self.point_ids[i], float(self.errors_mm[i])) for i in order]

    def as_dict(self) -> dict:
        return {"mean": self.mean, "sd": self.sd, "max": self.max, "n": self.n,
                "per_point": [{"point": pid, "error": float(e)} for pid, e in zip(self.point_ids,
                                                                                   self.errors_mm)]}


def leave_one_out(points_3d_per_camera: list[np.ndarray], points_2d_per_camera: list[np.ndarray],
                  ids_per_camera: list[list], *, distortion: bool = False) -> LooReport:
    """For every point seen by all cameras: refit each camera without it, triangulate it, 3D error.

    points_3d_per_camera[c]: (N_c, 3), points_2d_per_camera[c]: (N_c, 2), ids_per_camera[c]: N_c ids.
    """
    C = len(points_3d_per_camera)
    if C < 2:
        raise CalibrationError("leave-one-out needs at least 2 cameras")
    index = [{pid: i for i, pid in enumerate(ids)} for ids in ids_per_camera]
    common = [pid for pid in ids_per_camera[0] if all(pid in idx for idx in index[1:])]
    if len(common) < MIN_POINTS + 1:
        raise CalibrationError(
            f"only {len(common)} points are seen by all cameras; leave-one-out needs at least "
            f"{MIN_POINTS + 1}: make sure both cameras see the rig")
    full = [fit_dlt(points_3d_per_camera[c], points_2d_per_camera[c], distortion=distortion,
                    ids=ids_per_camera[c]).camera for c in range(C)]
    rows = [np.array([index[c][pid] for pid in common]) for c in range(C)]
    truth = points_3d_per_camera[0][rows[0]]
    if not distortion:  # every refit at once: the same least-squares optimum, without a solver call per point
        L = np.stack([_refits_without_each(points_3d_per_camera[c], points_2d_per_camera[c], full[c].dlt, rows[c])
                      for c in range(C)], axis=1)  # (M, C, 11)
        obs = np.stack([points_2d_per_camera[c][rows[c]] for c in range(C)], axis=1)  # (M, C, 2)
        errors = np.linalg.norm(_triangulate_each(L, obs) - truth, axis=1)
        return LooReport(errors_mm=errors, point_ids=common)
    params = np.stack([_distorted_refits_without_each(points_3d_per_camera[c], points_2d_per_camera[c],
                                                      np.concatenate([full[c].dlt, [full[c].k1, full[c].k2]]),
                                                      rows[c]) for c in range(C)], axis=1)  # (M, C, 13)
    obs = np.stack([points_2d_per_camera[c][rows[c]] for c in range(C)], axis=1)
    errors = np.linalg.norm(_triangulate_each_distorted(params, obs) - truth, axis=1)
    return LooReport(errors_mm=errors, point_ids=common)


def _distorted_jacobians(X: np.ndarray, p: np.ndarray, x: np.ndarray,
                         keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (M, 2N) and their Jacobians (M, 2N, 13) for M distorted cameras p (M, 13) [DLT, k1, k2]
    reprojecting X (N, 3) onto x (N, 2), rows masked by keep (M, N). The distortion acts about the principal
    point with the focal lengths, both functions of the coefficients: the chain rule runs through them
    (their own small derivatives by central differences, per camera)."""
    M, N = keep.shape
    L, k = p[:, :11], p[:, 11:13]
    uv, w = _project_each(L, np.broadcast_to(X, (M, N, 3)))
    d_ideal = _reprojection_jacobians(X, uv, w).reshape(M, N, 2, 11)
    pp, f = _principal_points_and_focals(L)
    o = uv - pp[:, None]
    f2 = (f * f)[:, None]
    r2 = np.sum(o * o / f2, axis=-1, keepdims=True)  # (M, N, 1)
    scale = 1.0 + k[:, None, 0:1] * r2 + k[:, None, 1:2] * r2 * r2
    slope = k[:, None, 0:1] + 2.0 * k[:, None, 1:2] * r2  # d scale / d r2
    eye = np.eye(2)
    by_ideal = scale[..., None] * eye + (o * slope)[..., :, None] * (2.0 * o / f2)[..., None, :]  # (M, N, 2, 2)
    by_focal = (o * slope)[..., :, None] * (-2.0 * o * o / (f2 * f[:, None]))[..., None, :]
    h = 1e-7 * np.maximum(np.abs(L), 1e-9)
    dpp, df = np.empty((M, 2, 11)), np.empty((M, 2, 11))
    for j in range(11):
        step = np.zeros_like(L)
        step[:, j] = h[:, j]
        (pp_hi, f_hi), (pp_lo, f_lo) = _principal_points_and_focals(L + step), _principal_points_and_focals(L - step)
        dpp[:, :, j] = (pp_hi - pp_lo) / (2.0 * h[:, j:j + 1])
        df[:, :, j] = (f_hi - f_lo) / (2.0 * h[:, j:j + 1])
    J = np.empty((M, N, 2, 13))
    by_centre = eye - by_ideal
    dpp, df = dpp[:, None], df[:, None]
    # the 2x2 by 2x11 products written out: numpy's matmul is slow on many tiny stacked matrices
    J[..., :11] = (by_ideal[..., 0:1] * d_ideal[..., 0:1, :] + by_ideal[..., 1:2] * d_ideal[..., 1:2, :]
                   + by_centre[..., 0:1] * dpp[..., 0:1, :] + by_centre[..., 1:2] * dpp[..., 1:2, :]
                   + by_focal[..., 0:1] * df[..., 0:1, :] + by_focal[..., 1:2] * df[..., 1:2, :])
    J[..., 11] = o * r2
    J[..., 12] = o * r2 * r2
    mask = keep[..., None]
    r = ((pp[:, None] + o * scale - x) * mask).reshape(M, 2 * N)
    return r, (J * mask[..., None]).reshape(M, 2 * N, 13)


def _distorted_refits_without_each(X: np.ndarray, x: np.ndarray, params_full: np.ndarray, leave: np.ndarray,
                                   iterations: int = 10) -> np.ndarray:
    """(M, 13) [DLT, k1, k2] refitted without point leave[m], for each m: the distortion model's counterpart
    of _refits_without_each (Gauss-Newton from the full fit, every refit at once)."""
    chunk = max(1, 2_000_000 // (26 * len(X)))
    if len(leave) > chunk:
        return np.vstack([_distorted_refits_without_each(X, x, params_full, leave[i:i + chunk], iterations)
                          for i in range(0, len(leave), chunk)])
    keep = np.ones((len(leave), len(X)))
    keep[np.arange(len(leave)), leave] = 0.0
    return _distorted_gauss_newton(X, x, np.tile(params_full, (len(leave), 1)), keep, iterations)


def _distorted_gauss_newton(X: np.ndarray, x: np.ndarray, p: np.ndarray, keep: np.ndarray,
                            iterations: int) -> np.ndarray:
    """M fits at once of [DLT, k1, k2] (M, 13) from p to the points keep (M, N) selects."""
    for _ in range(iterations):
        r, J = _distorted_jacobians(X, p, x, keep)
        scale = np.linalg.norm(J, axis=1)  # (M, 13): unit columns, as the coefficients differ by 1e6 in size
        scale[~(scale > 0)] = 1.0
        Js = J / scale[:, None, :]
        delta = np.linalg.solve(np.matmul(Js.transpose(0, 2, 1), Js),
                                np.matmul(Js.transpose(0, 2, 1), r[..., None]))[..., 0] / scale
        p = p - delta
        # the DLT and k2 trade off along a direction the fit hardly sees, where Gauss-Newton creeps: stop once
        # the step moves no reprojection by 1e-5 px (a triangulated point then moves by about 1e-5 mm)
        if np.max(np.abs(np.matmul(J, delta[..., None]))) < 1e-5:
            break
    return p


def _triangulate_each_distorted(params: np.ndarray, obs: np.ndarray, iterations: int = 5) -> np.ndarray:
    """(M, 3) one point per set of cameras, as triangulate does it. params: (M, C, 13) [DLT, k1, k2];
    obs: (M, C, 2) observed px."""
    return _triangulate_many(params[..., :11], params[..., 11:13], obs, np.ones(obs.shape[:2], bool), iterations)


def _project_each(L: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projections through many cameras at once, no distortion. L: (M, 11); X: (M, N, 3) or (M, 3).
    Returns (uv (..., 2) px, w (...,) the homogeneous depth)."""
    Xm = X if X.ndim == 3 else X[:, None, :]
    w = np.einsum("mnk,mk->mn", Xm, L[:, 8:11]) + 1.0
    u = (np.einsum("mnk,mk->mn", Xm, L[:, 0:3]) + L[:, None, 3]) / w
    v = (np.einsum("mnk,mk->mn", Xm, L[:, 4:7]) + L[:, None, 7]) / w
    uv = np.stack([u, v], axis=-1)
    return (uv, w) if X.ndim == 3 else (uv[:, 0], w[:, 0])


def _refits_without_each(X: np.ndarray, x: np.ndarray, dlt_full: np.ndarray, leave: np.ndarray,
                         iterations: int = 8) -> np.ndarray:
    """(M, 11) DLT coefficients refitted (reprojection least squares) without point leave[m], for each m, by
    Gauss-Newton from the fit to all points: leaving one point out of hundreds moves the optimum so little
    that a few steps reach it to machine precision. X: (N, 3) mm, x: (N, 2) px, leave: (M,) row indices."""
    chunk = max(1, 2_000_000 // (22 * len(X)))  # Jacobians of about 16 MB at a time, whatever the rig's size
    if len(leave) > chunk:
        return np.vstack([_refits_without_each(X, x, dlt_full, leave[i:i + chunk], iterations)
                          for i in range(0, len(leave), chunk)])
    M, N = len(leave), len(X)
    keep = np.ones((M, N))
    keep[np.arange(M), leave] = 0.0
    L = np.tile(dlt_full, (M, 1))
    Xb = np.broadcast_to(X, (M, N, 3))
    dropped = np.repeat(keep, 2, axis=1)[..., None]  # (M, 2N, 1): both rows of the point left out are zero
    for _ in range(iterations):
        uv, w = _project_each(L, Xb)
        r = (uv - x) * keep[..., None]  # (M, N, 2)
        J = _reprojection_jacobians(X, uv, w) * dropped
        JtJ = np.matmul(J.transpose(0, 2, 1), J)
        Jtr = np.matmul(J.transpose(0, 2, 1), r.reshape(M, 2 * N, 1))[..., 0]
        delta = np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
        L = L - delta
        if np.max(np.abs(delta) / (np.abs(L) + 1e-12)) < 1e-12:
            break
    return L


def _triangulate_each(L: np.ndarray, obs: np.ndarray, iterations: int = 8) -> np.ndarray:
    """(M, 3) points, each seen through its own cameras (no distortion). L: (M, C, 11); obs: (M, C, 2) px."""
    return _triangulate_many(L, np.zeros(L.shape[:2] + (2,)), obs, np.ones(obs.shape[:2], bool), iterations)
