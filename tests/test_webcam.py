"""Real webcams as a lab instrument (issues 14 and 35), without a webcam: OpenCvCamera on a fake capture device per
OpenCV backend (tests/fake_capture.py: V4L2, DirectShow, Media Foundation, AVFoundation, each rule from the
backend's source). Every quirk runs against every backend it applies to; each finding of issue 35 has a test
against the backend it was found on. No frame that was delivered is missing from the recording."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from core.capture.camera import VideoFileCamera, VideoRecorder, check_against_calibration, read_timestamps, \
    timestamps_path
from core.capture.webcam import CameraSettings, OpenCvCamera
from core.errors import CameraError
from core.sim.lab import VirtualLab, VirtualLabCamera
from core.study.recording import RecordingSink

from fake_capture import BACKENDS, PROFILES, FakeClock, FakeFileCapture, device, jpeg_frames

N_FRAMES = 20
PERIOD_S = 1 / 30


@pytest.fixture(scope="module")
def mjpg_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("webcam") / "source.avi"
    with VirtualLabCamera(VirtualLab(seed=3), 0) as cam, VideoRecorder(path) as rec:
        for _ in range(N_FRAMES):
            rec.write(cam.read())
    return path


@pytest.fixture(scope="module")
def frames(mjpg_video):
    return jpeg_frames(mjpg_video)


@pytest.fixture(autouse=True)
def _select_timeout_unset(monkeypatch):
    """Each test sees V4L2's select timeout as a fresh process does (the camera sets it when it is not set)."""
    monkeypatch.delenv("OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", raising=False)


def _camera(profile, frames, clock=None, settings=None, **quirks):
    """OpenCvCamera on one backend's fake device: (camera, clock, factory; factory.made is the device)."""
    clock = clock or FakeClock()
    factory = device(profile, frames=frames, clock=clock, **quirks)
    return OpenCvCamera(0, 0, backend=BACKENDS[profile], capture=factory, clock=clock, settings=settings), clock, \
        factory


def _record(cam, tmp_path, n, name="cam0.avi", work_s=0.0, clock=None):
    """Read n frames (or until the camera fails) through a recording sink, work_s of the fake clock spent on
    each (decoding, markers); (frames read, sink, error)."""
    sink = RecordingSink(tmp_path / name, (cam.info.width, cam.info.height), 30.0)
    got, error = [], None
    try:
        for _ in range(n):
            frame = cam.read()
            got.append(frame)
            sink.put(frame)
            if work_s:
                clock.advance(work_s)
    except CameraError as exc:
        error = exc
    sink.close()
    return got, sink, error


def test_the_fake_device_reads_a_file_as_cv2_videocapture_does(mjpg_video):
    def contract(cap):
        assert cap.isOpened()
        assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (640, 480)
        images = []
        while (got := cap.read())[0]:
            images.append(got[1])
            assert len(images) <= N_FRAMES
        cap.release()
        assert not cap.isOpened()
        return images

    real, fake = contract(cv2.VideoCapture(str(mjpg_video))), contract(FakeFileCapture(str(mjpg_video)))
    assert len(real) == len(fake) == N_FRAMES
    assert all(a.shape == b.shape == (480, 640, 3) and np.abs(a.astype(int) - b).mean() < 1.0
               for a, b in zip(real, fake))


# ---- finding 1: frame times when the frame has arrived; the warm-up learns the real rate ------------------
@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("hiccup_s", [0.0, 0.080])
def test_frames_are_timed_when_they_arrived_and_only_real_losses_count(frames, profile, hiccup_s):
    """10 ms of work a frame, and on every 5th frame a hiccup of 80 ms (more than two frame periods): each
    frame's time is its arrival (DirectShow's grab() does not wait: retrieve() does) and the losses counted are
    the frames the backend really dropped (V4L2's 10 buffers and Media Foundation's queue of 3 drop none;
    DirectShow's sample grabber and AVFoundation's delegate keep one frame)."""
    cam, clock, factory = _camera(profile, frames)
    with cam:
        got = []
        for n in range(45):
            got.append(cam.read())
            clock.advance(0.010 + (hiccup_s if n % 5 == 4 else 0.0))
        truth = factory.made.delivered[-45:]
        error_ms = [abs(f.t_capture_s - t) * 1000 for f, (_, t) in zip(got, truth)]
        assert max(error_ms) < 1.0, f"{profile}: frame times off their arrival by up to {max(error_ms):.1f} ms"
        sensor_numbers = [k for k, _ in truth]
        truly_lost = sensor_numbers[-1] - sensor_numbers[0] + 1 - len(truth)
        assert cam.lost_frames == truly_lost
        assert (truly_lost > 0) == (hiccup_s > 0 and profile in ("dshow", "avfoundation"))
        assert [f.index - got[0].index for f in got] == [k - sensor_numbers[0] for k in sensor_numbers]


def test_on_directshow_the_warm_up_learns_the_camera_s_rate_not_the_grab_s(frames):
    """grab() returns at once on DirectShow: a warm-up of grabs alone learnt a period of microseconds and then
    counted thousands of lost frames in the first second."""
    cam, clock, _ = _camera("dshow", frames)
    with cam:
        for _ in range(45):
            cam.read()
        assert cam.lost_frames == 0 and cam.measured_fps == pytest.approx(30.0, rel=1e-3)


# ---- finding 2 and 9: MJPG kept, or the format delivered said with its consequence -------------------------
def test_directshow_keeps_mjpg_when_the_size_and_rate_are_asked_for_first(frames):
    cam, _, factory = _camera("dshow", frames)
    with cam:
        assert cam.info.fourcc == "MJPG" and factory.made.setups[-1] == (640, 480, "MJPG")
        assert not any("not MJPG" in n for n in cam.info.notes)


@pytest.mark.parametrize("profile, sends", [("v4l2", "YUYV"), ("dshow", "YUY2"), ("msmf", "YUY2")])
def test_a_camera_that_will_not_send_mjpg_is_said_to_with_what_it_costs(frames, profile, sends):
    cam, _, _ = _camera(profile, frames, formats=(sends,))
    with cam:
        notes = " ".join(cam.info.notes)
        assert cam.info.fourcc == sends and not cam.info.compressed
        assert f"the camera runs {sends}, not MJPG" in notes and "MB/s" in notes and "own controller" in notes
        assert "re-encodes each frame" in notes


# ---- finding 3 and 7: settled, then locked, and read back in the backend's meaning --------------------------
@pytest.mark.parametrize("profile, settled", [("v4l2", 312.0), ("dshow", -5.0)])
def test_exposure_is_locked_where_auto_exposure_settled(frames, profile, settled):
    """The camera streams with auto exposure on while it settles (the fake's auto exposure closes in on its
    target over about a second), then it is locked at the value it reached."""
    cam, _, factory = _camera(profile, frames)
    with cam:
        assert cam.info.settings["exposure"] == pytest.approx(settled, abs=0.02 * abs(settled) + 1)
        assert cam.info.settings["auto exposure"] == 0.0 and not factory.made.exposure_auto


def test_directshow_settings_are_read_back_as_directshow_means_them(frames):
    """AUTO_EXPOSURE has no getter (-1) and AUTOFOCUS reads back flags (2 manual): neither is a camera that
    cannot be locked. AUTO_WB off sets the driver's default white balance: the one auto reached is set back."""
    cam, _, factory = _camera("dshow", frames)
    with cam:
        assert not any("locked" in n for n in cam.info.notes)
        assert (cam.info.settings["auto exposure"], cam.info.settings["autofocus"],
                cam.info.settings["auto white balance"]) == (0.0, 0.0, 0.0)
        assert factory.made.wb == factory.made.wb_start != factory.made.wb_default


def test_a_directshow_camera_whose_autofocus_came_back_on_is_told_from_its_calibration(frames):
    from core.capture.view_check import camera_record, compare_with_calibration

    cam, _, _ = _camera("dshow", frames)
    with cam:
        image = cam.read().image
        record = camera_record(cam.info, image)
    later, _, _ = _camera("dshow", frames, settings=CameraSettings(lock=False))
    with later:
        problems = compare_with_calibration(0, record, later.info, later.read().image)
    assert any("autofocus is on again" in p for p in problems)


def test_exposure_is_set_in_the_backend_s_own_units_and_not_across_backends(frames):
    from core.capture.webcam import exposure_control

    assert exposure_control("V4L2") == ("x 0.1 ms", (1, 2000))
    assert exposure_control("DirectShow")[0] == "log2 s" and exposure_control("AVFoundation") is None
    cam, _, _ = _camera("dshow", frames, settings=CameraSettings(exposure=-7.0, gain=4.0, backend="DirectShow"))
    with cam:
        assert (cam.info.settings["exposure"], cam.info.settings["gain"]) == (-7.0, 4.0)
        assert not any("asked for" in n or "locked" in n for n in cam.info.notes)
    remembered_on_linux = CameraSettings(exposure=50.0, backend="V4L2")
    cam, _, factory = _camera("dshow", frames, settings=remembered_on_linux)
    with cam:
        assert cam.info.settings["exposure"] == -5.0 and factory.made.exposure != 50.0  # the settled one


def test_given_exposure_gain_and_focus_are_set_and_read_back(frames):
    cam, _, _ = _camera("v4l2", frames, settings=CameraSettings(exposure=50.0, gain=4.0, focus=0.0))
    with cam:
        assert (cam.info.settings["exposure"], cam.info.settings["gain"], cam.info.settings["focus"]) == (50, 4, 0)
        assert cam.info.notes == ()


def test_media_foundation_locks_only_with_a_value_as_it_reads_back_defaults(frames):
    cam, _, factory = _camera("msmf", frames)
    with cam:
        assert "auto exposure" not in cam.info.settings and factory.made.exposure_auto
        assert any("stays automatic" in n and "reads back defaults" in n for n in cam.info.notes)
    cam, _, factory = _camera("msmf", frames, settings=CameraSettings(exposure=-6.0, backend="MSMF"))
    with cam:
        assert cam.info.settings["auto exposure"] == 0.0 and cam.info.settings["exposure"] == -6.0
        assert not factory.made.exposure_auto and factory.made.exposure == -6.0


def test_macos_gives_no_control_and_says_so(frames):
    cam, _, _ = _camera("avfoundation", frames, settings=CameraSettings(exposure=50.0))
    with cam:
        assert cam.info.settings == {} and cam.info.fourcc == "BGRA"
        assert any("no control of exposure" in n for n in cam.info.notes)
        assert "this camera does not let its exposure be set to 50 through AVFoundation" in cam.info.notes


@pytest.mark.parametrize("profile, unlocked", [("v4l2", ("exposure", "focus")), ("dshow", ("focus",))])
def test_a_camera_that_ignores_settings_is_said_to(frames, tmp_path, profile, unlocked):
    cam, _, _ = _camera(profile, frames, ignore_set=True, settings=CameraSettings(exposure=50.0))
    with cam:
        notes = " ".join(cam.info.notes)
        assert all(f"does not let its {what} be locked" in notes for what in unlocked)
        if profile == "v4l2":
            assert "asked for exposure 50, the camera keeps" in notes
        # frames decoded by the backend (a driver that converts anyway, or DirectShow) are re-encoded once
        assert not cam.info.compressed and "re-encodes each frame" in notes
        got, sink, _ = _record(cam, tmp_path, 5)
    assert sink.recorder.frames_written == 5 and sink.recorder.frames_reencoded == 5


# ---- what is recorded ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("profile", PROFILES)
def test_what_the_camera_sent_is_recorded(frames, tmp_path, profile):
    """V4L2 and Media Foundation (CONVERT_RGB off, a native MJPG type) hand over the camera's JPEG bytes:
    recorded byte for byte. DirectShow and AVFoundation decode: each frame is encoded once."""
    cam, _, _ = _camera(profile, frames, formats=("MJPG", "YUY2") if profile == "msmf" else None)
    own = profile in ("v4l2", "msmf")
    with cam:
        assert cam.info.compressed == own and cam.info.backend == {"v4l2": "V4L2", "dshow": "DirectShow",
                                                                   "msmf": "MSMF", "avfoundation": "AVFoundation"}[
            profile]
        assert cam.info.clock == ("driver" if profile in ("v4l2", "msmf") else "monotonic")
        got, sink, error = _record(cam, tmp_path, 12)
    assert error is None and sink.recorder.frames_reencoded == (0 if own else 12)
    recorded = jpeg_frames(tmp_path / "cam0.avi")
    if own:
        assert recorded == [f.encoded for f in got]  # what the camera sent, byte for byte
        first = frames.index(recorded[0])
        assert recorded == [frames[(first + k) % len(frames)] for k in range(12)]
    _, t = read_timestamps(timestamps_path(tmp_path / "cam0.avi"))
    assert np.allclose(np.diff(t), PERIOD_S, atol=2e-5)


# ---- finding 5: a bad frame is skipped and counted ----------------------------------------------------------
@pytest.mark.parametrize("profile", PROFILES)
def test_an_undecodable_frame_is_skipped_and_counted_as_lost(frames, tmp_path, profile):
    cam, _, factory = _camera(profile, frames, bad_frames={60})  # after the 1.5 s warm-up (45 frames)
    with cam:
        got, sink, error = _record(cam, tmp_path, 30)
        assert error is None and cam.lost_frames == 1
        if profile == "v4l2":  # cap_v4l.cpp hands the broken buffer over; the others drop it upstream
            assert cam.undecodable_frames == 1
    assert sink.recorder.frames_written == 30 and max(np.diff([f.index for f in got])) == 2


def test_a_camera_sending_only_undecodable_frames_is_an_error(frames):
    cam, _, _ = _camera("v4l2", frames, bad_frames=set(range(50, 200)))
    with cam:
        with pytest.raises(CameraError, match="cannot be decoded.*in a row.*reconnect"):
            for _ in range(60):
                cam.read()


# ---- finding 6: V4L2's buffers absorb a reader's hiccups -----------------------------------------------------
def test_v4l2_is_asked_for_its_ten_buffers_so_a_busy_machines_pause_of_the_reader_loses_nothing(frames):
    """Measured on the fake V4L2 device (its driver drops a frame when no buffer is free): a 90 ms pause of the
    reader every 10 frames loses a frame a pause with 1 buffer; a 250 ms pause (a capture thread waiting for a
    core on a busy machine, issue 34) loses frames with V4L2's default of 4 and none with the 10 AnkleCam asks
    for (MAX_V4L_BUFFERS)."""
    for buffers, pause_s, lost in ((None, 0.090, 0), (1, 0.090, 5), (None, 0.250, 0), (4, 0.250, 15)):
        cam, clock, factory = _camera("v4l2", frames)
        with cam:
            if buffers:
                factory.made.set(cv2.CAP_PROP_BUFFERSIZE, buffers)
            assert factory.made.buffer_size == (buffers or 10)
            for n in range(60):
                cam.read()
                if n % 10 == 9:
                    clock.advance(pause_s)
            assert cam.lost_frames == lost, (buffers, pause_s)


# ---- finding 8: errors as OpenCV really reports them ---------------------------------------------------------
@pytest.mark.parametrize("state, said", [("missing", "there is no /dev/video0"),
                                         ("no access", "'video' group"),
                                         ("present", "another program has it")])
def test_a_v4l2_camera_that_will_not_open_says_why_from_its_device_node(frames, monkeypatch, state, said):
    from core.capture import webcam

    monkeypatch.setattr(webcam, "_node_state", lambda path: state)
    monkeypatch.setattr(webcam.platform, "system", lambda: "Linux")
    cam, _, _ = _camera("v4l2", frames, busy=True)  # cap_v4l.cpp: EBUSY closes the device, isOpened() false
    with pytest.raises(CameraError, match=said):
        cam.open()


@pytest.mark.parametrize("profile", PROFILES)
def test_a_camera_that_cannot_be_opened_says_what_to_do(frames, profile):
    cam, _, _ = _camera(profile, frames, busy=True, no_permission=profile == "avfoundation")
    with pytest.raises(CameraError, match="cannot open camera 0"):
        cam.open()


def test_a_v4l2_camera_whose_stream_never_starts_is_the_usb_bandwidth_message(frames):
    cam, _, _ = _camera("v4l2", frames, no_stream=True)  # VIDIOC_STREAMON fails (ENOSPC): the first grab is false
    with pytest.raises(CameraError, match="stream did not start.*No space left on device.*separate USB.*hub"):
        cam.open()


@pytest.mark.parametrize("profile", PROFILES)
def test_a_camera_that_sends_nothing_is_given_up_before_the_capture_thread_stops(frames, profile):
    """V4L2 waits OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT (10 s by default) for a frame; the capture thread's stop
    waits 3 s: the camera sets the timeout to 2 s, and gives up within 3 s on every backend but Media
    Foundation, whose grabFrame waits 10 s and cannot be told otherwise (DirectShow is the default there).
    AVFoundation's opening waits up to 1 s twice itself (startCaptureDevice and setWidthHeight flush a frame)."""
    cam, clock, _ = _camera(profile, frames, silent=True)
    start = clock()
    with pytest.raises(CameraError, match="stream did not start"):
        cam.open()
    assert clock() - start < {"msmf": 10.5, "avfoundation": 5.0}.get(profile, 3.0)


@pytest.mark.parametrize("profile", ["v4l2", "dshow", "avfoundation"])
def test_a_camera_that_stops_sending_mid_trial_is_given_up_within_the_thread_s_stop(frames, tmp_path, profile):
    cam, clock, _ = _camera(profile, frames, stall_at=55, stall_s=30.0)
    with cam:
        got, sink, error = _record(cam, tmp_path, 20)
        last = got[-1].t_capture_s
    assert error is not None and "stopped delivering frames" in str(error) and len(got) >= 5
    assert clock() - last < 3.0 and sink.recorder.frames_written == len(got)


@pytest.mark.parametrize("profile", PROFILES)
def test_a_camera_at_half_rate_is_measured_at_its_rate_not_counted_as_losing_frames(frames, tmp_path, profile):
    cam, _, _ = _camera(profile, frames, rate_divisor=2)
    with cam:
        got, sink, _ = _record(cam, tmp_path, 15)
        assert cam.lost_frames == 0 and cam.measured_fps == pytest.approx(15.0, rel=1e-3)
    assert sink.recorder.frames_written == 15
    assert [f.index for f in got] == list(range(15))


@pytest.mark.parametrize("profile", PROFILES)
def test_a_camera_of_another_size_is_said_and_blocks_measuring(frames, profile):
    cam, _, _ = _camera(profile, frames, size=(320, 240))
    with cam:
        assert "asked for 640x480, the camera gives 320x240" in cam.info.notes
        errors, _ = check_against_calibration(cam.info, (640, 480), 0)
    assert errors and "calibrated at 640x480" in errors[0]


def test_repeated_driver_timestamps_move_to_the_computer_s_clock(frames, tmp_path):
    cam, _, _ = _camera("v4l2", frames, repeat_timestamp_at=55)
    with cam:
        got, sink, _ = _record(cam, tmp_path, 20)
        assert any("repeated a frame timestamp" in n for n in cam.timing_notes)
    t = [f.t_capture_s for f in got]
    assert np.all(np.diff(t) > 0) and sink.recorder.frames_written == 20


@pytest.mark.parametrize("profile", PROFILES)
def test_a_stall_counts_the_lost_frames_and_is_said(frames, tmp_path, profile):
    cam, _, _ = _camera(profile, frames, stall_at=55, stall_s=1.5)
    with cam:
        got, sink, error = _record(cam, tmp_path, 20)
        assert error is None and cam.lost_frames == 45
        assert any("delivered nothing for 1.5 s" in n and "45 frames lost" in n for n in cam.timing_notes)
    index = [f.index for f in got]
    assert max(np.diff(index)) == 46  # the index skips the lost frames, as the recording's sidecar shows
    recorded_index, _ = read_timestamps(timestamps_path(tmp_path / "cam0.avi"))
    assert recorded_index.tolist() == index


@pytest.mark.parametrize("profile", PROFILES)
def test_a_camera_unplugged_mid_trial_keeps_every_frame_it_delivered(frames, tmp_path, profile):
    cam, clock, _ = _camera(profile, frames, vanish_after=70)  # the warm-up's frames, then the rest until pulled
    with cam:
        start = clock()
        got, sink, error = _record(cam, tmp_path, 60)
    assert error is not None and "stopped delivering frames" in str(error) and "reconnect" in str(error)
    assert clock() - start < 3.0 + len(got) * PERIOD_S
    assert len(got) >= 20 and sink.recorder.frames_written == len(got)
    with VideoFileCamera(tmp_path / "cam0.avi") as video:
        assert sum(1 for _ in iter(video.read, None)) == len(got)


# ---- the check ---------------------------------------------------------------------------------------------
def test_the_camera_check_measures_rate_losses_jitter_and_what_could_be_locked(frames):
    from core.capture.webcam import check_camera

    cam, _, _ = _camera("v4l2", frames, rate_divisor=2, stall_at=40, stall_s=0.5)
    check = check_camera(cam, seconds=4.0)
    assert check.fps_measured == pytest.approx(15.0) and check.fps_reported == 30.0
    assert check.lost_frames == 7  # the 0.5 s stall at 15 fps
    assert check.compressed and check.clock == "driver" and check.jitter_ms > 0 and check.backend == "V4L2"
    text = check.text()
    assert "(V4L2): 640x480 MJPG" in text and "measured 15.0 fps" in text and "lost frames 7" in text
    assert "own JPEG frames" in text and "auto exposure 0" in text
    assert "to do: it runs at 15.0 fps instead of 30: give it more light" in text
    assert "to do: it lost 7 frames: try another USB port on another controller" in text


def test_the_check_of_a_directshow_camera_in_yuy2_says_to_use_another_controller(frames):
    from core.capture.webcam import check_camera

    cam, _, _ = _camera("dshow", frames, formats=("YUY2",))
    check = check_camera(cam, seconds=2.0)
    text = check.text()
    assert check.backend == "DirectShow" and check.fourcc == "YUY2" and "(DirectShow): 640x480 YUY2" in text
    assert "to do: it sends uncompressed YUY2: plug each camera into its own USB controller" in text
    assert check.as_dict()["advice"] == list(check.advice)


def test_the_check_of_a_good_camera_has_nothing_to_change(frames):
    from core.capture.webcam import check_camera

    cam, _, _ = _camera("v4l2", frames)
    assert check_camera(cam, seconds=2.0).advice == ("nothing to change",)


def test_cameras_and_cameras_check_say_in_one_clean_line_that_there_is_no_webcam(capsys):
    from app.cli import main

    for argv in (["cameras"], ["cameras", "--check", "--seconds", "1"]):
        assert main(argv) == 0
        out, err = capsys.readouterr()
        assert out.count("\n") == 1 and out.startswith("no webcam found") and err == ""


def test_a_trial_recorded_from_webcams_says_how_it_was_recorded(frames, tmp_path):
    """The trial service keeps each camera's clock, settings and re-encoding with the recording, and the
    analysis puts what matters into the trial's notes."""
    from core.analysis.video_analysis import recording_notes
    from core.study.store import Study
    from core.study.trials import TrialService
    from test_session_study import _cal

    clock = FakeClock()
    passthrough, _, _ = _camera("v4l2", frames, clock=clock)
    stubborn, _, _ = _camera("v4l2", frames, clock=clock, ignore_set=True)
    stubborn.camera_id = 1
    with Study(tmp_path / "study") as study, passthrough, stubborn:
        study.add_subject("S01", 70.0, 1.7)
        service = TrialService(study)
        service.set_calibration(_cal())
        service.arm("S01")
        sinks = service.start_recording([((640, 480), 30.0)] * 2, start_s=0.0,
                                        cameras=[passthrough.info, stubborn.info])
        for _ in range(8):
            for cam, sink in zip((passthrough, stubborn), sinks):
                sink.put(cam.read())
        service.interrupt("test ends the recording")
        folder = Path(service.trial.path)
    notes = recording_notes(folder)
    assert any(n.startswith("camera 1: 8 of 8 frames were re-encoded") for n in notes)
    assert not any(n.startswith("camera 0: ") and "re-encoded" in n for n in notes)
    assert any(n.startswith("camera 1: this camera does not let its exposure be locked") for n in notes)
    recorded = jpeg_frames(folder / "cam0.avi")
    assert len(recorded) == 8 and all(f in frames for f in recorded)  # the camera's own bytes
    (folder / "recording.json").write_text("{not json")  # damaged notes are left out, not trusted
    assert recording_notes(folder) == []


def test_a_video_file_source_hands_over_its_own_jpeg_frames_and_they_are_recorded_unchanged(mjpg_video, frames,
                                                                                           tmp_path):
    with VideoFileCamera(mjpg_video, compressed=True) as source, VideoRecorder(tmp_path / "copy.avi") as rec:
        assert source.info.compressed
        while (frame := source.read()) is not None:
            assert frame.image.shape == (480, 640, 3)
            rec.write(frame)
    assert rec.frames_reencoded == 0
    assert jpeg_frames(tmp_path / "copy.avi") == frames  # byte for byte


def test_a_video_that_is_not_mjpg_has_no_frames_of_its_own_to_hand_over(tmp_path):
    from core.errors import InputError

    path = tmp_path / "x.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"XVID"), 30.0, (64, 48))
    for _ in range(3):
        writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    if not path.exists() or path.stat().st_size == 0:
        pytest.skip("this OpenCV cannot write XVID")
    with pytest.raises(InputError, match="not an MJPG video"):
        VideoFileCamera(path, compressed=True).open()


def test_remembered_settings_are_given_only_on_the_backend_whose_units_they_are_in():
    """An exposure remembered on Linux (0.1 ms steps) means nothing to DirectShow (log2 seconds); values kept
    before the backend was kept with them were in V4L2's units."""
    from PySide6.QtCore import QSettings

    from app.camera_picker import SETTINGS
    from app.camera_settings import remember_settings, remembered_settings

    remember_settings("camera 5", "usb-1.2", CameraSettings(exposure=-6.0, gain=3.0, backend="DirectShow"))
    assert remembered_settings("camera 5", "usb-1.2", backend="DirectShow") == \
        CameraSettings(exposure=-6.0, gain=3.0, backend="DirectShow")
    assert remembered_settings("camera 5", "usb-1.2", backend="V4L2") is None
    old = QSettings(*SETTINGS)
    old.beginGroup("camera_settings/camera 6")
    old.setValue("exposure", 200.0)  # as the dialog kept it before
    old.endGroup()
    old.sync()
    assert remembered_settings("camera 6", backend="V4L2").exposure == 200.0
    assert remembered_settings("camera 6", backend="DirectShow") is None


def test_anklecam_cameras_check_reports_the_backend_the_format_and_what_to_change(frames, monkeypatch, capsys):
    """`anklecam cameras --check` on a Windows machine whose camera gives DirectShow only YUY2 (the fake)."""
    from app.cli import main
    from core.capture import webcam

    clock = FakeClock()
    info = _camera("dshow", frames, formats=("YUY2",))[0]
    with info:
        listed = info.info
    monkeypatch.setattr(webcam, "list_cameras", lambda: [listed])
    monkeypatch.setattr(webcam, "OpenCvCamera", lambda index, k: OpenCvCamera(
        index, k, backend=cv2.CAP_DSHOW, clock=clock,
        capture=device("dshow", frames=frames, clock=clock, formats=("YUY2",))))
    assert main(["cameras"]) == 0
    assert capsys.readouterr().out.startswith("camera 0 (DirectShow): 640x480 at 30 fps (YUY2)")
    assert main(["cameras", "--check", "--seconds", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("camera 0 (DirectShow): 640x480 YUY2")
    assert "to do: it sends uncompressed YUY2: plug each camera into its own USB controller" in out
