"""Stage 3, the cameras in 3D: calibration rigs and their checkerboards, the 11-parameter DLT, lens intrinsics,
calibration files, and triangulation of the markers to 3D points."""
