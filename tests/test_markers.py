"""Green marker detection and tracking, on virtual-lab frames and on a real webcam frame."""

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.sim.lab import Faults, Hidden, SubjectSpec, VirtualLab, VirtualLabCamera
from core.markers.detection import (Blob, DetectorSettings, HsvRange, MarkerTracker, detect_markers, green_mask,
                          tune_from_click)


def _run(lab, cam_index, frames, tracker=None):
    tracker = tracker or MarkerTracker()
    out = []
    with VirtualLabCamera(lab, cam_index) as cam:
        for _ in range(frames):
            f = cam.read()
            fix = tracker.update(detect_markers(f.image))
            out.append((fix, lab.true_marker_pixels(cam_index, cam.exposure_time(f.t_capture_s)), f))
    return out


def _errors(lab):
    errors = []
    for k in range(2):
        for fix, true, _ in _run(lab, k, 150):  # quiet stance, push, hold, release
            assert fix.seen == (True, True)
            errors.append(fix.positions - true)
    return np.array(errors)  # (frames, marker, xy)


@pytest.mark.slow
def test_centroids_within_a_tenth_of_a_pixel_on_the_virtual_lab():
    e = _errors(VirtualLab(subject=SubjectSpec(sway_deg=225.0), seed=2))  # facing: markers over the body
    assert np.sqrt(np.mean(e ** 2)) < 0.1


@pytest.mark.slow
def test_side_view_centroid_scatter():
    # seen side-on the COG marker sits on the body's outline (half over the trunk, half over the wall): a
    # steady bias of about 0.1 px remains (0.18 px when the background behind it was inpainted by Telea's
    # method), the frame-to-frame scatter stays small
    e = _errors(VirtualLab(subject=SubjectSpec(sway_deg=135.0), seed=2))
    scatter = e - e.mean(axis=0)
    assert np.sqrt(np.mean(scatter ** 2)) < 0.06
    assert np.abs(e.mean(axis=0)).max() < 0.13


@pytest.mark.realdata
def test_real_webcam_frame_has_one_green_blob_on_the_lime_patch(realdata):
    img = cv2.imread(str(realdata / "easy-mocap-colour-markers" / "in_640x480.png"))
    blobs = detect_markers(img)
    assert len(blobs) == 1
    assert np.hypot(blobs[0].x - 157.9, blobs[0].y - 360.4) < 4.0
    assert blobs[0].area_px > 10000
    # nothing on the yellow, cyan, red or pink patches
    mask = green_mask(img)
    for x, y in ((160.6, 213.5), (276.4, 167.1), (417.4, 230.3), (477.4, 308.7)):
        patch = mask[int(y) - 15:int(y) + 15, int(x) - 15:int(x) + 15]
        assert patch.mean() < 0.02 * 255


def test_tune_from_click_finds_the_same_blob(realdata):
    img = cv2.imread(str(realdata / "easy-mocap-colour-markers" / "in_640x480.png"))
    hsv = tune_from_click(img, 150, 370)
    blobs = detect_markers(img, DetectorSettings(hsv=hsv))
    assert np.hypot(blobs[0].x - 157.9, blobs[0].y - 360.4) < 6.0
    with pytest.raises(InputError, match="not a coloured marker"):
        tune_from_click(img, 300, 420)  # the dark clothing
    with pytest.raises(InputError, match="outside"):
        tune_from_click(img, 700, 10)


def test_a_stray_green_object_and_a_hidden_marker_do_not_swap_identities():
    faults = Faults(stray_green_mm=(-300.0, 500.0, 900.0),
                    hidden=(Hidden(camera=0, marker="cog", t0_s=0.5, t1_s=0.7),))
    lab = VirtualLab(faults=faults, seed=4)
    results = _run(lab, 0, 60)
    hidden_frames = 0
    for fix, true, f in results:
        if fix.seen[1]:
            assert np.linalg.norm(fix.positions[1] - true[1]) < 0.5
        else:
            hidden_frames += 1
        assert np.linalg.norm(fix.positions[0] - true[0]) < 0.5
        assert fix.candidates >= 2  # the stray ball is detected, and ignored
    assert 5 <= hidden_frames <= 7


def test_swapped_detection_order_keeps_identities():
    tracker = MarkerTracker()
    ankle, cog = Blob(300, 400, 80, (295, 395, 10, 10), 0.8, 1.0), Blob(310, 150, 80, (305, 145, 10, 10), 0.8, 1.0)
    first = tracker.update([ankle, cog])
    again = tracker.update([Blob(311, 151, 80, (306, 146, 10, 10), 0.8, 1.0), Blob(301, 400, 80, (296, 395, 10, 10),
                                                                                    0.8, 1.0)])
    assert first.positions[0, 1] == 400 and again.positions[0, 0] == 301 and again.positions[1, 1] == 151


def test_tracker_waits_for_a_standing_pair():
    tracker = MarkerTracker()
    side_by_side = [Blob(100, 200, 80, (95, 195, 10, 10), 0.8, 1.0), Blob(300, 205, 80, (295, 200, 10, 10), 0.8, 1.0)]
    fix = tracker.update(side_by_side)
    assert fix.seen == (False, False) and not tracker.initialised


def test_bad_images_and_ranges_are_refused():
    with pytest.raises(InputError, match="uint8 BGR"):
        detect_markers(np.zeros((480, 640), np.uint8))
    with pytest.raises(InputError, match="HSV range"):
        HsvRange(h_lo=90, h_hi=30)


def test_roi_limits_the_search():
    lab = VirtualLab(seed=1)
    with VirtualLabCamera(lab, 0) as cam:
        img = cam.read().image
    everything = detect_markers(img)
    lower = detect_markers(img, roi=(0, 300, 640, 180))
    assert len(everything) == 2 and len(lower) == 1
    assert lower[0].y == pytest.approx(max(b.y for b in everything), abs=0.2)
