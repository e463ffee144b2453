"""Pan-tilt units over serial: the driver interface, protocols, simulated boards and the controller.

``make_driver("maestro" | "line", url)`` gives a :class:`PanTilt` for a port, a
``socket://`` URL or a simulated board (``sim://maestro``, ``sim://line``).
"""

from __future__ import annotations

from posedetector.pantilt.axes import AxisCalibration, MotionLimits, default_pan, default_tilt
from posedetector.pantilt.base import Capabilities, PanTilt, open_serial
from posedetector.pantilt.controller import ControllerConfig, FollowController, FollowState, Observation
from posedetector.pantilt.errors import PanTiltConfigError, PanTiltError
from posedetector.pantilt.line import LinePanTilt
from posedetector.pantilt.maestro import MaestroPanTilt

PROTOCOLS: dict[str, type[PanTilt]] = {"maestro": MaestroPanTilt, "line": LinePanTilt}

__all__ = [
    "PROTOCOLS",
    "AxisCalibration",
    "Capabilities",
    "ControllerConfig",
    "FollowController",
    "FollowState",
    "LinePanTilt",
    "MaestroPanTilt",
    "MotionLimits",
    "Observation",
    "PanTilt",
    "PanTiltConfigError",
    "PanTiltError",
    "default_pan",
    "default_tilt",
    "make_driver",
    "open_serial",
]


def make_driver(
    protocol: str,
    url: str,
    pan: AxisCalibration | None = None,
    tilt: AxisCalibration | None = None,
    **kwargs: object,
) -> PanTilt:
    """A driver (not yet open) for ``protocol`` on ``url``."""
    try:
        cls = PROTOCOLS[protocol]
    except KeyError:
        raise PanTiltConfigError(
            f"unknown pan-tilt protocol {protocol!r}: use {' or '.join(PROTOCOLS)}"
        ) from None
    if url.startswith("sim://") and url[len("sim://") :].split("?", 1)[0] not in ("", protocol):
        raise PanTiltConfigError(f"--protocol {protocol} does not match the simulated board {url}")
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    return cls(url, pan, tilt, **kwargs)  # type: ignore[arg-type]
