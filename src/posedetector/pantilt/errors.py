"""Errors of the pan-tilt link: each one a single line a user can act on (see ``posedetector.errors``)."""

from __future__ import annotations

from posedetector.errors import PoseDetectorError


class PanTiltError(PoseDetectorError):
    """Anything wrong with the pan-tilt unit or its serial link."""

    exit_code = 4

    link_ok = True
    """Whether commands can still reach the device (so the servos can be put in a safe state)."""


class PanTiltConfigError(PanTiltError):
    """A bad calibration, limit, URL or protocol name."""

    exit_code = 2


class PortNotFoundError(PanTiltError):
    link_ok = False


class PortPermissionError(PanTiltError):
    link_ok = False


class DeviceDisconnectedError(PanTiltError):
    """The device went away mid-run (unplugged, or the port closed under us)."""

    link_ok = False


class NoReplyError(PanTiltError):
    """The device did not answer within the timeout."""


class ProtocolError(PanTiltError):
    """The device answered with bytes that do not parse as a reply."""


class DeviceReportedError(PanTiltError):
    """The device parsed our command and rejected it (line protocol ``ERR``, Maestro error bits)."""


class NoBannerError(PanTiltError):
    """A line-protocol device that never announced itself after the port opened."""
