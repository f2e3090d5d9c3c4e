"""Is a camera as it was calibrated (issue 14)? Size, focus and a view that moved are each said, with what to
do; the kept record round-trips through the calibration file and a damaged one is not trusted."""

import json

import cv2
import numpy as np
import pytest

from core.capture.camera import CameraInfo
from core.capture.view_check import CameraRecord, camera_record, compare_with_calibration, view_picture, \
    view_shift_px
from core.geometry.calibration_io import Calibration, calibration_from_json, calibration_to_json
from core.sim.lab import VirtualLab, VirtualLabCamera
from core.sim.virtual_lab import paper_cameras

INFO = CameraInfo(name="camera 2", width=640, height=480, fps=30.0, fourcc="MJPG",
                  settings={"autofocus": 0.0, "focus": 30.0, "exposure": 50.0})


@pytest.fixture(scope="module")
def views():
    """(the subject in view, the same camera 3 s later with the subject swaying, the rig scene)."""
    lab = VirtualLab(seed=4)
    with VirtualLabCamera(lab, 0) as cam:
        frames = [cam.read().image for _ in range(91)]
    return frames[0], frames[90], np.ascontiguousarray(lab._rig_image(0))


def _shifted(image, dx, dy):
    return cv2.warpAffine(image, np.float32([[1, 0, dx], [0, 1, dy]]), (image.shape[1], image.shape[0]),
                          borderMode=cv2.BORDER_REPLICATE)


@pytest.mark.slow
def test_an_unmoved_camera_passes_with_the_subject_moving_or_the_rig_gone(views):
    subject, later, rig = views
    record = camera_record(INFO, subject)
    assert compare_with_calibration(0, record, INFO, later) == []
    assert view_shift_px(view_picture(subject), view_picture(later), 640) < 1.0
    # the virtual room's plain walls give too few features beside the rig: nothing is claimed either way
    assert compare_with_calibration(0, camera_record(INFO, rig), INFO, subject) == []


@pytest.mark.parametrize("dx, dy", [(8, 0), (0, -6), (5, 5)])
def test_a_knocked_camera_is_said_to_have_moved(views, dx, dy):
    subject, later, _ = views
    record = camera_record(INFO, subject)
    problems = compare_with_calibration(1, record, INFO, _shifted(later, dx, dy))
    assert len(problems) == 1 and problems[0].startswith("camera 1's view has moved by")
    moved = float(problems[0].split("moved by ")[1].split(" px")[0])
    assert moved == pytest.approx(np.hypot(dx, dy), abs=1.5)
    assert problems[0].endswith("calibrate again")


def test_another_size_or_focus_is_said(views):
    subject, _, rig = views
    record = camera_record(INFO, rig)
    smaller = CameraInfo(name="camera 2", width=320, height=240, fps=30.0, fourcc="MJPG", settings=INFO.settings)
    problems = compare_with_calibration(0, record, smaller, cv2.resize(subject, (320, 240)))
    assert any("now gives 320x240 images, not the 640x480" in p for p in problems)
    refocused = CameraInfo(name="camera 2", width=640, height=480, fps=30.0, fourcc="MJPG",
                           settings={"autofocus": 1.0, "focus": 12.0})
    assert any("autofocus is on again" in p for p in compare_with_calibration(0, record, refocused, subject))
    manual = CameraInfo(name="camera 2", width=640, height=480, fps=30.0, fourcc="MJPG",
                        settings={"autofocus": 0.0, "focus": 12.0})
    assert any("focus is 12, not the 30" in p for p in compare_with_calibration(0, record, manual, subject))


def test_the_record_travels_with_the_calibration_and_a_damaged_one_is_not_trusted(views):
    _, _, rig = views
    record = camera_record(INFO, rig, usb_path="1-2:1.0")
    cal = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()], hardware=(record, None))
    data = json.loads(json.dumps(calibration_to_json(cal)))
    back = calibration_from_json(data)
    assert back.hardware[0].usb_path == "1-2:1.0" and back.hardware[0].settings == INFO.settings
    assert np.array_equal(back.hardware[0].picture, record.picture) and back.hardware[1] is None
    data["hardware"][0]["view_png_base64"] = "not base64 at all!"
    data["hardware"][0]["settings"] = {"focus": "far", "gain": True}
    damaged = calibration_from_json(data).hardware[0]
    assert damaged.picture is None and damaged.settings == {}
    data["hardware"][0]["width"] = "wide"
    assert calibration_from_json(data).hardware[0] is None
    assert CameraRecord.from_json([1, 2]) is None
