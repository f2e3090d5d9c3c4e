"""Refusals that say what is really wrong (issue 15, "unclear messages"): a picture named like a video, a folder
or a device given as a video, a video cut short, cameras whose clocks do not overlap or whose videos cover
different lengths, times in milliseconds, true line numbers, a point id that looks like a comment, a BOM, a
huge image. Each builds the bad input itself and checks the message names the problem."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from core import tables
from core.analysis.video_analysis import analyse_videos, track_video
from core.capture.camera import Frame, VideoRecorder, read_timestamps, timestamps_path
from core.capture.images import read_image
from core.errors import InputError
from core.geometry.calibration_io import Calibration
from core.sim.virtual_lab import paper_cameras


def _calibration():
    return Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()])


def _video(path, n_frames=40, t0_s=100.0, period_s=1 / 30):
    """A short grey MJPG recording with its timestamp sidecar, as the app writes it."""
    rec = VideoRecorder(path)
    image = np.full((480, 640, 3), 90, np.uint8)
    for i in range(n_frames):
        rec.write(Frame(0, i, t0_s + i * period_s, image))
    rec.close()
    return path


def test_a_picture_named_like_a_video_is_refused_as_a_picture(tmp_path):
    fake = tmp_path / "cam0.avi"
    ok, png = cv2.imencode(".png", np.zeros((480, 640, 3), np.uint8))
    fake.write_bytes(png.tobytes())
    with pytest.raises(InputError, match="is a PNG image, not a video"):
        track_video(fake)


def test_a_folder_an_empty_file_and_a_device_are_named_as_such(tmp_path):
    (tmp_path / "trial").mkdir()
    with pytest.raises(InputError, match="is a folder; give the video file inside it"):
        track_video(tmp_path / "trial")
    (tmp_path / "empty.avi").write_bytes(b"")
    with pytest.raises(InputError, match=r"is empty \(0 bytes\)"):
        track_video(tmp_path / "empty.avi")
    with pytest.raises(InputError, match="does not exist"):
        track_video(tmp_path / "missing.avi")
    if __import__("os").path.exists("/dev/null"):
        with pytest.raises(InputError, match="not a regular file"):
            track_video("/dev/null")


def test_a_video_cut_short_is_refused_with_how_far_it_goes(tmp_path):
    video = _video(tmp_path / "cam0.avi", n_frames=60)
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])  # an interrupted copy
    with pytest.raises(InputError, match=r"cut short after \d+ frames: its timestamp file or header lists 60"):
        track_video(video)
    timestamps_path(video).unlink()  # without the sidecar the container's own count tells
    with pytest.raises(InputError, match=r"cut short after \d+ frames"):
        track_video(video)


def test_a_stopped_tracking_ends_before_reading_on_and_refuses_nothing(tmp_path):
    """analyse_videos stops the other cameras' tracking when one video is refused: a stopped track ends where
    it is, without a refusal of its own (the first camera's is the one the user needs)."""
    import threading
    video = _video(tmp_path / "cam0.avi", n_frames=30)
    stop = threading.Event()
    stop.set()
    assert track_video(video, stop=stop).frames == 0
    assert track_video(video, stop=threading.Event()).frames == 30


def test_a_recording_killed_mid_write_is_still_read(tmp_path):
    """The recorder flushes the sidecar per frame; a crash leaves at most the frame being written unlisted in
    the video, and that trial must stay analysable."""
    video = _video(tmp_path / "cam0.avi", n_frames=30)
    with open(timestamps_path(video), "a", encoding="utf-8") as fh:
        fh.write(f"30,{100 + 30 / 30:.6f}\n")  # the row of a frame the video writer never got out
    assert track_video(video).frames == 30


def test_cameras_whose_clocks_do_not_overlap(tmp_path):
    videos = [_video(tmp_path / "cam0.avi", t0_s=100.0), _video(tmp_path / "cam1.avi", t0_s=200.0)]
    with pytest.raises(InputError, match=r"clocks do not overlap \(camera 0 100.00-101.30 s \(40 frames\); "
                                         r"camera 1 200.00-201.30 s"):
        analyse_videos(_calibration(), videos, mass_kg=75.0)


def test_videos_of_different_lengths(tmp_path):
    videos = [_video(tmp_path / "cam0.avi", n_frames=60), _video(tmp_path / "cam1.avi", n_frames=30)]
    with pytest.raises(InputError, match="the videos cover different lengths of time"):
        analyse_videos(_calibration(), videos, mass_kg=75.0)


def test_times_in_milliseconds_are_named(tmp_path):
    path = tmp_path / "cam0.avi.timestamps.csv"
    path.write_text("index,t_capture_s\n" + "".join(f"{i},{1000 + 33.3 * i:.1f}\n" for i in range(10)))
    with pytest.raises(InputError, match="look like milliseconds"):
        read_timestamps(path)


def test_a_timestamp_file_with_a_bom_is_read(tmp_path):
    path = tmp_path / "cam0.avi.timestamps.csv"
    path.write_bytes("\ufeffindex,t_capture_s\r\n0,1.000000\r\n1,1.033333\r\n".encode("utf-8"))
    idx, t = read_timestamps(path)
    assert idx.tolist() == [0, 1] and t.tolist() == [1.0, 1.033333]


def test_an_index_too_large_to_be_a_frame_is_refused_by_its_line(tmp_path):
    path = tmp_path / "cam0.avi.timestamps.csv"
    path.write_text("index,t_capture_s\n0,1.0\n" + "9" * 40 + ",1.1\n")
    with pytest.raises(InputError, match="line 3: 'index' .* is not a whole number"):
        read_timestamps(path)


def test_line_numbers_are_the_files_own(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("# rig A\npoint,X,Y,Z,x,y\n\n# front board\np1,0,0,0,1,1\n\np2,0,0,zero,1,1\n")
    with pytest.raises(InputError, match="line 7: 'Z' = 'zero' is not a number"):
        tables.read_calibration_points(path)


def test_a_point_id_starting_with_hash_is_not_dropped_silently(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("point,X,Y,Z,x,y\np1,0,0,0,1,1\n#5,10,0,0,2,2\np3,0,10,0,3,3\n")
    with pytest.raises(InputError, match="line 3 starts with '#' but holds a whole row"):
        tables.read_calibration_points(path)
    path.write_text("point,X,Y,Z,x,y\np1,0,0,0,1,1\n# a remark\np3,0,10,0,3,3\n")  # a comment stays one
    assert tables.read_calibration_points(path)[0] == ["p1", "p3"]


def _png_header(width, height):
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


def test_a_huge_image_is_refused_before_it_is_decoded(tmp_path):
    """A 20000x20000 PNG compresses to about a megabyte and decodes to 1.2 GB: the header is read first."""
    big = tmp_path / "rig.png"
    big.write_bytes(_png_header(20000, 20000) + b"\x00" * 64)
    with pytest.raises(InputError, match="is 20000x20000 pixels, more than the 50 MP"):
        read_image(big)
    ok, jpg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    data = bytearray(jpg.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", 9000, 9000)  # height, width in the start-of-frame header
    (tmp_path / "rig.jpg").write_bytes(bytes(data))
    with pytest.raises(InputError, match="is 9000x9000 pixels"):
        read_image(tmp_path / "rig.jpg")
    good = tmp_path / "ok.png"
    cv2.imwrite(str(good), np.zeros((48, 64, 3), np.uint8))
    assert read_image(good).shape == (48, 64, 3)
