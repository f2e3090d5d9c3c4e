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
    # method), the frame-to-frame scatter stays small: 0.05 px with the channels weighted equally, 0.065 px since
    # the channel where the trunk and the wall differ counts less (issue 37: that weighting halved the error of a
    # marker at the end of a limb, test_centroid_of_a_marker_at_the_end_of_a_limb, and lowered the bias here)
    e = _errors(VirtualLab(subject=SubjectSpec(sway_deg=135.0), seed=2))
    scatter = e - e.mean(axis=0)
    assert np.sqrt(np.mean(scatter ** 2)) < 0.075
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


def _limb_end_markers(seed: int, n: int, *, jpeg: bool):
    """n renders of one sphere marker at the end of a limb (a thick line of another colour ending at its centre),
    drawn by the independent scene generator (tests/independent_scenes.py: each pixel's share of rays meeting
    the sphere) for one of its cameras, at a random place, over a plain background of a random not-green colour,
    optical blur, white noise and (jpeg) MJPG at quality 60-90. Yields (image, true projected centre (2,) px)."""
    import colorsys

    from independent_scenes import _draw, look_at

    rng = np.random.default_rng(seed)
    cam = look_at(np.array([0.0, -2800.0, 1000.0]), np.array([0.0, 0.0, 500.0]), 650.0)

    def not_green():
        hue = rng.choice([rng.uniform(0.0, 0.14), rng.uniform(0.52, 1.0)])  # red to yellow, or blue to magenta
        return np.array(colorsys.hsv_to_rgb(hue, rng.uniform(0.0, 0.6), rng.uniform(0.15, 0.85)))[::-1] * 255

    for _ in range(n):
        cog = np.array([rng.uniform(-400, 400), rng.uniform(-100, 100), rng.uniform(300, 900)])
        limb = cog + rng.choice([-1.0, 1.0]) * np.array([rng.uniform(-100, 100), 0.0, 500.0])
        (centre, _), _ = cam.project(np.vstack([cog, limb]))
        x0, y0 = (centre - 48).astype(int)
        image = np.ones((96, 96, 3), np.float32) * not_green().astype(np.float32)
        leg = not_green()
        _draw(image, cam, limb, cog, rng.uniform(15, 25), 255.0, np.array([x0, y0], float),
              leg_bgr=tuple(leg / 255.0))
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.4, 1.2)) + rng.normal(0, rng.uniform(1.5, 5), image.shape)
        image = np.clip(image, 0, 255).astype(np.uint8)
        if jpeg:
            _, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 91))])
            image = cv2.imdecode(data, cv2.IMREAD_COLOR)
        yield image, centre - [x0, y0]


@pytest.mark.parametrize("jpeg, most_px", [(False, 0.15), (True, 0.19)])
def test_centroid_of_a_marker_at_the_end_of_a_limb(jpeg, most_px):
    """Issue 37: a marker whose background is two colours (a limb ending behind it, the body's outline) and
    MJPG's halved, coarsely quantised chroma. Weighting each channel of the mix by how well the background is
    known in it took the RMS error from 0.27 to 0.11 px without MJPG and from 0.24 to 0.11 px with it (these 20
    renders; 0.24-0.33 px before, 0.08-0.16 px after on two other seeds)."""
    errors = []
    for image, true in _limb_end_markers(37, 20, jpeg=jpeg):
        blobs = detect_markers(image)
        assert blobs, "the marker was not found"
        errors.append([blobs[0].x - true[0], blobs[0].y - true[1]])
    assert np.sqrt(np.mean(np.square(errors))) < most_px


def test_independent_generator_draws_the_sphere_where_it_projects():
    """The scene generator's marker image has its centroid at the sphere's projected centre (within 0.02 px:
    the image of a sphere off the axis is an ellipse whose centre is a hundredth of a pixel off) and an area
    within 6 % of pi r^2; cv2.circle's anti-aliased disc, which it drew before, was 0.1 px RMS off (issue 37)."""
    from independent_scenes import look_at, sphere_coverage

    rng = np.random.default_rng(5)
    cam = look_at(np.array([0.0, -2800.0, 1000.0]), np.array([0.0, 0.0, 500.0]), 650.0)
    for _ in range(20):
        centre_mm = np.array([rng.uniform(-600, 600), rng.uniform(-300, 300), rng.uniform(0, 1200)])
        radius_mm = rng.uniform(15, 25)
        uv, depth = cam.project(centre_mm[None])
        u, v = uv[0]
        r_px = 650.0 * radius_mm / depth[0]
        x0, y0 = int(u - r_px) - 3, int(v - r_px) - 3
        alpha = sphere_coverage(cam, centre_mm, radius_mm, x0, y0, int(2 * r_px) + 7, int(2 * r_px) + 7)
        ys, xs = np.mgrid[y0:y0 + alpha.shape[0], x0:x0 + alpha.shape[1]]
        assert abs((alpha * xs).sum() / alpha.sum() - u) < 0.02 and abs((alpha * ys).sum() / alpha.sum() - v) < 0.02
        assert abs(alpha.sum() / (np.pi * r_px ** 2) - 1) < 0.06
