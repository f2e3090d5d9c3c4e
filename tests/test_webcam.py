"""Real webcams as a lab instrument (issue 14), without a webcam: OpenCvCamera on a fake capture device that
behaves as cv2.VideoCapture does on a V4L2 webcam (tests/fake_capture.py), checked by the same contract as
cv2.VideoCapture itself on a file. Each quirk of real webcams gives its clinician-facing message, and no frame
that was delivered is missing from the recording."""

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

from fake_capture import EBUSY, ENOSPC, FakeCapture, FakeClock, device, jpeg_frames

N_FRAMES = 20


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


def _capture_contract(cap, n_frames):
    """What AnkleCam relies on from a capture device opened on a file."""
    assert cap.isOpened()
    assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (640, 480)
    images = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        images.append(image)
        assert len(images) <= n_frames
    cap.release()
    assert not cap.isOpened()
    return images


def test_the_fake_device_reads_a_file_as_cv2_videocapture_does(mjpg_video):
    real = _capture_contract(cv2.VideoCapture(str(mjpg_video)), N_FRAMES)
    fake = _capture_contract(FakeCapture(str(mjpg_video)), N_FRAMES)
    assert len(real) == len(fake) == N_FRAMES
    assert all(a.shape == b.shape == (480, 640, 3) and np.abs(a.astype(int) - b).mean() < 1.0
               for a, b in zip(real, fake))


def _camera(frames, clock=None, **quirks):
    clock = clock or FakeClock()
    return OpenCvCamera(0, 0, capture=device(frames=frames, clock=clock, **quirks), clock=clock), clock


def _record(cam, tmp_path, n, name="cam0.avi"):
    """Read n frames (or until the camera fails) through a recording sink; (frames read, sink, error)."""
    sink = RecordingSink(tmp_path / name, (cam.info.width, cam.info.height), 30.0)
    got, error = [], None
    try:
        for _ in range(n):
            frame = cam.read()
            got.append(frame)
            sink.put(frame)
    except CameraError as exc:
        error = exc
    sink.close()
    return got, sink, error


def test_the_camera_s_own_jpeg_bytes_are_recorded_byte_for_byte(frames, tmp_path):
    cam, _ = _camera(frames)
    with cam:
        info = cam.info
        assert info.compressed and info.clock == "driver" and info.fourcc == "MJPG"
        assert not any("re-encodes" in n for n in info.notes)
        got, sink, error = _record(cam, tmp_path, 12)
    assert error is None and sink.recorder.frames_reencoded == 0
    recorded = jpeg_frames(tmp_path / "cam0.avi")
    assert recorded == [f.encoded for f in got]  # what the camera sent, byte for byte
    first = frames.index(recorded[0])  # after the frames thrown away while the exposure settled (0.5 s)
    assert first >= 14 and recorded == [frames[(first + k) % len(frames)] for k in range(12)]
    _, t = read_timestamps(timestamps_path(tmp_path / "cam0.avi"))
    assert np.allclose(np.diff(t), 1 / 30, atol=2e-6)  # the driver's stamps, not the moment Python grabbed
    # the settings were locked and read back
    assert info.settings["auto exposure"] == 1.0 and info.settings["autofocus"] == 0.0
    assert info.settings["auto white balance"] == 0.0


def test_given_exposure_gain_and_focus_are_set_and_read_back(frames):
    clock = FakeClock()
    cam = OpenCvCamera(0, 0, capture=device(frames=frames, clock=clock), clock=clock,
                       settings=CameraSettings(exposure=50.0, gain=4.0, focus=0.0))
    with cam:
        assert (cam.info.settings["exposure"], cam.info.settings["gain"], cam.info.settings["focus"]) == (50, 4, 0)
        assert cam.info.notes == ()


def test_a_camera_that_ignores_settings_is_said_to(frames, tmp_path):
    clock = FakeClock()
    cam = OpenCvCamera(0, 0, capture=device(frames=frames, clock=clock, ignore_set=True), clock=clock,
                       settings=CameraSettings(exposure=50.0))
    with cam:
        notes = " ".join(cam.info.notes)
        assert "does not let its exposure be locked" in notes and "does not let its focus be locked" in notes
        assert "asked for exposure 50, the camera keeps 166" in notes
        # CONVERT_RGB could not be turned off either: frames are decoded by the backend and re-encoded once
        assert not cam.info.compressed and "re-encodes each frame" in notes
        got, sink, _ = _record(cam, tmp_path, 5)
    assert sink.recorder.frames_written == 5 and sink.recorder.frames_reencoded == 5


def test_a_camera_of_another_size_is_said_and_blocks_measuring(frames):
    cam, _ = _camera(frames, size=(320, 240))
    with cam:
        assert "asked for 640x480, the camera gives 320x240" in cam.info.notes
        errors, _ = check_against_calibration(cam.info, (640, 480), 0)
    assert errors and "calibrated at 640x480" in errors[0]


def test_a_camera_at_half_rate_is_measured_at_its_rate_not_counted_as_losing_frames(frames, tmp_path):
    cam, _ = _camera(frames, rate_divisor=2)
    with cam:
        got, sink, _ = _record(cam, tmp_path, 15)
        assert cam.lost_frames == 0 and cam.measured_fps == pytest.approx(15.0)
    assert sink.recorder.frames_written == 15
    assert [f.index for f in got] == list(range(15))


@pytest.mark.parametrize("code, said", [(ENOSPC, "USB bandwidth"), (EBUSY, "in use by another program")])
def test_a_device_that_cannot_be_opened_says_what_to_do(frames, code, said):
    cam, _ = _camera(frames, open_errno=code)
    with pytest.raises(CameraError, match=said) as err:
        cam.open()
    if code == ENOSPC:
        assert "separate USB controllers" in str(err.value)


def test_a_camera_whose_stream_never_starts_is_the_usb_bandwidth_message(frames):
    cam, _ = _camera(frames, no_stream=True)
    with pytest.raises(CameraError, match="stream did not start.*No space left on device.*separate USB"):
        cam.open()


def test_repeated_driver_timestamps_move_to_the_computer_s_clock(frames, tmp_path):
    cam, _ = _camera(frames, repeat_timestamp_at=25)
    with cam:
        got, sink, _ = _record(cam, tmp_path, 20)
        assert any("repeated a frame timestamp" in n for n in cam.timing_notes)
    t = [f.t_capture_s for f in got]
    assert np.all(np.diff(t) > 0) and sink.recorder.frames_written == 20


def test_a_two_second_stall_counts_the_lost_frames_and_is_said(frames, tmp_path):
    cam, _ = _camera(frames, stall_at=25, stall_s=2.0)
    with cam:
        got, sink, _ = _record(cam, tmp_path, 20)
        assert cam.lost_frames == 60
        assert any("delivered nothing for 2.0 s" in n and "60 frames lost" in n for n in cam.timing_notes)
    index = [f.index for f in got]
    assert max(np.diff(index)) == 61  # the index skips the lost frames, as the recording's sidecar shows
    recorded_index, _ = read_timestamps(timestamps_path(tmp_path / "cam0.avi"))
    assert recorded_index.tolist() == index


def test_a_camera_unplugged_mid_trial_keeps_every_frame_it_delivered(frames, tmp_path):
    cam, _ = _camera(frames, vanish_after=40)  # the warm-up's frames, then the rest until it is pulled out
    with cam:
        got, sink, error = _record(cam, tmp_path, 60)
    assert error is not None and "stopped delivering frames" in str(error) and "reconnect" in str(error)
    assert len(got) >= 20 and sink.recorder.frames_written == len(got)
    with VideoFileCamera(tmp_path / "cam0.avi") as video:
        assert sum(1 for _ in iter(video.read, None)) == len(got)


def test_the_camera_check_measures_rate_losses_jitter_and_what_could_be_locked(frames):
    from core.capture.webcam import check_camera

    clock = FakeClock()
    cam = OpenCvCamera(0, 0, capture=device(frames=frames, clock=clock, rate_divisor=2, stall_at=40, stall_s=0.5),
                       clock=clock)
    check = check_camera(cam, seconds=4.0)
    assert check.fps_measured == pytest.approx(15.0) and check.fps_reported == 30.0
    assert check.lost_frames == 7  # the 0.5 s stall at 15 fps
    assert check.compressed and check.clock == "driver" and check.jitter_ms > 0
    text = check.text()
    assert "measured 15.0 fps" in text and "lost frames 7" in text and "own JPEG frames" in text
    assert "auto exposure 1" in text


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
    passthrough = OpenCvCamera(0, 0, capture=device(frames=frames, clock=clock), clock=clock)
    stubborn = OpenCvCamera(1, 1, capture=device(frames=frames, clock=clock, ignore_set=True), clock=clock)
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
        folder = Path(service.trial["path"])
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
