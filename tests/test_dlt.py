import numpy as np
import pytest

from core.geometry.dlt import DltCamera, decompose_projection, fit_dlt, leave_one_out, linear_dlt, triangulate
from core.errors import CalibrationError
from core.geometry.rig import load_rig
from core.sim.virtual_lab import paper_cameras


@pytest.fixture
def scene(rng):
    cams = paper_cameras()
    X, ids = load_rig().corners()
    return cams, X, ids


def test_linear_dlt_recovers_exact_camera(scene):
    cams, X, _ = scene
    x = cams[0].project(X)
    L = linear_dlt(X, x)
    np.testing.assert_allclose(L, cams[0].P.reshape(-1)[:11], rtol=1e-6, atol=1e-9)


def test_fit_refines_and_decomposes(scene, rng):
    cams, X, ids = scene
    x = cams[0].project(X) + rng.normal(0, 0.1, (len(X), 2))
    fit = fit_dlt(X, x, ids=ids)
    assert 0.12 < fit.rms_px < 0.16  # 0.1 px per coordinate = 0.141 px in 2D
    dec = fit.camera.decompose()
    np.testing.assert_allclose(dec.center, cams[0].center_mm, atol=25.0)
    np.testing.assert_allclose(dec.focal_px, [625.0, 625.0], rtol=0.02)
    assert np.linalg.det(dec.R) == pytest.approx(1.0)


def test_decompose_roundtrip(scene):
    cams, _, _ = scene
    dec = decompose_projection(cams[1].P)
    np.testing.assert_allclose(dec.K, cams[1].K, atol=1e-6)
    np.testing.assert_allclose(dec.R, cams[1].R, atol=1e-9)
    np.testing.assert_allclose(dec.center, cams[1].center_mm, atol=1e-6)


def test_distortion_fit_recovers_k1_and_beats_pure_dlt(rng):
    cams = paper_cameras(k1=-0.25, k2=0.05)
    X, ids = load_rig().corners()
    x = cams[0].project(X) + rng.normal(0, 0.1, (len(X), 2))
    plain = fit_dlt(X, x)
    dist = fit_dlt(X, x, distortion=True)
    assert dist.rms_px < 0.16 < plain.rms_px
    assert dist.camera.k1 == pytest.approx(-0.25, abs=0.06)


@pytest.mark.parametrize("case, match", [
    ("few", "at least 6"), ("coplanar", "coplanar"), ("collinear", "collinear"), ("nan", "NaN"),
    ("duplicate", "share a 3D position"), ("mismatch", "absurd|behind"),
])
def test_refuses_what_cannot_work(scene, case, match, rng):
    cams, X, ids = scene
    x = cams[0].project(X)
    if case == "few":
        X, x = X[:5], x[:5]
    elif case == "coplanar":
        sel = X[:, 1] == 0
        X, x = X[sel], x[sel]
    elif case == "collinear":
        sel = (X[:, 0] == 0) & (X[:, 1] == 0)
        X, x = X[sel], x[sel]
    elif case == "nan":
        x = x.copy()
        x[3, 0] = np.nan
    elif case == "duplicate":
        X = np.vstack([X, X[:1]])
        x = np.vstack([x, x[:1] + 1])
    elif case == "mismatch":
        x = x[rng.permutation(len(x))]
    with pytest.raises(CalibrationError, match=match):
        fit_dlt(X, x)


def test_triangulation_handles_missing_views(scene, rng):
    cams, X, _ = scene
    dcams = [c.as_dlt_camera() for c in cams]
    obs = np.stack([c.project(X[:10]) for c in cams])
    obs[0, 2] = np.nan
    tri = triangulate(dcams, obs)
    assert np.isnan(tri.points_3d[2]).all()
    assert tri.n_cameras[2] == 1
    assert np.isnan(tri.residuals_px[2]).all()
    good = np.arange(10) != 2
    np.testing.assert_allclose(tri.points_3d[good], X[:10][good], atol=1e-6)
    assert np.nanmax(tri.residuals_px) < 1e-6


def test_triangulation_with_distortion_is_exact():
    cams = paper_cameras(k1=-0.3, k2=0.1)
    X, _ = load_rig().corners()
    obs = np.stack([c.project(X) for c in cams])
    tri = triangulate([c.as_dlt_camera() for c in cams], obs)
    assert np.max(np.linalg.norm(tri.points_3d - X, axis=1)) < 1e-5


def test_refinement_reduces_reprojection_error(scene, rng):
    cams, X, _ = scene
    dcams = [c.as_dlt_camera() for c in cams]
    obs = np.stack([c.project(X) for c in cams]) + rng.normal(0, 0.5, (2, len(X), 2))
    lin = triangulate(dcams, obs, refine=False)
    ref = triangulate(dcams, obs, refine=True)
    assert np.sum(ref.residuals_px ** 2) < np.sum(lin.residuals_px ** 2)


@pytest.mark.slow
def test_leave_one_out_at_paper_geometry_under_1mm():
    """Two cameras ~2.5 m from the 4-height rig, 640x480, ~4 mm/px, corner noise 0.1 px (paper: 1.89 mm)."""
    rng = np.random.default_rng(7)
    cams = paper_cameras()
    X, ids = load_rig().corners()
    obs = [c.project(X) + rng.normal(0, 0.1, (len(X), 2)) for c in cams]
    loo = leave_one_out([X, X], obs, [ids, ids])
    assert loo.n == 468
    assert loo.mean < 1.0
    assert loo.max < 4.0
    assert len(loo.worst(3)) == 3 and loo.worst(1)[0][1] == pytest.approx(loo.max)


def test_leave_one_out_is_the_refit_without_each_point():
    """The batched leave-one-out gives, point by point, what refitting each camera without the point and
    triangulating it gives; here the cameras see different subsets, listed in different orders."""
    rng = np.random.default_rng(11)
    cams = paper_cameras()
    X, ids = load_rig().corners()
    order = rng.permutation(len(X))[: len(X) - 40]  # camera 1 misses 40 corners and lists the rest shuffled
    X1, ids1 = X[order], [ids[i] for i in order]
    obs = [cams[0].project(X) + rng.normal(0, 0.3, (len(X), 2)), cams[1].project(X1) + rng.normal(0, 0.3, (len(X1), 2))]
    loo = leave_one_out([X, X1], obs, [ids, ids1])
    assert loo.n == len(X1)
    full = [fit_dlt(X, obs[0]).camera, fit_dlt(X1, obs[1]).camera]
    for pid in [loo.point_ids[k] for k in rng.choice(loo.n, 12, replace=False)]:
        i0, i1 = ids.index(pid), ids1.index(pid)
        keep0, keep1 = np.arange(len(X)) != i0, np.arange(len(X1)) != i1
        refit = [fit_dlt(X[keep0], obs[0][keep0], initial=full[0]).camera,
                 fit_dlt(X1[keep1], obs[1][keep1], initial=full[1]).camera]
        point = triangulate(refit, np.stack([obs[0][[i0]], obs[1][[i1]]])).points_3d[0]
        expected = np.linalg.norm(point - X[i0])
        assert loo.errors_mm[loo.point_ids.index(pid)] == pytest.approx(expected, abs=1e-5)


@pytest.mark.slow
def test_leave_one_out_with_distortion_is_the_refit_without_each_point():
    """With lens distortion too: the batched refits and triangulations give, point by point, what fitting each
    camera (DLT, k1, k2) without the point and triangulating it through the refitted models gives."""
    rng = np.random.default_rng(12)
    cams = paper_cameras(k1=-0.2, k2=0.06)
    X, ids = load_rig().corners()
    order = rng.permutation(len(X))[: len(X) - 30]
    X1, ids1 = X[order], [ids[i] for i in order]
    obs = [cams[0].project(X) + rng.normal(0, 0.3, (len(X), 2)), cams[1].project(X1) + rng.normal(0, 0.3, (len(X1), 2))]
    loo = leave_one_out([X, X1], obs, [ids, ids1], distortion=True)
    plain = leave_one_out([X, X1], obs, [ids, ids1])
    assert loo.n == len(X1) and loo.mean < 0.8 * plain.mean
    full = [fit_dlt(X, obs[0], distortion=True).camera, fit_dlt(X1, obs[1], distortion=True).camera]
    for pid in [loo.point_ids[k] for k in rng.choice(loo.n, 8, replace=False)]:
        i0, i1 = ids.index(pid), ids1.index(pid)
        keep0, keep1 = np.arange(len(X)) != i0, np.arange(len(X1)) != i1
        refit = [fit_dlt(X[keep0], obs[0][keep0], distortion=True, initial=full[0]).camera,
                 fit_dlt(X1[keep1], obs[1][keep1], distortion=True, initial=full[1]).camera]
        point = triangulate(refit, np.stack([obs[0][[i0]], obs[1][[i1]]])).points_3d[0]
        expected = np.linalg.norm(point - X[i0])
        assert loo.errors_mm[loo.point_ids.index(pid)] == pytest.approx(expected, abs=1e-4)


def test_leave_one_out_needs_common_points(scene):
    cams, X, ids = scene
    obs = [c.project(X) for c in cams]
    with pytest.raises(CalibrationError, match="seen by all cameras"):
        leave_one_out([X, X], obs, [ids, [f"other{i}" for i in ids]])


def test_camera_refuses_bad_coefficients():
    with pytest.raises(CalibrationError):
        DltCamera(dlt=np.arange(10.0))
    with pytest.raises(CalibrationError):
        DltCamera(dlt=np.full(11, np.nan))
