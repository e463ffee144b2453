"""Pan-tilt geometry: bearings of points and the angles that aim the camera at them.

Frames: ``base`` is the pan-tilt's fixed frame, equal to the camera frame at pan = tilt = 0
(OpenCV axes: x right, y down, z forward). ``cam2base = Ry(pan) · Rx(tilt)``: pan turns about
the base's vertical (y) axis, positive to the right; tilt about the panned x axis, positive up.
The camera is taken to sit on both axes; a real mount's small offsets are absorbed by the loop.
"""

from __future__ import annotations

import math

import numpy as np

from posedetector.geometry.transforms import rot_x, rot_y


def cam2base_rotation(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """(3, 3) rotation taking camera-frame vectors to the base frame."""
    return rot_y(pan_deg) @ rot_x(tilt_deg)


def bearing_deg(p: np.ndarray) -> tuple[float, float]:
    """(pan, tilt) bearing of a point in deg: right of the z axis and above it are positive."""
    x, y, z = (float(v) for v in np.asarray(p, dtype=np.float64).ravel()[:3])
    return math.degrees(math.atan2(x, z)), math.degrees(math.atan2(-y, math.hypot(x, z)))


def desired_point_cam(p_cam: np.ndarray, target_x_mm: float, target_y_mm: float) -> np.ndarray:
    """Where the operator wants the marker: (X, Y) mm off the optical axis, at the marker's range."""
    r2 = float(np.dot(p_cam, p_cam))
    z2 = max(r2 - target_x_mm**2 - target_y_mm**2, 1e-6 * r2)
    return np.array([target_x_mm, target_y_mm, math.sqrt(z2)])


def bearing_error_deg(p_cam: np.ndarray, desired_cam: np.ndarray) -> tuple[float, float]:
    """(pan, tilt) deg by which the marker's bearing exceeds the desired one (turn that way to fix it)."""
    b, d = bearing_deg(p_cam), bearing_deg(desired_cam)
    return b[0] - d[0], b[1] - d[1]


def aim_deg(p_base: np.ndarray, desired_cam: np.ndarray) -> tuple[float, float]:
    """(pan, tilt) deg that put a point at ``p_base`` on the camera-frame direction of ``desired_cam``.

    Solves ``Ry(pan) · Rx(tilt) · d = b`` for unit vectors d (camera) and b (base): Rx keeps d's x,
    so pan is fixed by the base vector's horizontal part, then tilt by the remaining y-z angle.
    """
    b = np.asarray(p_base, dtype=np.float64) / np.linalg.norm(p_base)
    d = np.asarray(desired_cam, dtype=np.float64) / np.linalg.norm(desired_cam)
    r = math.hypot(b[0], b[2])
    beta = math.atan2(b[0], b[2])
    s = max(-1.0, min(1.0, d[0] / r)) if r > 1e-9 else 0.0
    pan = beta - math.asin(s)
    z_rot = r * math.cos(beta - pan)
    tilt = math.atan2(-b[1], z_rot) - math.atan2(-d[1], d[2])
    return math.degrees(pan), math.degrees(tilt)
