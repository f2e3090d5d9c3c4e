"""The AnkleCam exception hierarchy. Every message names the problem and what to do about it."""


class AnkleCamError(Exception):
    """Base of every error AnkleCam raises on purpose (bad input, impossible fit, failed device)."""


class CameraError(AnkleCamError):
    """A camera or video source could not be opened, read, or delivered something unexpected."""


class CalibrationError(AnkleCamError):
    """Calibration data cannot give a trustworthy camera model (too few, coplanar, broken points...)."""


class InputError(AnkleCamError):
    """A file or value given by the user is missing, malformed or out of range."""


class EstimationError(AnkleCamError):
    """The trial cannot give an estimate (too little data, no recoil phase, ...)."""


class SessionError(AnkleCamError):
    """An illegal session transition or a study-database problem."""


class AnalysisError(AnkleCamError):
    """A background analysis could not run to the end (its process died); the recorded data are kept."""


class DiskFullError(InputError):
    """The disk (or the user's file-size limit) has no room for what was being written; nothing half-written
    was kept, and nothing is damaged."""
