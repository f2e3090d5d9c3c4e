"""From triangulated markers to the sway angle: h, the plane of sway, and theta (II.E-II.F).

theta is the angle between the ankle->COG segment and the vertical (world Z, the rig's vertical axis),
signed in the plane of sway, positive forward: the direction the body moves after release, i.e. from the
held (pushed-back) posture towards the final lean. The plane is found from the data (the subject need not
face a camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import EstimationError


@dataclass(frozen=True)
class SwayAngle:
    """theta_rad: (N,) NaN where a marker was missing; h_m: median distance of the COG marker from the ankle
    axis in m (the ankle->COG vector in the plane of sway);
    direction: (2,) unit vector of the sway plane in world XY (positive theta); out_of_plane_rad: (N,)."""

    theta_rad: np.ndarray
    h_m: float
    direction: np.ndarray
    out_of_plane_rad: np.ndarray


def principal_sway_axis(horizontal_mm: np.ndarray, *, min_rms_mm: float = 0.0) -> np.ndarray | None:
    """The plane of sway: the principal axis (2,) of the ankle->COG vector's horizontal part
    horizontal_mm: (N, 2) world XY mm. None when its RMS motion along that axis is below min_rms_mm (the
    body has not swayed enough to show its plane). The sign is arbitrary; `orient_forward` fixes it."""
    h = np.asarray(horizontal_mm, float)
    if len(h) < 2:
        return None
    _, s, vt = np.linalg.svd(h - h.mean(axis=0), full_matrices=False)
    if s[0] / np.sqrt(len(h)) < min_rms_mm:
        return None
    return vt[0]


def orient_forward(axis: np.ndarray, horizontal_mm: np.ndarray, reference_mm: np.ndarray) -> np.ndarray:
    """axis (2,) signed so that positive theta runs from the far extreme of the motion towards the reference
    posture reference_mm (2,): the subject's own stance (the final posture after a release, or the quiet
    stance before a push). The held, pushed-back posture is then negative and the recoil positive."""
    along = np.asarray(horizontal_mm, float) @ axis
    ref = float(np.asarray(reference_mm, float) @ axis)
    lo, hi = float(np.min(along)), float(np.max(along))
    return -axis if abs(hi - ref) > abs(ref - lo) else axis


def angle_in_plane(v_mm: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one definition of theta, used live and by the analysis. v_mm: (N, 3) ankle->COG vectors, world
    mm; direction: (2,) unit vector in world XY (positive theta). Returns (theta_rad (N,), in-plane length
    (N,) mm): theta is the angle from the vertical in the plane of sway. The part of the vector along the ankle
    axis (the ankle marker sits on the lateral malleolus, the COG marker on the midline) does not swing and
    drops out."""
    v = np.atleast_2d(np.asarray(v_mm, float))
    forward = v[:, :2] @ np.asarray(direction, float)
    return np.arctan2(forward, v[:, 2]), np.hypot(forward, v[:, 2])


def sway_angle(ankle_mm: np.ndarray, cog_mm: np.ndarray, *, forward_hint: np.ndarray | None = None) -> SwayAngle:
    """ankle_mm, cog_mm: (N, 3) world mm, NaN rows = not triangulated. Returns the signed sway angle: the plane
    from the record's motion, forward from the held extreme towards the final posture (the mean of the last
    fifth), or along forward_hint (2,) when given."""
    v = np.asarray(cog_mm, float) - np.asarray(ankle_mm, float)
    good = np.all(np.isfinite(v), axis=1)
    if good.sum() < 10:
        raise EstimationError(f"only {int(good.sum())} frames have both markers in 3D; need at least 10 "
                              "(check that both cameras see both markers)")
    length = np.linalg.norm(v[good], axis=1)
    if not 0.3 <= float(np.median(length)) / 1000.0 <= 2.0:
        raise EstimationError(f"the ankle-COG distance is {np.median(length) / 1000:.2f} m, not a standing body "
                              "(0.3-2 m): check the marker identities and the calibration units (mm)")
    horiz = v[good, :2]
    direction = principal_sway_axis(horiz)
    if forward_hint is not None:
        if np.dot(direction, forward_hint) < 0:
            direction = -direction
    else:
        n_tail = max(3, len(horiz) // 5)
        direction = orient_forward(direction, horiz, horiz[-n_tail:].mean(axis=0))
    theta = np.full(len(v), np.nan)
    off = np.full(len(v), np.nan)
    theta[good], in_plane = angle_in_plane(v[good], direction)
    h_m = float(np.median(in_plane)) / 1000.0
    perp = np.array([-direction[1], direction[0]])
    off[good], _ = angle_in_plane(v[good], perp)
    return SwayAngle(theta_rad=theta, h_m=h_m, direction=direction, out_of_plane_rad=off)
