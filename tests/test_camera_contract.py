"""One contract for every CameraSource: the virtual lab camera, the video file reader, the OpenCV camera."""

from pathlib import Path

import numpy as np
import pytest

from core.capture.camera import CameraSource, VideoFileCamera, VideoRecorder, read_timestamps, timestamps_path
from core.capture.webcam import OpenCvCamera
from core.errors import CameraError, InputError
from core.sim.lab import CameraTiming, VirtualLab, VirtualLabCamera
from core.sim.lab_process import ProcessLabCamera

from fake_capture import BACKENDS, PROFILES, FakeClock, device, jpeg_frames

N_FRAMES = 12


@pytest.fixture(scope="module")
def recorded_video(tmp_path_factory):
    lab = VirtualLab(seed=7)
    path = tmp_path_factory.mktemp("video") / "cam0.avi"
    with VirtualLabCamera(lab, 0) as cam, VideoRecorder(path) as rec:
        for _ in range(N_FRAMES):
            rec.write(cam.read())
    return path


def _sources(kind, video):
    if kind.startswith("webcam-"):  # the UVC class on a webcam of each backend (the fake, from OpenCV's source)
        clock = FakeClock()
        profile = kind.split("-", 1)[1]
        return OpenCvCamera(0, 0, backend=BACKENDS[profile], clock=clock,
                            capture=device(profile, frames=jpeg_frames(video), clock=clock))
    if kind == "virtual":
        return VirtualLabCamera(VirtualLab(seed=7), 0, duration_s=(N_FRAMES - 0.5) / 30.0)
    if kind == "virtual-process":
        return ProcessLabCamera(VirtualLab(seed=7), 0, max_frames=N_FRAMES)
    if kind == "video":
        return VideoFileCamera(video, 0)
    # the UVC class on the fake V4L2 device fed the video's own JPEG frames (no webcam on this machine), on a
    # clock the test owns: on the wall clock a loaded machine's pause between two reads would be a lost frame
    clock = FakeClock()
    return OpenCvCamera(str(video), 0, capture=device(clock=clock), clock=clock)


@pytest.mark.parametrize("kind", ["virtual", pytest.param("virtual-process", marks=pytest.mark.slow), "video", "opencv"]
                         + [f"webcam-{p}" for p in PROFILES])
def test_contract(kind, recorded_video):
    source = _sources(kind, recorded_video)
    assert isinstance(source, CameraSource)
    with pytest.raises(CameraError, match="not open"):
        source.read()
    with source as cam:
        info = cam.info
        assert (info.width, info.height) == (640, 480)
        frames = []
        while (f := cam.read()) is not None:  # a webcam never ends: its first N_FRAMES
            frames.append(f)
            assert len(frames) <= N_FRAMES + 1
            if kind.startswith("webcam-") and len(frames) == N_FRAMES:
                break
    assert len(frames) == N_FRAMES
    assert all(f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8 for f in frames)
    assert all(f.camera_id == 0 for f in frames)
    assert [f.index for f in frames] == list(range(N_FRAMES))
    assert np.all(np.diff([f.t_capture_s for f in frames]) > 0)
    assert source.info is None  # closed by the context manager


def test_video_reader_uses_the_sidecar_timestamps(recorded_video):
    idx, t = read_timestamps(timestamps_path(recorded_video))
    with VideoFileCamera(recorded_video) as cam:
        got = [cam.read().t_capture_s for _ in range(3)]
    assert got == pytest.approx(t[:3].tolist())


def test_video_reader_without_sidecar_uses_the_frame_rate(recorded_video, tmp_path):
    copy = tmp_path / "copy.avi"
    copy.write_bytes(recorded_video.read_bytes())
    with VideoFileCamera(copy) as cam:
        assert "frame rate" in cam.info.notes[0]
        assert [cam.read().t_capture_s for _ in range(3)] == pytest.approx([0.0, 1 / 30, 2 / 30], abs=1e-6)


def test_missing_and_broken_videos_are_refused(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        VideoFileCamera(tmp_path / "nope.avi").open()
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InputError, match="not a video"):
        VideoFileCamera(junk).open()


def test_broken_timestamps_are_refused(recorded_video, tmp_path):
    copy = tmp_path / "c.avi"
    copy.write_bytes(recorded_video.read_bytes())
    timestamps_path(copy).write_text("index,t_capture_s\n0,1.0\n1,0.5\n")
    with pytest.raises(InputError, match="increase"):
        VideoFileCamera(copy).open()
    timestamps_path(copy).write_text("frame,time\n0,1.0\n")
    with pytest.raises(InputError, match="header"):
        VideoFileCamera(copy).open()


def test_absent_webcam_is_a_camera_error():
    with pytest.raises(CameraError, match="cannot open camera 97"):
        OpenCvCamera(97, 0).open()


def test_virtual_camera_failure_and_drops():
    lab = VirtualLab(seed=1, timing=(CameraTiming(drop_probability=0.3), CameraTiming()))
    with VirtualLabCamera(lab, 0, fail_after_frames=5) as cam:
        t = [cam.read().t_capture_s for _ in range(5)]
        with pytest.raises(CameraError, match="stopped delivering"):
            cam.read()
    assert np.max(np.diff(t)) > 1.5 / 30  # at least one exposure was dropped
    with pytest.raises(CameraError, match="no camera 5"):
        VirtualLabCamera(lab, 5)


def test_recorder_refuses_a_wrong_size(tmp_path):
    from core.capture.camera import Frame
    with VideoRecorder(tmp_path / "r.avi") as rec:
        with pytest.raises(CameraError, match="320x240"):
            rec.write(Frame(0, 0, 0.0, np.zeros((240, 320, 3), np.uint8)))


def test_realtime_virtual_camera_paces_to_the_clock():
    lab = VirtualLab(seed=1)
    with VirtualLabCamera(lab, 0, realtime=True) as cam:
        t = [cam.read().t_capture_s for _ in range(4)]
    assert np.median(np.diff(t)) == pytest.approx(1 / 30, abs=0.012)


@pytest.mark.slow
def test_a_recording_cut_off_by_power_loss_is_readable(tmp_path):
    import subprocess
    import sys
    script = ("import os, sys\n"
              "from core.sim.lab import VirtualLab, VirtualLabCamera\n"
              "from core.capture.camera import VideoRecorder\n"
              "with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:\n"
              "    rec = VideoRecorder(sys.argv[1])\n"
              "    for i in range(40):\n"
              "        rec.write(cam.read())\n"
              "    os._exit(0)  # killed: nothing closed, no AVI index written\n")
    path = tmp_path / "cut.avi"
    subprocess.run([sys.executable, "-c", script, str(path)], check=True, cwd=Path(__file__).resolve().parent.parent)
    idx, t = read_timestamps(timestamps_path(path))
    assert len(t) == 40
    with VideoFileCamera(path) as cam:
        frames = []
        while (f := cam.read()) is not None:
            frames.append(f)
    assert len(frames) >= 38 and frames[5].t_capture_s == pytest.approx(t[5])


def _frames_of(n, seed=1):
    with VirtualLabCamera(VirtualLab(seed=seed), 0) as cam:
        return [cam.read() for _ in range(n)]


def test_a_recording_longer_than_an_avi_file_holds_goes_on_in_the_next_part(tmp_path, monkeypatch):
    """AVI 1.0 files end at 2 GB (17-24 min at 30 fps): the recording goes on in cam0.avi.part2 and the video
    reader reads on into it, every frame with its time; the trial's cameras are still its cam*.avi files."""
    from core.capture import avi

    frames = _frames_of(90)
    monkeypatch.setattr(avi, "MAX_AVI_BYTES", 40 * len(frames[0].encoded))  # about 40 frames a file
    path = tmp_path / "cam0.avi"
    with VideoRecorder(path) as rec:
        for f in frames:
            rec.write(f)
    assert rec.parts == 3 and rec.frames_written == 90
    assert (tmp_path / "cam0.avi.part2").is_file() and sorted(p.name for p in tmp_path.glob("cam*.avi")) == \
        ["cam0.avi"]
    with VideoFileCamera(path) as cam:
        back = list(iter(cam.read, None))
    assert len(back) == 90 and [f.index for f in back] == [f.index for f in frames]
    assert [f.t_capture_s for f in back] == pytest.approx([f.t_capture_s for f in frames], abs=1e-6)
    assert all(np.abs(a.image.astype(int) - b.image).mean() < 3 for a, b in zip(back, frames))


def test_a_recording_that_would_fill_too_many_parts_is_stopped_with_the_frames_it_has(tmp_path, monkeypatch):
    from core.capture import avi, camera

    frames = _frames_of(12)
    monkeypatch.setattr(avi, "MAX_AVI_BYTES", 5 * len(frames[0].encoded))
    monkeypatch.setattr(camera, "MAX_VIDEO_PARTS", 2)
    path = tmp_path / "cam0.avi"
    with VideoRecorder(path) as rec:
        with pytest.raises(CameraError, match="fills 2 files of 2 GB; stop it"):
            for f in frames:
                rec.write(f)
    with VideoFileCamera(path) as cam:
        assert len(list(iter(cam.read, None))) == rec.frames_written < 12 and rec.parts == 2


def test_a_disk_that_cannot_sync_is_said_by_name(tmp_path, monkeypatch):
    import errno
    import os

    def failing(fd):
        raise OSError(errno.EIO, "Input/output error")

    rec = VideoRecorder(tmp_path / "cam0.avi")
    rec.write(_frames_of(1)[0])
    monkeypatch.setattr(os, "fsync", failing)
    with pytest.raises(InputError, match="cannot finish the video .*cam0.avi: Input/output error"):
        rec.close()


def test_a_recording_is_synced_to_the_disk_when_it_ends(tmp_path, monkeypatch):
    """Flushed is not on the disk: a power cut after the trial could lose the tail. The video and its
    timestamps are synced at close (and every SYNC_EVERY_FRAMES frames while recording)."""
    import os

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")),
                                                 real_fsync(fd))[1])
    path = tmp_path / "cam0.avi"
    with VideoRecorder(path) as rec:
        for f in _frames_of(5):
            rec.write(f)
    assert str(path) in synced and str(timestamps_path(path)) in synced and str(tmp_path) in synced


@pytest.mark.slow
def test_process_camera_follows_the_lab_and_counts_what_a_slow_reader_loses():
    import time

    lab = VirtualLab(seed=3)
    rig_view = lab._rig_image(0).astype(float)
    with ProcessLabCamera(lab, 0) as cam:
        first = cam.read()
        assert np.abs(first.image.astype(float) - rig_view).mean() > 10  # the subject scene
        lab.set_scene("rig")  # forwarded to the rendering process; frames already buffered come first
        diffs = [np.abs(cam.read().image.astype(float) - rig_view).mean() for _ in range(8)]
        assert diffs[-1] < 6  # sensor noise and JPEG only
        lost_before = cam.frames_lost
        before = cam.read()
        # a reader stalled for 45 frame periods: the driver keeps only the newest 10 (a renderer starved by a busy
        # machine renders half of them or more: at 0.8 s, 7 were lost under 4 test workers)
        time.sleep(1.5)
        after = cam.read()
        lost = cam.frames_lost - lost_before
        assert lost >= 8
        assert after.index == before.index + 1
        # the frame after the stall is the newest kept, not the next one: the lost frames lie between the two,
        # each an exposure apart at least (a renderer starved by a busy machine skips exposures, never adds any)
        assert after.t_capture_s - before.t_capture_s >= (lost + 1) / cam.info.fps - 1e-3
        process = cam._process
    assert not process.is_alive()


@pytest.mark.slow
def test_the_first_frame_of_a_new_scene_may_take_longer_than_a_frame(monkeypatch):
    """The rendering process draws the rig's still image when the scene changes to it (about 1.4 s of CPU):
    that frame is waited for, not taken for a dead camera, however short the wait for an ordinary frame."""
    from core.sim import lab_process

    monkeypatch.setattr(lab_process, "FRAME_TIMEOUT_S", 0.7)
    lab = VirtualLab(seed=3)
    with ProcessLabCamera(lab, 0) as cam:
        cam.read()
        lab.set_scene("rig")
        for _ in range(40):  # the subject's frames already rendered, then the rig's
            cam.read()
        lab.set_scene("subject")  # the room was rendered before the camera said it was ready: no wait
        for _ in range(40):
            cam.read()


@pytest.mark.slow
def test_process_camera_whose_renderer_dies_is_a_camera_error():
    lab = VirtualLab(seed=3)
    cam = ProcessLabCamera(lab, 1)
    cam.open()
    try:
        cam.read()
        cam._process.kill()
        cam._process.join(5)
        with pytest.raises(CameraError, match="virtual camera 1.*reconnect"):
            for _ in range(20):  # the frames already in the pipe come first
                cam.read()
    finally:
        cam.close()
    assert cam.info is None


def test_a_new_virtual_trial_starts_at_its_origin_in_every_copy_of_the_lab():
    import pickle

    lab = VirtualLab(seed=2)
    before = lab.theta_at([9.0, 9.9])
    copy = pickle.loads(pickle.dumps(lab))  # as a rendering process holds it
    lab.start_trial(10.0)
    copy.start_trial(10.0)  # forwarded late: the copy heard of it only now, yet shows the same scene
    for view in (lab, copy):
        np.testing.assert_array_equal(view.theta_at([9.0, 9.9]), before)  # the old trial, up to the origin
        np.testing.assert_array_equal(view.theta_at([10.0, 13.0]), lab.motion.theta_at([0.0, 3.0]))
    lab.start_trial(5.0)  # a start before a scheduled one replaces it
    np.testing.assert_array_equal(lab.theta_at([13.0]), lab.motion.theta_at([8.0]))
