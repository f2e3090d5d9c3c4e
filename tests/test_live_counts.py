"""What each camera really delivers, counted live from its frames' timestamps (issue 34, item 1): the rate,
the frames lost by the camera and by this computer, and the warning said at once during a recording, with
the cause the app can tell."""

import numpy as np

from core.sway.live import LOSS_WARNING_SHARE, FrameTally, loss_warning


def _feed(tally, t_s, *, lost_in_processing=None, processed=None):
    for i, t in enumerate(t_s):
        tally.add(t, processed=True if processed is None else processed[i],
                  lost_in_processing_total=0 if lost_in_processing is None else lost_in_processing[i])


def test_gaps_in_the_timestamps_count_lost_frames_and_the_rate_is_what_was_delivered():
    tally = FrameTally(30.0)
    t = 100.0 + np.arange(300) / 30.0
    kept = np.ones(t.size, bool)
    kept[230:233] = False  # three frames never delivered
    kept[250] = False
    _feed(tally, t[kept])
    counts = tally.counts()
    assert counts.lost_by_camera == 4 and counts.lost_in_processing == 0
    assert counts.expected == 90  # the last 3 s at 30 frames/s
    assert abs(counts.delivered_fps - 86 / 3.0) < 0.5
    assert counts.processed_fps == counts.delivered_fps


def test_a_camera_that_runs_slow_is_not_said_to_lose_frames():
    tally = FrameTally(30.0)  # asked for 30, delivers 15 (a webcam in dim light)
    _feed(tally, 5.0 + np.arange(120) / 15.0)
    counts = tally.counts()
    assert counts.lost == 0 and abs(counts.delivered_fps - 15.0) < 0.1


def test_frames_the_source_lost_for_being_read_late_are_this_computers_and_the_rest_the_cameras():
    tally = FrameTally(30.0)
    t = np.arange(150) / 30.0
    kept = np.ones(t.size, bool)
    kept[60:66] = False  # six missing: the source says four were its buffers overflowing
    kept[100:102] = False
    source_lost = np.cumsum(np.isin(np.arange(t.size), [66]) * 4)
    tally.start(0.0)
    _feed(tally, t[kept], lost_in_processing=source_lost[kept])
    counts = tally.counts()
    assert counts.lost_in_processing_since_start == 4 and counts.lost_by_camera_since_start == 4
    assert counts.expected_since_start == 150


def test_markers_left_out_when_behind_lower_the_measured_rate_not_the_delivered():
    tally = FrameTally(30.0)
    t = np.arange(120) / 30.0
    _feed(tally, t, processed=np.arange(t.size) % 2 == 0)
    counts = tally.counts()
    assert abs(counts.delivered_fps - 30.0) < 0.2 and abs(counts.processed_fps - 15.0) < 0.5 and counts.lost == 0


def test_the_warning_names_the_share_lost_its_cause_and_what_to_do():
    def counts(lost_camera, lost_processing, *, simulated=False, frames=300):
        tally = FrameTally(30.0, simulated=simulated)
        t = np.arange(frames) / 30.0
        kept = np.ones(frames, bool)
        kept[10:10 + lost_camera + lost_processing] = False
        processing = np.where(np.arange(frames) >= 10 + lost_camera + lost_processing, lost_processing, 0)
        tally.start(0.0)
        _feed(tally, t[kept], lost_in_processing=processing[kept])
        return tally.counts()

    assert loss_warning(1, counts(3, 0)) == ""  # 1 % is no reason to stop
    busy = loss_warning(1, counts(0, 30))
    assert busy.startswith("Camera 1 has lost 10 % of this trial's frames") and "computer is too busy" in busy
    assert "press Stop and repeat trial" in busy
    camera = loss_warning(0, counts(30, 0))
    assert "the camera itself sent too few" in camera and "USB" in camera and "light" in camera
    simulated = loss_warning(0, counts(30, 0, simulated=True))
    assert "the simulated camera drops frames itself" in simulated
    # the recorder's queue overflowing is this computer's too, though the timestamps do not show it
    assert "too busy" in loss_warning(0, counts(0, 0), not_recorded=int(0.06 * 300))
    assert loss_warning(0, counts(0, 5, frames=15)) == ""  # too few frames yet to judge
    assert LOSS_WARNING_SHARE == 0.05
