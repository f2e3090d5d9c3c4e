"""Real public data (../shared/realdata): published DLT results."""

import json

import numpy as np
import pytest

from core.geometry.dlt import DltCamera, fit_dlt, triangulate

pytestmark = pytest.mark.realdata


def test_cube_4views_matches_published(realdata):
    folder = realdata / "dlt-cube-4views"
    d = np.loadtxt(folder / "cube_control_points.csv", delimiter=",", skiprows=1)
    ref = json.loads((folder / "reference_results.json").read_text())["source_A_blessed_values"]
    X = d[:, 1:4]
    cams = []
    for v in range(4):
        fit = fit_dlt(X, d[:, 4 + 2 * v:6 + 2 * v])
        assert fit.rms_px <= ref["err_px"][f"view{v + 1}"] + 1e-9
        cams.append(fit.camera)
    obs = np.stack([d[:, 4 + 2 * v:6 + 2 * v] for v in range(4)])
    err = np.linalg.norm(triangulate(cams, obs).points_3d - X, axis=1).mean()
    assert err == pytest.approx(ref["mean_reconstruction_error_cm"], rel=0.05)


def test_dltx_readme_two_cameras(realdata):
    folder = realdata / "dlt-dltx-readme-2cams"
    rows = np.genfromtxt(folder / "control_points_2cams.csv", delimiter=",", skip_header=1)
    X = rows[:, 1:4]
    # 6 points: the linear normalised DLT, as published (the source expects agreement to about 1e-3)
    cams = [fit_dlt(X, rows[:, 4:6], refine=False).camera, fit_dlt(X, rows[:, 6:8], refine=False).camera]
    obs = np.array([[[1810.0, 885.0]], [[1734.0, 952.0]]])
    P = triangulate(cams, obs, refine=False).points_3d[0]
    # 12 equations for 11 unknowns: the answer depends on the normalisation at the 1e-2 level (dltx uses a
    # std scaling, we use Hartley's); 0.01 units of 2550 is 4e-6 relative.
    np.testing.assert_allclose(P, [-1.31704156e-01, 8.71539661e-01, 2.54975288e+03], atol=1e-2)


@pytest.fixture
def merton(realdata):
    base = realdata / "vgg-merton-college-1"
    p3d = np.loadtxt(base / "3D" / "p3d")
    nv = np.genfromtxt(base / "2D" / "nview-corners", dtype=float, missing_values="*",
                       filling_values=-1).astype(int)
    corners = [np.loadtxt(base / "2D" / f"00{v + 1}.corners") for v in range(3)]
    Ps = [np.loadtxt(base / "2D" / f"00{v + 1}.P") for v in range(3)]
    return p3d, nv, corners, Ps


def test_merton_resection_reprojects_like_ground_truth(merton):
    p3d, nv, corners, Ps = merton
    published = [0.185, 0.160, 0.154]
    for v in range(3):
        m = nv[:, v] >= 0
        fit = fit_dlt(p3d[m], corners[v][nv[m, v]])
        assert fit.rms_px <= published[v] + 0.002
        gt = DltCamera(dlt=(Ps[v] / Ps[v][2, 3]).reshape(-1)[:11])
        np.testing.assert_allclose(fit.camera.decompose().center, gt.decompose().center, atol=0.05)


def test_merton_views_2_3_triangulate_like_ground_truth(merton):
    p3d, nv, corners, _ = merton
    cams = []
    obs = np.full((2, len(p3d), 2), np.nan)
    for j, v in enumerate([1, 2]):
        m = nv[:, v] >= 0
        cams.append(fit_dlt(p3d[m], corners[v][nv[m, v]]).camera)
        obs[j, m] = corners[v][nv[m, v]]
    tri = triangulate(cams, obs)
    both = (nv[:, 1] >= 0) & (nv[:, 2] >= 0)
    err = np.linalg.norm(tri.points_3d[both] - p3d[both], axis=1)
    assert both.sum() == 383
    assert err.mean() < 0.0016 * 1.25  # published GT-P triangulation: mean 0.0016
    assert np.isnan(tri.points_3d[~both]).all()
