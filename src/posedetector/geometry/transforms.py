"""Rotations and rigid transforms.

Naming follows ``A2B``: a transform taking coordinates in frame A to frame B, so
``p_cam = marker2cam @ p_marker``. Angles are in degrees unless a name says ``_rad``.
"""

from __future__ import annotations

import cv2
import numpy as np


def rvec_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues vector (3,) in rad → rotation matrix (3, 3)."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return r


def matrix_to_rvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) → Rodrigues vector (3,) in rad."""
    v, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64))
    return v.ravel()


def rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler_zyx_deg(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the original's convention).

    At pitch = ±90° (gimbal lock) yaw is set to 0 and roll takes the combined rotation.
    """
    sy = float(np.hypot(r[0, 0], r[1, 0]))
    if sy > 1e-9:
        roll = np.arctan2(r[2, 1], r[2, 2])
        pitch = np.arctan2(-r[2, 0], sy)
        yaw = np.arctan2(r[1, 0], r[0, 0])
    else:
        roll = np.arctan2(-r[1, 2], r[1, 1])
        pitch = np.arctan2(-r[2, 0], sy)
        yaw = 0.0
    return float(np.degrees(roll)), float(np.degrees(pitch)), float(np.degrees(yaw))


def euler_zyx_to_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    return rot_z(yaw_deg) @ rot_y(pitch_deg) @ rot_x(roll_deg)


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle in degrees of the rotation taking ``r_a`` to ``r_b``."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
