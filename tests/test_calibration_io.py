import json

import numpy as np
import pytest

from core.geometry.calibration_io import (Calibration, calibration_verdict, flip_image_origin, load_calibration,
                                         load_calibration_json, read_dlt_csv, save_calibration, write_dlt_csv)
from core.errors import CalibrationError, InputError
from core.sim.virtual_lab import paper_cameras


@pytest.fixture
def cal():
    cams = [c.as_dlt_camera() for c in paper_cameras()]
    return Calibration(cameras=cams, rms_px=[0.11, 0.12], n_points=[468, 468],
                       loo={"mean": 0.8, "sd": 0.4, "max": 3.0, "n": 468}, rig={"name": "paper"})


def test_json_roundtrip(cal, tmp_path):
    path = save_calibration(cal, tmp_path / "cal.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "anklecam-calibration" and doc["format_version"] == 1
    assert len(doc["cameras"][0]["dlt"]) == 11 and len(doc["cameras"][0]["K"]) == 3
    back = load_calibration(path)
    for a, b in zip(cal.cameras, back.cameras):
        np.testing.assert_allclose(a.dlt, b.dlt)
    assert back.loo["mean"] == 0.8 and back.rms_px == [0.11, 0.12]


def test_json_keeps_distortion(tmp_path):
    cams = [c.as_dlt_camera() for c in paper_cameras(k1=-0.2, k2=0.03)]
    path = save_calibration(Calibration(cameras=cams), tmp_path / "d.json")
    back = load_calibration_json(path)
    assert back.cameras[0].k1 == pytest.approx(-0.2) and back.cameras[1].k2 == pytest.approx(0.03)


def test_dlt_csv_roundtrip_top_left(cal, tmp_path):
    path = write_dlt_csv(cal, tmp_path / "coefs.csv")
    lines = path.read_text().strip().splitlines()
    assert len(lines) == 11 and all(len(ln.split(",")) == 2 for ln in lines)
    back = load_calibration(path)
    for a, b in zip(cal.cameras, back.cameras):
        np.testing.assert_allclose(a.dlt, b.dlt, rtol=1e-15)


def test_bottom_left_flip_maps_projections(cal, tmp_path):
    X = np.array([[50.0, 60.0, 700.0], [0.0, 100.0, 1400.0]])
    cam = cal.cameras[0]
    flipped = flip_image_origin(cam, 480)
    top, bottom = cam.project(X), flipped.project(X)
    np.testing.assert_allclose(bottom[:, 0], top[:, 0])
    np.testing.assert_allclose(bottom[:, 1], 480 - top[:, 1])
    path = write_dlt_csv(cal, tmp_path / "dltdv.csv", image_origin="bottom-left", image_height=480)
    back = read_dlt_csv(path, image_origin="bottom-left", image_height=480)
    np.testing.assert_allclose(back.cameras[0].dlt, cam.dlt, rtol=1e-12)


def test_csv_cannot_hold_distortion(tmp_path):
    cams = [c.as_dlt_camera() for c in paper_cameras(k1=-0.2)]
    with pytest.raises(CalibrationError, match="distortion"):
        write_dlt_csv(Calibration(cameras=cams), tmp_path / "x.csv")


@pytest.mark.parametrize("content, match", [
    ("{not json", "not valid JSON"),
    ('{"format": "other"}', "not an AnkleCam calibration"),
    ('{"format": "anklecam-calibration", "format_version": 99, "cameras": []}', "newer"),
    ('{"format": "anklecam-calibration", "format_version": 1, "cameras": []}', "non-empty"),
    ('{"format": "anklecam-calibration", "format_version": 1, "cameras": [{"dlt": [1, 2]}]}', "11 numbers"),
    ('{"format": "anklecam-calibration", "format_version": 1, "cameras": [{"dlt": [0,0,0,0,0,0,0,0,0,0,0]}]}',
     "singular"),
])
def test_broken_json_files(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=match):
        load_calibration(path)


@pytest.mark.parametrize("content, match", [
    ("1,2\n3,4\n", "exactly 11"),
    ("\n".join(["1,x"] * 11), "not a number"),
    ("\n".join(["1,2"] * 10 + ["1"]), "different numbers of columns"),
])
def test_broken_dlt_csv(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=match):
        read_dlt_csv(path)


def test_missing_file_and_missing_height(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_calibration(tmp_path / "nope.json")
    path = tmp_path / "c.csv"
    path.write_text("\n".join(["1,2"] * 11))
    with pytest.raises(InputError, match="image height"):
        read_dlt_csv(path, image_origin="bottom-left")


@pytest.mark.parametrize("loo, rms, level, said", [
    ({"mean": 1.2, "sd": 0.5, "max": 3.9, "n": 96}, [0.3, 0.4], "good", "LOO mean 1.20 mm <= 2 mm"),
    ({"mean": 3.1, "sd": 1.0, "max": 7.0, "n": 96}, [0.3, 0.4], "acceptable", "LOO worst point 7.00 mm <= 12 mm"),
    ({"mean": 1.2, "sd": 0.5, "max": 3.9, "n": 96}, [0.3, 1.6], "redo", "camera 1 RMS 1.60 px > 1 px"),
    ({"mean": 6.5, "sd": 2.0, "max": 20.0, "n": 96}, [0.3, 0.4], "redo", "LOO mean 6.50 mm > 4 mm"),
    (None, [0.3, 0.4], "redo", "no leave-one-out 3D error"),
])
def test_a_calibration_gets_a_verdict_with_the_thresholds_it_used(loo, rms, level, said):
    cal = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()], rms_px=rms, loo=loo, source="test")
    verdict = calibration_verdict(cal)
    assert verdict.level == level
    assert said in verdict.text()
    assert (verdict.advice == "") == (level == "good")
