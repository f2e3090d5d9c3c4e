"""Intrinsics from several views of one board, checked on OpenCV's own sample images."""

import glob
import os

import cv2
import numpy as np
import pytest

from core.errors import CalibrationError
from core.geometry.intrinsics import calibrate_intrinsics

PUBLISHED_FX = 535.91573396163199
PUBLISHED_RMS = 0.39259098975581364


@pytest.mark.realdata
def test_left_camera_matches_opencv_published(realdata):
    folder = realdata / "opencv-stereo-chessboard"
    images = {os.path.basename(p): cv2.imread(p, cv2.IMREAD_GRAYSCALE)
              for p in sorted(glob.glob(str(folder / "left*.jpg")))}
    result = calibrate_intrinsics(images, (9, 6), 25.0)
    assert len(result.views_used) == 13
    assert result.fx == pytest.approx(PUBLISHED_FX, rel=0.01)
    assert result.fy == pytest.approx(PUBLISHED_FX, rel=0.01)
    assert abs(result.rms_px - PUBLISHED_RMS) < 0.05
    assert result.K[0, 2] == pytest.approx(342.28, abs=2.0)


def test_too_few_views_is_refused():
    blank = {f"v{i}": np.full((480, 640), 128, np.uint8) for i in range(6)}
    with pytest.raises(CalibrationError, match="found in only 0 of 6"):
        calibrate_intrinsics(blank, (9, 6), 25.0)


def test_square_size_must_be_positive():
    with pytest.raises(CalibrationError, match="positive"):
        calibrate_intrinsics({}, (9, 6), 0.0)
