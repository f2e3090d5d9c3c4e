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


def sway_angle(ankle_mm: np.ndarray, cog_mm: np.ndarray, *, forward_hint: np.ndarray | None = None) -> SwayAngle:
    """ankle_mm, cog_mm: (N, 3) world mm, NaN rows = not triangulated. Returns the signed sway angle."""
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
    centred = horiz - horiz.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    direction = vt[0]
    along = horiz @ direction
    if forward_hint is not None:
        if np.dot(direction, forward_hint) < 0:
            direction = -direction
    else:
        # forward = from the held extreme towards the final posture
        n_tail = max(3, len(along) // 5)
        tail = np.mean(along[-n_tail:])
        lo, hi = np.min(along), np.max(along)
        if abs(hi - tail) > abs(tail - lo):  # the hold was at the high end: forward is towards low values
            direction = -direction
    # h is the COG marker's distance from the ankle axis: the part of the ankle->COG vector along the axis
    # (the ankle marker sits on the lateral malleolus, the COG marker on the midline) does not swing
    in_plane = np.hypot(v[good, :2] @ direction, v[good, 2])
    h_m = float(np.median(in_plane)) / 1000.0
    theta = np.full(len(v), np.nan)
    off = np.full(len(v), np.nan)
    theta[good] = np.arctan2(v[good, :2] @ direction, v[good, 2])
    perp = np.array([-direction[1], direction[0]])
    off[good] = np.arctan2(v[good, :2] @ perp, v[good, 2])
    return SwayAngle(theta_rad=theta, h_m=h_m, direction=direction, out_of_plane_rad=off)
