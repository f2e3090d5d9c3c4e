"""The camera image widget: the image is shown whole with its aspect kept, points land on their pixels,
clicks come back in image pixels, and the live plot's y range holds still."""

import numpy as np
import pytest

pytest.importorskip("PySide6")

from PySide6.QtCore import QPoint, Qt  # noqa: E402

from app.frame_view import FrameView  # noqa: E402
from app.live_view import steady_range  # noqa: E402


def _test_image() -> np.ndarray:
    """(480, 640, 3) BGR: blue left half, red right half, one white pixel block at x 400..403, y 100..103."""
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, :320] = (255, 0, 0)
    img[:, 320:] = (0, 0, 255)
    img[100:104, 400:404] = 255
    return img


def _shown(qtbot, size, image, **options) -> FrameView:
    view = FrameView(minimum_size=(100, 100), **options)
    qtbot.addWidget(view)
    view.resize(*size)
    view.show()
    view.show_image(image)
    return view


def _pixel(image, x, y):
    c = image.pixelColor(int(x), int(y))
    return c.red(), c.green(), c.blue()


def test_image_fills_the_width_with_its_aspect_and_colours_kept(qtbot):
    view = _shown(qtbot, (500, 500), _test_image())
    rect = view.image_rect()
    assert (rect.width(), rect.height()) == pytest.approx((500, 375))
    assert rect.top() == pytest.approx(62.5)
    shot = view.grab().toImage()
    assert _pixel(shot, 100, 250) == (0, 0, 255)  # BGR blue shows blue
    assert _pixel(shot, 400, 250) == (255, 0, 0)
    assert _pixel(shot, 250, 20) == (32, 32, 32)  # the bar above the image
    p = view.to_widget(401.5, 101.5)  # the white block's centre
    assert min(_pixel(shot, p.x(), p.y())) > 200


def test_points_are_drawn_where_the_pixels_are(qtbot):
    view = _shown(qtbot, (320, 240), np.zeros((480, 640, 3), np.uint8), point_diameter_px=9.0, colour="#00ff00",
                  filled=True)
    view.set_points([[100.0, 200.0], [np.nan, np.nan], [600.0, 50.0]])
    shot = view.grab().toImage()
    for x, y in ((100, 200), (600, 50)):
        p = view.to_widget(x, y)
        assert _pixel(shot, p.x(), p.y())[1] > 200
    assert _pixel(shot, 160, 120) == (0, 0, 0)  # nothing where no point is


def test_a_click_comes_back_in_image_pixels_and_beside_the_image_is_ignored(qtbot):
    view = _shown(qtbot, (640, 600), np.zeros((480, 640, 3), np.uint8))  # bars above and below
    with qtbot.waitSignal(view.clicked) as got:
        qtbot.mouseClick(view, Qt.LeftButton, pos=QPoint(320, 300))
    x, y = got.args
    assert (x, y) == pytest.approx((319.5, 239.5), abs=1.0)
    with qtbot.assertNotEmitted(view.clicked):
        qtbot.mouseClick(view, Qt.LeftButton, pos=QPoint(320, 10))
    assert view.to_image(view.to_widget(123.25, 456.75)) == pytest.approx((123.25, 456.75))


def test_a_resized_view_scales_the_last_frame_until_the_next(qtbot):
    view = _shown(qtbot, (320, 240), _test_image())
    view.resize(640, 480)
    shot = view.grab().toImage()
    assert _pixel(shot, 600, 240) == (255, 0, 0)  # the whole width is still the image


def test_steady_range_holds_still_and_follows_when_it_must():
    first = steady_range(-2.0, 5.0, None)
    assert first[0] < -2.0 and first[1] > 5.0
    assert steady_range(-1.5, 4.0, first) == first  # inside and still filling it: unchanged
    grown = steady_range(-2.0, 12.0, first)  # the data left it
    assert grown[0] <= -2.0 and grown[1] >= 12.0
    shrunk = steady_range(0.9, 1.1, grown)  # quiet stance fills under a quarter of it: a closer range
    assert shrunk[1] - shrunk[0] < (grown[1] - grown[0]) / 4
    assert shrunk[0] <= 0.9 and shrunk[1] >= 1.1
    flat = steady_range(3.0, 3.0, None)
    assert flat[1] - flat[0] >= 1.0  # the minimum span
