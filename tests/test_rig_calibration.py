"""Rig calibration from rendered pixels: board detection and naming, sub-pixel corners, LOO, distortion."""

import cv2
import numpy as np
import pytest

from core.geometry import boards, dlt
from core.errors import CalibrationError
from core.sim.lab import VirtualLab, VirtualLabCamera
from core.geometry.rig_calibration import calibrate_from_images
from core.sim.virtual_lab import paper_cameras


def test_every_board_found_and_named(lab_calibration):
    lab, result = lab_calibration
    for c, det in enumerate(result.detections):
        assert det.boards_missing == []
        assert len(det.ids) == 8 * 35
        err = det.points_2d - lab.cameras[c].project(det.points_3d)
        assert np.sqrt(np.mean(err ** 2)) < 0.1  # corners against the true projection, pixels


def test_loo_from_rendered_pixels_beats_the_paper(lab_calibration):
    _, result = lab_calibration
    assert result.loo.mean < 1.0  # the paper: 1.89 mm
    assert result.loo.n == 280
    assert all(rms < 0.2 for rms in result.calibration.rms_px)
    text = "\n".join(result.summary_lines())
    assert "leave-one-out" in text and "distance between the cameras" in text


def test_recovered_camera_centres(lab_calibration):
    lab, result = lab_calibration
    for fit, true in zip(result.fits, lab.cameras):
        assert np.linalg.norm(fit.camera.decompose().center - true.center_mm) < 15.0


def _views(lab, frames=3):
    out = []
    for k in range(2):
        with VirtualLabCamera(lab, k) as cam:
            out.append([cam.read().image for _ in range(frames)])
    return out


@pytest.mark.slow
def test_distortion_estimated_and_lowers_loo():
    lab = VirtualLab(scene="rig", cameras=paper_cameras(k1=-0.25, k2=0.08), seed=5)
    views = _views(lab)
    radial = calibrate_from_images(views, lab.rig, distortion=True)
    # the same corners without the distortion model (their detection is checked without it elsewhere)
    plain = dlt.leave_one_out([d.points_3d for d in radial.detections], [d.points_2d for d in radial.detections],
                              [d.ids for d in radial.detections], distortion=False)
    assert radial.loo.mean < 0.5 * plain.mean
    assert radial.loo.mean < 1.0
    for fit in radial.fits:
        assert fit.camera.k1 == pytest.approx(-0.25, abs=0.03)


def test_refuses_an_empty_view(rig_views):
    lab, views = rig_views
    blank = np.full_like(views[0][0], 128)
    with pytest.raises(CalibrationError, match="board"):
        boards.detect_rig(blank, lab.rig)


@pytest.mark.slow
def test_refuses_a_view_with_boards_hidden(rig_views):
    lab, views = rig_views
    img = views[0][0].copy()
    # hide everything but one board pair: its level cannot be told, so the naming is ambiguous
    truth = lab.cameras[0]
    keep = [b for b in lab.rig.boards if b.id.startswith("knee")]
    mask = np.zeros(img.shape[:2], np.uint8)
    for b in keep:
        quad = truth.project(b.all_corners()[0])
        hull = cv2.convexHull(quad.astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(mask, hull, 255)
    mask = cv2.dilate(mask, np.ones((9, 9), np.uint8))
    img[mask == 0] = 200
    with pytest.raises(CalibrationError) as info:
        boards.detect_rig(img, lab.rig)
    assert "both faces" in str(info.value) or "more than one way" in str(info.value)


@pytest.mark.slow
def test_calibration_names_the_failing_camera(rig_views):
    lab, views = rig_views
    blank = np.full_like(views[0][0], 90)
    with pytest.raises(CalibrationError, match="camera 1"):
        calibrate_from_images([views[0], [blank]], lab.rig)


def test_average_frames_rejects_mixed_sizes():
    with pytest.raises(CalibrationError, match="differ in size"):
        boards.average_frames([np.zeros((480, 640, 3), np.uint8), np.zeros((240, 320, 3), np.uint8)])
    with pytest.raises(CalibrationError, match="no frames"):
        boards.average_frames([])


def test_frames_of_a_moving_view_are_refused(rig_views):
    lab, views = rig_views
    moved = [views[0][0], views[0][1], np.roll(views[0][2], 25, axis=1)]
    with pytest.raises(CalibrationError, match="view changed"):
        boards.average_frames(moved)
    boards.average_frames(views[0])  # still frames pass


def test_an_affine_fit_is_not_a_plausible_camera():
    from core.geometry.dlt import DltCamera
    cam = paper_cameras()[0]
    X = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100], [100, 100, 100], [50, 0, 200.0]])
    assert boards.camera_is_plausible(cam.as_dlt_camera(), X)
    P = cam.P.copy()
    P[2, :3] *= 1e-7  # the centre goes off to infinity
    assert not boards.camera_is_plausible(DltCamera((P / P[2, 3]).reshape(-1)[:11]), X)


def test_mirror_naming_is_not_a_camera():
    cam = paper_cameras()[0]
    X = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100], [100, 100, 100], [50, 0, 200.0]])
    assert boards._camera_is_sane(cam.P, X)
    mirror = cam.P @ np.diag([1.0, -1.0, 1.0, 1.0])  # the world mirrored in y
    assert not boards._camera_is_sane(mirror, X * np.array([1, -1, 1]))
