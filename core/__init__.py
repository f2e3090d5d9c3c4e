"""AnkleCam core: the science and the I/O. Pure Python + numpy/scipy/OpenCV; never imports Qt.

Conventions held everywhere:
- world frame in millimetres, Z up (against gravity);
- image coordinates in pixels, origin at the centre of the top-left pixel, x right, y down (OpenCV's);
- angles in radians, time in seconds.
"""

__version__ = "0.1.0"
