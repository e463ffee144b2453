"""Errors a user can act on.

Every error raised for bad input derives from :class:`PoseDetectorError`; the CLI prints its
message as one line and exits non-zero, never with a traceback.
"""


class PoseDetectorError(Exception):
    """A problem the user can fix (bad flag, missing file, unplugged camera)."""

    exit_code = 2


class InputError(PoseDetectorError):
    """Bad command-line value, unknown name or id out of range."""


class CalibrationFileError(PoseDetectorError):
    """A calibration file is missing, unreadable, corrupt or inconsistent."""


class SourceError(PoseDetectorError):
    """A frame source could not be opened or stopped delivering frames."""

    exit_code = 3
