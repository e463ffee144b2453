"""6-DoF pose of single markers from their corners.

Frames: ``marker2cam`` maps marker coordinates to camera coordinates (OpenCV axes: x right,
y down, z forward); it is what ``solvePnP`` returns as (rvec, tvec). ``cam2marker`` is its
inverse: the camera's position in the marker frame, ``-Rᵀ t``, which the original displayed
as x, y, z. Roll, pitch and yaw are of the camera-in-marker rotation ``Rᵀ`` with
``Rᵀ = Rz(yaw) · Ry(pitch) · Rx(roll)``, as the original. Lengths in mm, angles in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.camera_model import CameraModel
from posedetector.transforms import euler_zyx_deg, rotation_angle_deg, rvec_to_matrix


def marker_object_points(side_mm: float) -> np.ndarray:
    """(4, 3) corners in the marker frame in OpenCV's order, as ``SOLVEPNP_IPPE_SQUARE`` requires."""
    h = side_mm / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class MarkerPose:
    marker_id: int
    dictionary: str
    side_mm: float
    corners_px: np.ndarray
    rvec: np.ndarray
    """marker2cam rotation, Rodrigues vector in rad."""
    tvec_mm: np.ndarray
    """marker2cam translation: the marker centre in the camera frame, mm."""
    reprojection_error_px: float
    """RMS distance between the detected corners and the corners reprojected from the pose."""
    ambiguity: float = 0.0
    """Reprojection error of this pose / that of the other IPPE solution: near 1 is ambiguous."""

    @property
    def marker2cam(self) -> np.ndarray:
        """(4, 4) homogeneous transform, mm."""
        t = np.eye(4)
        t[:3, :3] = rvec_to_matrix(self.rvec)
        t[:3, 3] = self.tvec_mm
        return t

    @property
    def cam2marker_mm(self) -> np.ndarray:
        """The camera centre in the marker frame, mm."""
        r = rvec_to_matrix(self.rvec)
        return -r.T @ self.tvec_mm

    @property
    def euler_deg(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of the camera in the marker frame, degrees."""
        return euler_zyx_deg(rvec_to_matrix(self.rvec).T)

    def to_json(self) -> dict:
        roll, pitch, yaw = self.euler_deg
        return {
            "id": self.marker_id,
            "dictionary": self.dictionary,
            "side_mm": round(float(self.side_mm), 4),
            "corners_px": [[round(float(u), 3), round(float(v), 3)] for u, v in self.corners_px],
            "rvec": [round(float(x), 6) for x in self.rvec],
            "tvec_mm": [round(float(x), 3) for x in self.tvec_mm],
            "cam2marker_mm": [round(float(x), 3) for x in self.cam2marker_mm],
            "euler_deg": {"roll": round(roll, 3), "pitch": round(pitch, 3), "yaw": round(yaw, 3)},
            "reprojection_error_px": round(self.reprojection_error_px, 4),
            "ambiguity": round(self.ambiguity, 3),
        }


@dataclass(frozen=True)
class PoseCandidates:
    """Both IPPE solutions for one marker, best first: (rvec rad, tvec mm, RMS reprojection error px)."""

    solutions: list[tuple[np.ndarray, np.ndarray, float]]

    @property
    def ambiguity(self) -> float:
        """Best error / second error, in [0, 1]: near 1 the two poses explain the corners equally well."""
        if len(self.solutions) < 2:
            return 0.0
        e0, e1 = self.solutions[0][2], self.solutions[1][2]
        return float(e0 / e1) if e1 > 0 else 1.0

    def closest_to(self, rvec: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The solution whose rotation is nearest ``rvec`` (ArUco 3's tracker rule for ambiguous views)."""
        r_prev = rvec_to_matrix(rvec)
        return min(self.solutions, key=lambda s: rotation_angle_deg(rvec_to_matrix(s[0]), r_prev))


def solve_marker_candidates(corners_px: np.ndarray, side_mm: float, camera: CameraModel) -> PoseCandidates:
    """Both ``SOLVEPNP_IPPE_SQUARE`` solutions (marker2cam) for one marker's corners, best first."""
    obj = marker_object_points(side_mm)
    img = np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2)
    n, rvecs, tvecs, _errs = cv2.solvePnPGeneric(
        obj, img, camera.camera_matrix, camera.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if not n:
        raise ValueError("solvePnP failed")
    out = []
    for rvec, tvec in zip(rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.camera_matrix, camera.dist_coeffs)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - img.reshape(4, 2)) ** 2, axis=1))))
        out.append((rvec.ravel(), tvec.ravel(), err))
    out.sort(key=lambda s: s[2])
    return PoseCandidates(out)


def solve_marker_pose(
    corners_px: np.ndarray, side_mm: float, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray, float]:
    """marker2cam (rvec, tvec_mm) and the RMS reprojection error in px of the best solution."""
    return solve_marker_candidates(corners_px, side_mm, camera).solutions[0]
