"""One contract for every CameraSource: the virtual lab camera, the video file reader, the OpenCV camera."""

from pathlib import Path

import numpy as np
import pytest

from core.camera import (CameraSource, OpenCvCamera, VideoFileCamera, VideoRecorder, read_timestamps,
                         timestamps_path)
from core.errors import CameraError, InputError
from core.lab import CameraTiming, VirtualLab, VirtualLabCamera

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
    if kind == "virtual":
        return VirtualLabCamera(VirtualLab(seed=7), 0, duration_s=(N_FRAMES - 0.5) / 30.0)
    if kind == "video":
        return VideoFileCamera(video, 0)
    return OpenCvCamera(str(video), 0)  # the UVC class, fed a file: no webcam on this machine


@pytest.mark.parametrize("kind", ["virtual", "video", "opencv"])
def test_contract(kind, recorded_video):
    source = _sources(kind, recorded_video)
    assert isinstance(source, CameraSource)
    with pytest.raises(CameraError, match="not open"):
        source.read()
    with source as cam:
        info = cam.info
        assert (info.width, info.height) == (640, 480)
        frames = []
        while (f := cam.read()) is not None:
            frames.append(f)
            assert len(frames) <= N_FRAMES + 1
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
    from core.camera import Frame
    with VideoRecorder(tmp_path / "r.avi") as rec:
        with pytest.raises(CameraError, match="320x240"):
            rec.write(Frame(0, 0, 0.0, np.zeros((240, 320, 3), np.uint8)))


def test_realtime_virtual_camera_paces_to_the_clock():
    lab = VirtualLab(seed=1)
    with VirtualLabCamera(lab, 0, realtime=True) as cam:
        t = [cam.read().t_capture_s for _ in range(4)]
    assert np.median(np.diff(t)) == pytest.approx(1 / 30, abs=0.012)


def test_a_recording_cut_off_by_power_loss_is_readable(tmp_path):
    import subprocess
    import sys
    script = ("import os, sys\n"
              "from core.lab import VirtualLab, VirtualLabCamera\n"
              "from core.camera import VideoRecorder\n"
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
