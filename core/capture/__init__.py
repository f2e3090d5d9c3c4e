"""Stage 1, the cameras: one CameraSource protocol (OpenCV webcam, video file), frames timestamped at grab, two
streams paired by timestamp."""
