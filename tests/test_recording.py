"""Recording under faults: a full disk stops writing cleanly and keeps what was written."""

import errno
import os
import sys
import threading
import time

import pytest

from core.study.recording import RecordingSink
from core.capture.camera import VideoFileCamera
from core.errors import InputError
from core.sim.lab import VirtualLab, VirtualLabCamera


def test_disk_full_while_recording_keeps_the_frames_written(tmp_path, monkeypatch):
    sink = RecordingSink(tmp_path / "cam0.avi", (640, 480), 30.0)
    real_write = sink.recorder.write
    calls = {"n": 0}

    def write(frame):
        calls["n"] += 1
        if calls["n"] > 20:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(frame)

    monkeypatch.setattr(sink.recorder, "write", write)
    with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:
        for _ in range(30):
            sink.put(cam.read())
    written = sink.close()
    assert written == 20 and "No space left" in sink.error
    with VideoFileCamera(tmp_path / "cam0.avi") as cam:
        n = 0
        while cam.read() is not None:
            n += 1
    assert n == 20


def test_frames_stamped_before_record_was_pressed_are_not_part_of_the_trial(tmp_path):
    with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:
        frames = [cam.read() for _ in range(10)]
    sink = RecordingSink(tmp_path / "c.avi", (640, 480), 30.0, start_s=frames[4].t_capture_s)
    for f in frames:
        sink.put(f)
    assert sink.close() == 6 and sink.dropped == 0
    with VideoFileCamera(tmp_path / "c.avi") as cam:
        first = cam.read()
    assert first.t_capture_s == pytest.approx(frames[4].t_capture_s, abs=1e-6)


def test_a_full_queue_drops_and_counts(tmp_path, monkeypatch):
    import threading
    gate = threading.Event()
    sink = RecordingSink(tmp_path / "c.avi", (640, 480), 30.0, capacity=3)
    real_write = sink.recorder.write
    monkeypatch.setattr(sink.recorder, "write", lambda f: (gate.wait(), real_write(f)))
    with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:
        for _ in range(10):
            sink.put(cam.read())
    gate.set()
    written = sink.close()
    assert sink.dropped >= 6 and written + sink.dropped == 10


def test_unwritable_recording_folder_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot create the folder"):
        RecordingSink(blocker / "cam0.avi", (640, 480), 30.0)


@pytest.mark.skipif(sys.platform != "linux", reason="per-thread nice values are Linux's")
def test_the_writer_thread_alone_yields_the_cpu(tmp_path):
    from core.study.recording import WRITER_NICENESS

    def niceness(tid):
        return os.getpriority(os.PRIO_PROCESS, tid)

    main_before = niceness(threading.get_native_id())
    sink = RecordingSink(tmp_path / "c.avi", (640, 480), 30.0)
    wanted = min(19, main_before + WRITER_NICENESS)
    deadline = time.monotonic() + 5.0
    while niceness(sink._thread.native_id) != wanted and time.monotonic() < deadline:
        time.sleep(0.01)
    writer = niceness(sink._thread.native_id)
    sink.close()
    assert writer == wanted
    assert niceness(threading.get_native_id()) == main_before


@pytest.mark.parametrize("in_a_process", [False, True])
@pytest.mark.slow
def test_the_virtual_cameras_hand_over_their_jpeg_and_the_recorder_keeps_it(tmp_path, in_a_process):
    """Like an MJPG webcam, a virtual camera's frame carries the JPEG its image was decoded from, and the
    recording holds those bytes as they came: nothing is encoded a second time (which cost the app a JPEG
    encode per frame and camera while recording, and the recording a second generation of JPEG loss)."""
    import cv2
    import numpy as np

    from core.capture.camera import VideoRecorder
    from core.sim.lab_process import ProcessLabCamera

    lab = VirtualLab(seed=1)
    camera = ProcessLabCamera(lab, 0, max_frames=4) if in_a_process else VirtualLabCamera(lab, 0, duration_s=0.12)
    frames = []
    with camera as cam, VideoRecorder(tmp_path / "cam0.avi", fps=30.0) as rec:
        while (frame := cam.read()) is not None:
            frames.append(frame)
            rec.write(frame)
    assert len(frames) >= 3 and rec.frames_reencoded == 0 and rec.frames_written == len(frames)
    for frame in frames:
        decoded = cv2.imdecode(np.frombuffer(frame.encoded, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(decoded, frame.image)
    with VideoFileCamera(tmp_path / "cam0.avi", compressed=True) as video:
        stored = [f.encoded for f in iter(video.read, None)]
    assert stored == [f.encoded for f in frames]


def test_markers_left_out_by_a_capture_thread_behind_are_found_by_the_writer(tmp_path):
    """Issue 34, item 2: a capture thread behind its camera records a frame without finding its markers; the
    writer finds them (on its low-priority thread), so the marker log still holds every frame and the
    analysis need not track the videos again. Without a detector those frames are counted as unfixed."""
    import numpy as np

    from core.analysis.video_analysis import marker_log_path, read_marker_log
    from core.markers.detection import MarkerTracker, detect_and_track

    with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:
        frames = [cam.read() for _ in range(8)]
    live = MarkerTracker()
    writer = MarkerTracker()
    sink = RecordingSink(tmp_path / "c.avi", (640, 480), 30.0, detect=lambda image: detect_and_track(image, writer))
    for k, f in enumerate(frames):
        sink.put(f, detect_and_track(f.image, live) if k % 2 == 0 else None)  # every other one left out
    assert sink.close() == 8 and sink.deferred == 4 and sink.unfixed == 0
    track = read_marker_log(marker_log_path(tmp_path / "c.avi"), 0)
    assert track.frames == 8 and np.isfinite(track.positions).all()
    bare = RecordingSink(tmp_path / "d.avi", (640, 480), 30.0)
    for f in frames:
        bare.put(f, None)
    assert bare.close() == 8 and bare.unfixed == 8 and bare.deferred == 0


def test_a_writer_behind_leaves_marker_finding_to_the_analysis_and_never_drops_a_frame(tmp_path):
    """Issue 34, item 2, with two CPU hogs: a writer whose marker finding is slow (starved) left frames to drop
    once its queue filled; it now finds markers only while the queue has room, so every frame is recorded and
    the ones it left out are counted unfixed (the analysis then tracks the videos)."""
    import time
    from dataclasses import replace

    with VirtualLabCamera(VirtualLab(seed=1), 0) as cam:
        frames = [cam.read() for _ in range(4)]

    from core.markers.detection import MarkerTracker, detect_and_track

    tracker = MarkerTracker()

    def slow_detect(image):
        time.sleep(0.04)  # a starved writer: 40 ms a frame, where frames come every 5 ms
        return detect_and_track(image, tracker)

    sink = RecordingSink(tmp_path / "c.avi", (640, 480), 30.0, capacity=30, detect=slow_detect)
    for n in range(80):
        f = frames[n % 4]
        sink.put(replace(f, index=n, t_capture_s=f.t_capture_s + n / 30.0), None)
        time.sleep(0.005)  # the camera's pace
    assert sink.close() == 80 and sink.dropped == 0
    assert 0 < sink.deferred and 0 < sink.unfixed and sink.deferred + sink.unfixed == 80
