"""Stage 2, the markers: the two green markers found by colour in each frame, sub-pixel centroids, and the per-
frame marker log kept beside a recording."""
