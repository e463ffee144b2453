"""6-DoF pose of single markers from their corners.

Frames: ``marker2cam`` maps marker coordinates to camera coordinates (OpenCV axes: x right,
y down, z forward); it is what ``solvePnP`` returns as (rvec, tvec). ``cam2marker`` is its
inverse: the camera's position in the marker frame, ``-Rᵀ t``, which the original displayed
as x, y, z. Roll, pitch and yaw are of the camera-in-marker rotation ``Rᵀ`` with
``Rᵀ = Rz(yaw) · Ry(pitch) · Rx(roll)``, as the original. Lengths in mm, angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import euler_zyx_deg, rotation_angle_deg, rvec_to_matrix
from posedetector.markers.boards import marker_object_points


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
    sigma_mm: np.ndarray | None = None
    """Predicted standard deviation of ``tvec_mm`` (x, y, z in the camera frame), when known."""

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
            "sigma_mm": None if self.sigma_mm is None else [round(float(x), 4) for x in self.sigma_mm],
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

    def separation(self, corner_sigma_px: float) -> float:
        """How much worse the second pose explains the corners than the best, as a χ² difference
        for corners whose coordinates each err by ``corner_sigma_px`` (inf with one solution).

        The error ratio alone cannot tell a clear winner from noise: for a small marker both
        errors are of the order of the corners' noise, and a wrong pose can win by a ratio of 0.5.
        """
        if len(self.solutions) < 2:
            return math.inf
        e0, e1 = self.solutions[0][2], self.solutions[1][2]
        # Errors are RMS per corner: 4 e² is the sum of squares over the 8 coordinates.
        return 4.0 * (e1**2 - e0**2) / max(corner_sigma_px, 1e-9) ** 2

    def closest_to(self, rvec: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The solution whose rotation is nearest ``rvec`` (ArUco 3's tracker rule for ambiguous views)."""
        r_prev = rvec_to_matrix(rvec)
        return min(self.solutions, key=lambda s: rotation_angle_deg(rvec_to_matrix(s[0]), r_prev))


def solve_marker_candidates(corners_px: np.ndarray, side_mm: float, camera: CameraModel) -> PoseCandidates:
    """Both IPPE solutions (marker2cam) for one marker's corners, best first; raises ``ValueError``
    when OpenCV finds no finite one."""
    obj = marker_object_points(side_mm)
    img = np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2)
    out: list[tuple[np.ndarray, np.ndarray, float]] = []
    # IPPE_SQUARE returns NaN for some exactly frontal, axis-aligned views; the general planar IPPE,
    # the same method on the same four points, does not.
    for method in (cv2.SOLVEPNP_IPPE_SQUARE, cv2.SOLVEPNP_IPPE):
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            obj, img, camera.camera_matrix, camera.dist_coeffs, flags=method
        )
        # OpenCV's error is RMS per coordinate; ours is RMS per corner (distance), √2 larger.
        out = [
            (rvec.ravel(), tvec.ravel(), float(e) * np.sqrt(2.0))
            for rvec, tvec, e in zip(rvecs, tvecs, np.ravel(errs), strict=True)
            if np.isfinite(rvec).all() and np.isfinite(tvec).all() and np.isfinite(e)
        ]
        if out:
            break
    if not out:
        raise ValueError("solvePnP failed")
    out.sort(key=lambda s: s[2])
    return PoseCandidates(out)


def solve_marker_pose(
    corners_px: np.ndarray, side_mm: float, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray, float]:
    """marker2cam (rvec, tvec_mm) and the RMS reprojection error in px of the best solution."""
    return solve_marker_candidates(corners_px, side_mm, camera).solutions[0]


# calibrateCameraExtended's order of the intrinsics' standard deviations.
INTRINSIC_NAMES = (
    "fx",
    "fy",
    "cx",
    "cy",
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
    "k4",
    "k5",
    "k6",
    "s1",
    "s2",
    "s3",
    "s4",
)


def intrinsics_std(camera: CameraModel) -> np.ndarray | None:
    """Standard deviations of (fx, fy, cx, cy, distortion...) from the calibration file, if it has them."""
    raw = camera.extra.get("intrinsics_std")
    if raw is None:
        # Files written by `posedetector calibrate` carry 95 % intervals of fx, fy, cx, cy in %.
        k = camera.camera_matrix
        values = {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]}
        pct = {n: camera.extra.get(f"{n}_ci95_pct") for n in values}
        if all(v is None for v in pct.values()):
            return None
        raw = {n: float(p or 0.0) / 100.0 * abs(values[n]) / 1.959964 for n, p in pct.items()}
    if isinstance(raw, dict):
        n = 4 + camera.dist_coeffs.size
        return np.array([float(raw.get(k, 0.0)) for k in INTRINSIC_NAMES[:n]])
    return np.asarray(raw, dtype=np.float64).ravel()


def translation_sigma_mm(
    rvec: np.ndarray,
    tvec_mm: np.ndarray,
    side_mm: float,
    camera: CameraModel,
    corner_noise_px: float | np.ndarray,
) -> np.ndarray:
    """σ of the marker's position (x, y, z mm, camera frame) from corner noise and calibration uncertainty.

    ``corner_noise_px`` is either one σ (px) for every corner coordinate, independent, or the
    corners' covariance (8, 8) px² (x0, y0, ..., x3, y3), as the edge refinement measures it:
    corners on a shared edge err together, which matters most for the distance.
    First-order propagation through the projection, with A = (JᵀJ)⁻¹Jᵀ: Cov = A·Σ_c·Aᵀ (= σ²(JᵀJ)⁻¹
    for independent corners), plus A·J_k·Σ_k·J_kᵀ·Aᵀ for the intrinsics' covariance Σ_k (diagonal,
    from the calibration's standard deviations).
    """
    obj = marker_object_points(side_mm)
    _, jac = cv2.projectPoints(obj, rvec, tvec_mm, camera.camera_matrix, camera.dist_coeffs)
    jp = jac[:, :6]  # d(corners)/d(rvec, tvec)
    jtj = jp.T @ jp
    ok, jtj_inv = cv2.invert(jtj, flags=cv2.DECOMP_CHOLESKY)  # a few µs; numpy's inv costs ~25
    if not ok:  # a degenerate view
        jtj_inv = np.linalg.pinv(jtj)
    a = (jtj_inv @ jp.T)[3:6]  # translation rows of (JᵀJ)⁻¹Jᵀ
    noise = np.asarray(corner_noise_px, dtype=np.float64)
    cov = a @ noise @ a.T if noise.ndim == 2 else float(noise) ** 2 * jtj_inv[3:6, 3:6]
    std = intrinsics_std(camera)
    if std is not None:
        # Columns after rvec, tvec: fx, fy, cx, cy, then the distortion coefficients.
        jk = jac[:, 6 : 6 + min(std.size, jac.shape[1] - 6)]
        ak = a @ jk
        cov = cov + (ak * std[: jk.shape[1]] ** 2) @ ak.T
    return np.sqrt(np.maximum(np.diag(cov), 0.0))
