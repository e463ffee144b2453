"""The pinhole camera with OpenCV's distortion model, used by the renderer, sources, pose and calibration.

Pixel coordinates follow OpenCV: the centre of pixel (u, v) is at integer coordinates (u, v).
Units: focal lengths and principal point in px; distortion coefficients are unitless in OpenCV's
order (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]]).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from posedetector.errors import CalibrationFileError

VALID_DIST_LENGTHS = (4, 5, 8, 12, 14)
FEW_POINTS = 64
"""Up to this many points are distorted by OpenCV (its fixed cost is lower than numpy's)."""


def _check_intrinsics(camera_matrix: np.ndarray, dist_coeffs: np.ndarray, where: str) -> None:
    if camera_matrix.shape != (3, 3) or not np.all(np.isfinite(camera_matrix)):
        raise CalibrationFileError(
            f"{where}: camera matrix must be a finite 3x3 matrix, got shape {camera_matrix.shape}"
        )
    fx, fy = camera_matrix[0, 0], camera_matrix[1, 1]
    if fx <= 0 or fy <= 0:
        raise CalibrationFileError(f"{where}: focal lengths must be positive, got fx={fx:g}, fy={fy:g}")
    if not np.allclose(camera_matrix[2], [0, 0, 1]) or camera_matrix[1, 0] != 0:
        raise CalibrationFileError(f"{where}: camera matrix must have the form [[fx,s,cx],[0,fy,cy],[0,0,1]]")
    if dist_coeffs.size not in VALID_DIST_LENGTHS or not np.all(np.isfinite(dist_coeffs)):
        raise CalibrationFileError(
            f"{where}: expected 4, 5, 8, 12 or 14 finite distortion coefficients, got {dist_coeffs.size}"
        )


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics of one camera at one image size.

    Parameters
    ----------
    camera_matrix : ndarray, shape (3, 3)
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in px.
    dist_coeffs : ndarray, shape (N,)
        OpenCV distortion coefficients, N in 4, 5, 8, 12, 14.
    image_size : (width, height)
        Size in px of the images the calibration was made at.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    name: str = "camera"
    source_file: str | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        if k.size == 9:
            k = k.reshape(3, 3)
        d = np.asarray(self.dist_coeffs, dtype=np.float64).ravel()
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        w, h = (int(x) for x in self.image_size)
        object.__setattr__(self, "image_size", (w, h))
        where = self.source_file or self.name
        _check_intrinsics(k, d, where)
        if w <= 0 or h <= 0:
            raise CalibrationFileError(f"{where}: image size must be positive, got {w}x{h}")

    @classmethod
    def from_focal(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float | None = None,
        cx: float | None = None,
        cy: float | None = None,
        dist: tuple[float, ...] | np.ndarray = (0.0, 0.0, 0.0, 0.0, 0.0),
        name: str = "camera",
    ) -> CameraModel:
        """Build a model from a focal length in px; the principal point defaults to the image centre."""
        fy = fx if fy is None else fy
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(k, np.asarray(dist, dtype=np.float64), (width, height), name=name)

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    def project(self, points_mm: np.ndarray, rvec: np.ndarray, tvec_mm: np.ndarray) -> np.ndarray:
        """Project object points (N, 3) through the pose (object2cam) and distortion; returns (N, 2) px."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 1, 3)
        img, _ = cv2.projectPoints(
            pts,
            np.asarray(rvec, np.float64),
            np.asarray(tvec_mm, np.float64),
            self.camera_matrix,
            self.dist_coeffs,
        )
        return img.reshape(-1, 2)

    def distort_normalized(self, points: np.ndarray) -> np.ndarray:
        """Ideal normalized coordinates (x/z, y/z), shape (..., 2), to distorted pixels, same shape.

        OpenCV's model: evaluated in numpy for up to 8 coefficients (radial, tangential, rational),
        by ``cv2.projectPoints`` for more coefficients or up to :data:`FEW_POINTS` points.
        """
        pts = np.asarray(points, dtype=np.float64)
        d = self.dist_coeffs
        if d.size > 8 or 0 < pts.size <= 2 * FEW_POINTS:  # thin prism / tilted sensor terms, or few points
            flat = pts.reshape(-1, 2)
            obj = np.concatenate([flat, np.ones((len(flat), 1))], axis=1)
            return self.project(obj, np.zeros(3), np.zeros(3)).reshape(pts.shape)
        k = np.zeros(8)
        k[: d.size] = d
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        x, y = pts[..., 0], pts[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if k4 or k5 or k6:
            radial = radial / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy2 = 2.0 * x * y
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
        m = self.camera_matrix
        out = np.empty(pts.shape)
        out[..., 0] = m[0, 0] * xd + m[0, 2]  # no skew term: as cv2.projectPoints
        out[..., 1] = m[1, 1] * yd + m[1, 2]
        return out

    def undistort_to_normalized(self, pixels: np.ndarray, iterations: int = 50) -> np.ndarray:
        """Map distorted pixel coordinates (N, 2) to ideal normalized coordinates (x/z, y/z), shape (N, 2).

        Uses many iterations: OpenCV's default (5) leaves errors of a few hundredths of a pixel at
        the corners of strongly distorted images, too much for ground-truth rendering.
        """
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist_coeffs):
            k = self.camera_matrix
            out = np.empty((pts.shape[0], 2))
            y = (pts[:, 0, 1] - k[1, 2]) / k[1, 1]
            out[:, 1] = y
            out[:, 0] = (pts[:, 0, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
            return out
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, 1e-12)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x spelling
            und = cv2.undistortPointsIter(pts, self.camera_matrix, self.dist_coeffs, None, None, crit)
        else:
            und = cv2.undistortPoints(pts, self.camera_matrix, self.dist_coeffs, criteria=crit)
        return und.reshape(-1, 2)

    def for_image_size(self, width: int, height: int) -> CameraModel:
        """The model for frames of another size.

        Same size: returned unchanged. Same aspect ratio: intrinsics scaled, with a warning.
        Otherwise an error, since a crop or a different sensor mode cannot be guessed.
        """
        if (width, height) == self.image_size:
            return self
        w0, h0 = self.image_size
        where = self.source_file or self.name
        sx, sy = width / w0, height / h0
        if abs(sx - sy) > 0.005 * sx:
            raise CalibrationFileError(
                f"{where}: calibrated at {w0}x{h0} but frames are {width}x{height} "
                "(a different aspect ratio); "
                "calibrate this camera at this resolution"
            )
        warnings.warn(
            f"{where}: calibrated at {w0}x{h0}, frames are {width}x{height}: intrinsics scaled by {sx:.4g}",
            stacklevel=2,
        )
        k = self.camera_matrix.copy()
        # Scale about the pixel-centre convention: a pixel centre u maps to (u + 0.5) * s - 0.5.
        k[0, 0] *= sx
        k[0, 1] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return CameraModel(
            k, self.dist_coeffs.copy(), (width, height), self.name, self.source_file, dict(self.extra)
        )
