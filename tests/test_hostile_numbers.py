"""Wrong numbers nobody is told about, and inputs that are fine or plainly wrong (issue 36): videos given in each
other's place, files changed after their result was computed, calibrations in normalised image coordinates,
a one-camera calibration."""

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from core.analysis.video_analysis import MarkerTrack, analyse_videos, check_camera_order
from core.errors import CalibrationError, InputError
from core.geometry import dlt
from core.geometry.calibration_io import Calibration
from core.geometry.rig import load_rig
from core.sim.virtual_lab import paper_cameras
from core.study import sources


def _tracks(cameras, *, seed=5, noise_px=0.05, sway_deg=135.0, moving=True, frames=300,
            ankle_mm=(90.0, 90.0, 80.0)):
    """Both markers of a swaying subject seen by each camera: (MarkerTrack per camera)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    theta = (0.05 * np.sin(2 * np.pi * 0.6 * t) * np.exp(-0.2 * t)) if moving else np.zeros(frames)
    d = np.array([np.cos(np.radians(sway_deg)), np.sin(np.radians(sway_deg)), 0.0])
    ankle = np.tile(ankle_mm, (frames, 1))
    cog = ankle + 1000.0 * (np.sin(theta)[:, None] * d + np.cos(theta)[:, None] * [0, 0, 1])
    out = []
    for k, cam in enumerate(cameras):
        pos = np.stack([cam.project(ankle), cam.project(cog)], axis=1) + rng.normal(0, noise_px, (frames, 2, 2))
        out.append(MarkerTrack(camera_id=k, t_s=t + 0.004 * k, index=np.arange(frames), positions=pos,
                               candidates=np.full(frames, 2), source=f"cam{k}.avi"))
    return out


def _swapped(tracks):
    return [replace(tracks[1], camera_id=0), replace(tracks[0], camera_id=1)]


def _setup(azimuths, distances_mm=(2500.0, 2500.0), heights_mm=(1000.0, 1000.0)):
    cams = [paper_cameras(distance_mm=d, height_mm=h, azimuths_deg=(a,))[0]
            for a, d, h in zip(azimuths, distances_mm, heights_mm)]
    return cams, Calibration(cameras=[c.as_dlt_camera() for c in cams])


@pytest.mark.parametrize("azimuths, distances_mm, heights_mm, ankle_mm", [
    ((25.0, 65.0), (2500.0, 2500.0), (1000.0, 1000.0), (250.0, -60.0, 80.0)),  # the paper's, subject off-centre
    ((25.0, 65.0), (2500.0, 2200.0), (1000.0, 1150.0), (90.0, 90.0, 80.0)),  # on the rig's spot, cameras unequal
    ((10.0, 80.0), (2700.0, 2400.0), (900.0, 1100.0), (150.0, 40.0, 80.0)),
    ((-20.0, 50.0), (2500.0, 2300.0), (1000.0, 1200.0), (90.0, 90.0, 80.0)),
    ((30.0, 110.0), (2500.0, 2500.0), (1000.0, 1000.0), (200.0, 200.0, 80.0)),
])
def test_videos_in_each_others_place_are_refused_and_in_order_they_pass(azimuths, distances_mm, heights_mm,
                                                                        ankle_mm):
    cams, cal = _setup(azimuths, distances_mm, heights_mm)
    for seed, noise in ((1, 0.02), (2, 0.1)):
        tracks = _tracks(cams, seed=seed, noise_px=noise, ankle_mm=ankle_mm)
        check_camera_order(cal, tracks)  # in order: nothing said
        with pytest.raises(InputError, match="in each other's place") as exc:
            check_camera_order(cal, _swapped(tracks))
        assert "calibration's order" in str(exc.value)


def test_mirror_image_cameras_around_a_subject_on_their_axis_give_no_false_claim():
    """Two cameras at one distance and height, mirror images about the subject's vertical: swapped, the rays
    meet as well as in order (a mirrored world), so the rays cannot tell and nothing is claimed either way."""
    cams, cal = _setup((10.0, 80.0))
    for moving in (True, False):
        tracks = _tracks(cams, moving=moving, noise_px=0.3)
        check_camera_order(cal, tracks)
        check_camera_order(cal, _swapped(tracks))


# --- checksums of what a result came from ---------------------------------------------------------------------

def test_checksums_cover_each_video_its_timestamps_and_the_calibration_and_notice_any_change(tmp_path):
    folder = tmp_path / "trial"
    folder.mkdir()
    for name in ("cam0.avi", "cam1.avi", "cam0.avi.timestamps.csv", "cam1.avi.timestamps.csv"):
        (folder / name).write_bytes(name.encode() * 100)
    cal = tmp_path / "cal.json"
    cal.write_text('{"cameras": []}')
    kept = sources.checksums([folder / "cam0.avi", folder / "cam1.avi"], cal)
    assert set(kept) == {"cam0.avi", "cam1.avi", "cam0.avi.timestamps.csv", "cam1.avi.timestamps.csv",
                         "calibration"}
    assert sources.stored_checksums(kept) == kept
    assert sources.changed_files(kept, folder, cal) == []
    cal.write_text('{"cameras": [] }')
    (folder / "cam1.avi.timestamps.csv").write_bytes(b"t\n1\n")
    assert sources.changed_files(kept, folder, cal) == ["cam1.avi.timestamps.csv", "the calibration file"]
    assert sources.changed_files(kept, folder, None) == ["cam1.avi.timestamps.csv"]  # another calibration given
    a, b = (folder / "cam0.avi").read_bytes(), (folder / "cam1.avi").read_bytes()
    (folder / "cam0.avi").write_bytes(b)
    (folder / "cam1.avi").write_bytes(a)  # the two videos swapped
    assert sources.changed_files(kept, folder, None)[:2] == ["cam0.avi", "cam1.avi"]


def test_a_link_a_fifo_or_a_missing_file_has_no_checksum(tmp_path):
    target = tmp_path / "real.avi"
    target.write_bytes(b"x" * 10)
    (tmp_path / "link.avi").symlink_to(target)
    os.mkfifo(tmp_path / "fifo.avi")
    assert sources.file_sha256(target) is not None
    for name in ("link.avi", "fifo.avi", "absent.avi"):
        assert sources.file_sha256(tmp_path / name) is None, name  # and the FIFO does not hang


@pytest.mark.parametrize("stored", [None, [], "x", {"cam0.avi": "nothex"}, {"../study.sqlite": "a" * 64},
                                    {"cam0.avi": 5}, {7: "a" * 64}, {"/etc/passwd": "a" * 64}])
def test_kept_checksums_read_back_keep_only_what_is_well_formed(stored):
    assert sources.stored_checksums(stored) == {}


# --- calibrations in any image units --------------------------------------------------------------------------

def _correspondences(scale_px=1.0, seed=11, noise_px=0.1):
    rng = np.random.default_rng(seed)
    X, _ = load_rig().corners()
    out = []
    for cam in paper_cameras():
        x = cam.project(X) + rng.normal(0, noise_px, (len(X), 2))
        out.append((X, (x - [320.0, 240.0]) / scale_px))
    return out


@pytest.mark.parametrize("scale_px", [800.0, 320.0, 1e4])
@pytest.mark.slow
def test_a_calibration_in_normalised_image_coordinates_calibrates_as_in_pixels(scale_px):
    """The degeneracy checks are against the points' own scale: x, y of order 1 (a focal length of 1) calibrate
    and give the 3D error the pixel calibration does."""
    px = _correspondences()
    normal = _correspondences(scale_px)
    fits = [dlt.fit_dlt(X, x) for X, x in normal]
    assert all(f.rms_px < 0.2 / scale_px for f in fits)
    ids = [list(range(len(px[0][0])))] * 2
    loo_px = dlt.leave_one_out([p[0] for p in px], [p[1] for p in px], ids)
    loo_n = dlt.leave_one_out([p[0] for p in normal], [p[1] for p in normal], ids)
    assert loo_n.mean == pytest.approx(loo_px.mean, rel=0.02)


@pytest.mark.parametrize("scale_px", [1.0, 800.0])
def test_image_points_on_one_spot_or_one_line_are_still_refused_in_any_units(scale_px):
    X, x = _correspondences(scale_px)[0]
    spot = np.tile(x.mean(axis=0), (len(x), 1)) + 1e-7 * x / scale_px
    with pytest.raises(CalibrationError, match="on one spot"):
        dlt.fit_dlt(X, spot)
    line = np.column_stack([x[:, 0], 0.5 * x[:, 0] + 1e-6 * x[:, 1]])
    with pytest.raises(CalibrationError, match="on one line"):
        dlt.fit_dlt(X, line)


def test_a_one_camera_calibration_says_two_cameras_are_needed(tmp_path):
    cal = Calibration(cameras=[paper_cameras()[0].as_dlt_camera()])
    video = tmp_path / "cam0.avi"
    video.write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="has 1 camera; measuring the markers in 3D needs two"):
        analyse_videos(cal, [video], mass_kg=75.0)


# --- the views kept with the calibration ----------------------------------------------------------------------

def _room(seed):
    """A view with a room's worth of features: rectangles and discs of many greys."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((480, 640, 3), 120, np.uint8)
    for _ in range(150):
        colour = tuple(int(v) for v in rng.integers(0, 255, 3))
        x, y = int(rng.integers(0, 640)), int(rng.integers(0, 480))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 60)), y + int(rng.integers(5, 60))), colour, -1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(3, 30)), colour, -1)
    return img


def _video(path, image, frames=5):
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    rng = np.random.default_rng(0)
    for _ in range(frames):
        writer.write(np.clip(image + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8))
    writer.release()
    return path


def test_videos_showing_each_others_calibrated_view_are_refused(tmp_path):
    from core.analysis.video_analysis import check_views_against_calibration
    from core.capture.view_check import CameraRecord, view_picture

    rooms = [_room(1), _room(2)]
    records = tuple(CameraRecord(name=f"cam {k}", usb_path="", width=640, height=480, settings={},
                                 picture=view_picture(r)) for k, r in enumerate(rooms))
    cal = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()], hardware=records)
    videos = [_video(tmp_path / f"v{k}.avi", r) for k, r in enumerate(rooms)]
    check_views_against_calibration(cal, videos)
    with pytest.raises(InputError, match="the first shows camera 1's view"):
        check_views_against_calibration(cal, videos[::-1])
    with pytest.raises(InputError, match="in each other's place"):  # before any frame is tracked
        analyse_videos(cal, videos[::-1], mass_kg=75.0)
    # a third room, a calibration without pictures, or one video matching its own: nothing claimed
    other = _video(tmp_path / "v2.avi", _room(3))
    check_views_against_calibration(cal, [videos[1], other])
    check_views_against_calibration(replace(cal, hardware=()), videos[::-1])
    check_views_against_calibration(replace(cal, hardware=(records[0], None)), videos[::-1])


def test_the_trial_service_refuses_to_reanalyse_a_trial_whose_files_changed(tmp_path):
    """The app's Analyse again and `reanalyze` alike: the changed file is named; a trial filed before checksums
    were kept, or re-analysed with another calibration after only its calibration file changed, goes ahead."""
    from core.study.store import Study
    from core.study.trials import TrialService

    with Study(tmp_path / "st") as st:
        st.add_subject("S01", 70.0, 1.7)
        cal_id = st.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()]))
        trial = st.new_trial("S01", calibration_id=cal_id)
        folder = Path(trial.path)
        for name in ("cam0.avi", "cam1.avi", "cam0.avi.timestamps.csv"):
            (folder / name).write_bytes(name.encode() * 50)
        videos = [folder / "cam0.avi", folder / "cam1.avi"]
        st.add_result(trial.id, {"k": 900.0, "sources": sources.checksums(videos, st.calibration_file(cal_id))},
                      calibration_id=cal_id)
        service = TrialService(st)
        assert service.stored_requests()[1] == []
        (folder / "cam0.avi.timestamps.csv").write_bytes(b"index,t_capture_s\n0,1.1\n")
        with pytest.raises(InputError, match="cam0.avi.timestamps.csv changed since this result was computed"):
            service.reanalyse(trial.id)
        skipped = service.stored_requests()[1]
        assert len(skipped) == 1 and "cam0.avi.timestamps.csv changed" in skipped[0].reason
        (folder / "cam0.avi.timestamps.csv").write_bytes(b"cam0.avi.timestamps.csv" * 50)
        st.calibration_file(cal_id).write_text(st.calibration_file(cal_id).read_text() + " ")
        assert "the calibration file changed" in service.stored_requests()[1][0].reason
        other = st.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()]))
        assert service.stored_requests(calibration_id=other)[1] == []
        st.add_result(trial.id, {"k": 900.0}, calibration_id=cal_id)  # no checksums kept: nothing to compare
        assert service.stored_requests()[1] == []
