"""From rendered videos to k, k_s and b: the images-to-stiffness pipeline on the virtual lab's truth."""

import csv
import json

import numpy as np
import pytest

from core.errors import InputError
from core.sim.lab import CameraTiming, Faults, Hidden, SubjectSpec, VirtualLab, record_trial
from core.analysis.video_analysis import FRAME_COLUMNS, align_to, analyse_videos, MarkerTrack

pytestmark = pytest.mark.slow

# (zeta, sway direction deg, faults, timing): under-damped and over-damped, several directions, a marker
# hidden for a few frames, a stray green ball, a camera that drops frames
TRIALS = {
    "under_0.3_hidden": (0.3, 135.0, Faults(hidden=(Hidden(0, "cog", 7.0, 7.2), Hidden(1, "ankle", 9.0, 9.1))),
                         None),
    "under_0.5_stray_drops": (0.5, 290.0, Faults(stray_green_mm=(-300.0, 600.0, 800.0)),
                              (CameraTiming(drop_probability=0.02), CameraTiming(phase_s=0.02, latency_s=0.04))),
    "under_0.4_oblique": (0.4, 315.0, Faults(), None),
    "over_1.2": (1.2, 160.0, Faults(hidden=(Hidden(0, "cog", 6.0, 6.15),)), None),
}


@pytest.fixture(params=sorted(TRIALS))
def trial(request, lab_calibration, tmp_path_factory):
    zeta, sway, faults, timing = TRIALS[request.param]
    lab = VirtualLab(subject=SubjectSpec(zeta=zeta, sway_deg=sway, duration_s=12.0), faults=faults,
                     timing=timing or VirtualLab().timing, seed=20 + sorted(TRIALS).index(request.param))
    out = tmp_path_factory.mktemp(request.param)
    videos, truth = record_trial(lab, out)
    _, calib = lab_calibration
    analysis = analyse_videos(calib.calibration, videos, mass_kg=75.0, out_dir=out / "result")
    return request.param, analysis, truth, out


def test_a_rendered_trial_gives_the_truth_counts_its_faults_and_writes_its_files(trial):
    """One test per rendered trial (not three): under pytest-xdist, tests sharing a module fixture can land on
    both workers, and each then renders and analyses the same trial again."""
    name, analysis, truth, _ = trial
    assert analysis.result is not None, analysis.error
    est, tr = analysis.summary(), truth.truth
    if name.startswith("under"):
        assert abs(est["k"] / tr.k - 1) < 0.01
        assert abs(est["k_s"] / tr.k_s - 1) < 0.05
        assert abs(est["b"] / tr.b - 1) < 0.05
    else:  # over-damped: the truth inside 3 reported SE
        assert abs(est["k"] - tr.k) < 3 * est["k_se"]
        assert abs(est["k_s"] - tr.k_s) < 3 * est["k_s_se"]
        assert abs(est["b"] - tr.b) < 3 * est["b_se"]
        assert est["k_freq"] is None or not np.isfinite(est["k_freq"])
        assert est["k_freq_reason"]
    assert est["h_m"] == pytest.approx(1.0, abs=0.005)
    if name.startswith("under"):
        assert est["t_recoil_s"] == pytest.approx(tr.t_recoil_s, abs=0.1)

    # the faults, counted
    if "hidden" in name or name.startswith("over"):
        assert est["frames_missing"] >= 4
    if "drops" in name:
        assert est["sync"]["cameras"][0]["drops"] > 0
        assert est["frames_missing"] < 0.1 * est["frames"]

    # the trial's files
    files = analysis.files
    for key in ("frames_csv", "result_json", "theta_png", "passes_png", "residuals_png", "timestamps_png"):
        assert key in files
    sync = est["sync"]
    # each virtual camera's real rate over the recording, and the drift between them
    assert all(abs(c["real_fps"] - 30.0) < 0.5 for c in sync["cameras"])
    assert np.isfinite(sync["drift_ms_per_min"])
    with open(files["frames_csv"], newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == FRAME_COLUMNS
    assert len(rows) - 1 == est["frames"]
    result = json.loads(open(files["result_json"], encoding="utf-8").read())
    for key in ("k", "k_s", "b", "k_se", "k_s_se", "b_se", "h_m", "inertia_kgm2", "theta_f", "zeta", "omega_n",
                "k_freq", "t_recoil_s", "frames", "frames_missing"):
        assert key in result
    assert open(files["theta_png"], "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_align_to_interpolates_and_leaves_gaps():
    t = np.arange(10) / 30.0
    pos = np.stack([np.column_stack([t * 30, t * 0]), np.column_stack([t * 0, t * 60])], axis=1)
    pos[5] = np.nan
    track = MarkerTrack(camera_id=1, t_s=t, index=np.arange(10), positions=pos, candidates=np.full(10, 2))
    ref = t + 0.5 / 30.0
    out = align_to(ref, track, max_gap_s=1.5 / 30)
    assert out[0, 0, 0] == pytest.approx(0.5)
    assert out[2, 1, 1] == pytest.approx(5.0)
    assert np.isnan(out[9]).all()  # past the last sample


def test_videos_must_match_the_calibration(lab_calibration, tmp_path):
    _, calib = lab_calibration
    with pytest.raises(InputError, match="2 cameras but 1 videos"):
        analyse_videos(calib.calibration, [tmp_path / "a.avi"], mass_kg=70.0)


def test_a_trial_without_markers_says_so(lab_calibration, tmp_path):
    _, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=3.0), seed=3,
                     faults=Faults(hidden=tuple(Hidden(c, m, 0.0, 99.0) for c in (0, 1) for m in ("ankle", "cog"))))
    videos, _ = record_trial(lab, tmp_path)
    analysis = analyse_videos(calib.calibration, videos, mass_kg=70.0)
    assert analysis.result is None
    assert "both markers" in analysis.error


def test_videos_of_another_size_than_calibrated_are_refused(lab_calibration, tmp_path):
    from dataclasses import replace
    _, calib = lab_calibration
    videos, _ = record_trial(VirtualLab(subject=SubjectSpec(duration_s=1.0), seed=3), tmp_path)
    cal = replace(calib.calibration, cameras=[replace(c, image_size=(1280, 720)) for c in calib.calibration.cameras])
    with pytest.raises(InputError, match="640x480 but camera 0 was calibrated at 1280x720"):
        analyse_videos(cal, videos, mass_kg=70.0)


def test_a_camera_format_other_than_calibrated_is_named():
    from core.capture.camera import CameraInfo, check_against_calibration
    info = CameraInfo(name="usb", width=1280, height=720, fps=15.0, fourcc="YUYV")
    errors, warnings = check_against_calibration(info, (640, 480), 1)
    assert len(errors) == 1 and "camera 1 gives 1280x720 images but was calibrated at 640x480" in errors[0]
    assert len(warnings) == 1 and "15 fps instead of 30" in warnings[0]
    good = CameraInfo(name="usb", width=640, height=480, fps=30.0, fourcc="MJPG")
    assert check_against_calibration(good, (640, 480), 0) == ([], [])
    assert check_against_calibration(good, None, 0) == ([], [])


def test_skewed_camera_clocks_are_found_corrected_and_said(lab_calibration, tmp_path):
    from core.capture.camera import read_timestamps, timestamps_path, write_timestamps
    _, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=9.0, zeta=0.3), seed=12)
    videos, truth = record_trial(lab, tmp_path)
    good = analyse_videos(calib.calibration, videos, mass_kg=75.0)
    assert not any("timestamps" in w for w in good.summary()["warnings"])
    sidecar = timestamps_path(videos[1])
    idx, t = read_timestamps(sidecar)
    write_timestamps(sidecar, idx, t + 0.200)  # camera 1 stamped by a clock 200 ms ahead
    skewed = analyse_videos(calib.calibration, videos, mass_kg=75.0)
    said = [w for w in skewed.summary()["warnings"] if "timestamps were" in w]
    assert len(said) == 1 and __import__("re").search(r"\+(19[5-9]|20[0-5]) ms off", said[0]), said
    assert skewed.result.k == pytest.approx(good.result.k, rel=0.01)


def test_marker_log_round_trip_and_bad_logs(tmp_path):
    from core.markers.detection import MarkerFix
    from core.analysis.video_analysis import MarkerLog, read_marker_log
    path = tmp_path / "cam0.avi.markers.csv"
    log = MarkerLog(path)
    fixes = [np.array([[100.25, 400.5], [110.0, 200.125]]), np.array([[np.nan, np.nan], [111.0, 201.0]])]
    for i, pos in enumerate(fixes):
        log.write(i, 12.0 + i / 30, MarkerFix(positions=pos, seen=(i == 0, True), candidates=2 - i))
    log.close()
    track = read_marker_log(path, 1)
    assert track.camera_id == 1 and track.frames == 2 and list(track.candidates) == [2, 1]
    np.testing.assert_allclose(track.positions, np.stack(fixes), atol=1e-4)
    path.write_text(path.read_text() + "2,12.1,5,")  # cut off mid-row by a power loss: the rest is read
    assert read_marker_log(path).frames == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("index,t_capture_s,ankle_x,ankle_y,cog_x,cog_y,candidates\n0,1.0,1,2,3,4,2\n1,0.5,1,2,3,4,2\n"
                   "2,2.0,1,2,3,4,2\n")
    with pytest.raises(InputError, match="bad.csv line 3: the time"):
        read_marker_log(bad)
    bad.write_text("t,x\n0,1\n")
    with pytest.raises(InputError, match="bad.csv: the header lacks index"):
        read_marker_log(bad)


def test_end_on_sway_is_flagged(lab_calibration):
    from core.sim.lab import marker_positions
    from core.analysis.video_analysis import sway_visibility_px_per_deg
    _, calib = lab_calibration
    cams = calib.calibration.cameras
    vis = {}
    for sway in (225.0, 315.0):
        a, c = marker_positions(SubjectSpec(sway_deg=sway), np.zeros(3))
        d = np.array([np.cos(np.radians(sway)), np.sin(np.radians(sway))])
        vis[sway] = sway_visibility_px_per_deg(cams, a, c, d)
    assert vis[225.0].max() < 2.5 < vis[315.0].max()  # facing the cameras: end-on in both


def test_markers_behind_the_body_are_not_drawn():
    from core.markers.detection import detect_markers
    from core.sim.lab import VirtualLabCamera
    lab = VirtualLab(subject=SubjectSpec(sway_deg=45.0), seed=1)  # facing away from both cameras
    with VirtualLabCamera(lab, 0) as cam:
        blobs = detect_markers(cam.read().image)
    assert len(blobs) == 1  # the ankle marker only; the front one is hidden by the trunk


def test_a_camera_losing_many_frames_is_flagged(lab_calibration, tmp_path):
    _, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=9.0), seed=8,
                     timing=(CameraTiming(drop_probability=0.12), CameraTiming(phase_s=0.01)))
    videos, _ = record_trial(lab, tmp_path)
    analysis = analyse_videos(calib.calibration, videos, mass_kg=75.0)
    warnings = analysis.summary()["warnings"]
    assert any("camera 0 lost" in w for w in warnings)
    assert not any("camera 1 lost" in w for w in warnings)


def test_a_trial_stopped_during_the_recoil_gives_no_estimate_and_says_why(lab_calibration, tmp_path):
    _, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=6.0), seed=9)  # stopped 1.5 s after the release
    videos, _ = record_trial(lab, tmp_path)
    analysis = analyse_videos(calib.calibration, videos, mass_kg=75.0)
    assert analysis.result is None
    assert "still moving" in analysis.error and "keep recording" in analysis.error


def test_a_negative_damping_is_flagged(lab_calibration, tmp_path, monkeypatch):
    from dataclasses import replace

    import core.analysis.video_analysis as va

    _, calib = lab_calibration
    videos, _ = record_trial(VirtualLab(subject=SubjectSpec(duration_s=9.0), seed=10), tmp_path)
    good = analyse_videos(calib.calibration, videos, mass_kg=75.0)
    assert good.result.fit.b > 0 and not any("negative" in w for w in good.summary()["warnings"])
    real = va.analyse_markers
    monkeypatch.setattr(va, "analyse_markers", lambda *a, **kw: (lambda r: replace(r, fit=replace(r.fit, b=-20.0)))(
        real(*a, **kw)))
    bad = va.analyse_tracks(calib.calibration, good.tracks, mass_kg=75.0)  # the same markers, not tracked again
    assert any("damping is negative (b = -20.0" in w for w in bad.summary()["warnings"])
