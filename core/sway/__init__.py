"""Stage 4, the sway angle: theta and h from the two 3D markers, one definition used live and in the analysis."""
