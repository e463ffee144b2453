"""Solving for the intrinsics with ``cv2.calibrateCameraExtended``, dropping outlying views.

Models: ``plumb_bob`` (k1, k2, p1, p2, k3: OpenCV's default and ROS's), optionally with k3 fixed at 0
(``fix_k3``, wise for narrow lenses or few views), and ``rational`` (k1..k6 with p1, p2: 8
coefficients, for wide lenses). A view whose RMS reprojection error is more than
:data:`OUTLIER_FACTOR` times the median (and above :data:`OUTLIER_FLOOR_PX`) is dropped and the
camera solved again, worst first, up to a quarter of the views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.calibration.patterns import Detection
from posedetector.calibration.views import MIN_VIEWS, CalibrationError, Progress, Rejected
from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel

MODELS = ("plumb_bob", "rational")
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.3
MAX_REJECTED_FRACTION = 0.25
STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True)
class ModelOptions:
    """Which intrinsics are estimated (see the module docstring)."""

    model: str = "plumb_bob"
    fix_k3: bool = False
    zero_tangent: bool = False
    fix_aspect: bool = False
    fix_principal_point: bool = False

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"unknown --model {self.model!r}: use {' or '.join(MODELS)}")

    @property
    def n_coeffs(self) -> int:
        return 8 if self.model == "rational" else 5

    @property
    def flags(self) -> int:
        f = cv2.CALIB_RATIONAL_MODEL if self.model == "rational" else 0
        if self.fix_k3:
            f |= cv2.CALIB_FIX_K3
        if self.zero_tangent:
            f |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_aspect:
            f |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.fix_principal_point:
            f |= cv2.CALIB_FIX_PRINCIPAL_POINT
        return f

    @property
    def ros_model(self) -> str:
        return "rational_polynomial" if self.model == "rational" else "plumb_bob"

    def free_coeffs(self) -> list[str]:
        names = ["k1", "k2", "p1", "p2", "k3"] + (["k4", "k5", "k6"] if self.model == "rational" else [])
        fixed = set()
        if self.fix_k3:
            fixed.add("k3")
        if self.zero_tangent:
            fixed |= {"p1", "p2"}
        return [n for n in names if n not in fixed]

    def describe(self) -> str:
        fixed = []
        if self.fix_k3:
            fixed.append("k3 = 0")
        if self.zero_tangent:
            fixed.append("p1 = p2 = 0")
        if self.fix_aspect:
            fixed.append("fx = fy")
        if self.fix_principal_point:
            fixed.append("principal point at the centre")
        extra = f"; fixed: {', '.join(fixed)}" if fixed else ""
        return f"{self.model} ({', '.join(self.free_coeffs())}{extra})"

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "fix_k3": self.fix_k3,
            "zero_tangent": self.zero_tangent,
            "fix_aspect": self.fix_aspect,
            "fix_principal_point": self.fix_principal_point,
        }


@dataclass
class Solution:
    """One calibrateCameraExtended result: intrinsics, RMS and per-view errors (px), std devs."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    per_view_px: np.ndarray
    std: dict[str, float]
    """Standard deviation of each estimated intrinsic (fx, fy, cx, cy in px; coefficients unitless)."""
    rvecs: list[np.ndarray]
    tvecs_mm: list[np.ndarray]

    def camera(self, name: str = "camera") -> CameraModel:
        return CameraModel(self.camera_matrix, self.dist_coeffs, self.image_size, name=name)


def _arrays(views: Sequence[Detection]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    obj = [v.object_mm.astype(np.float32).reshape(-1, 1, 3) for v in views]
    img = [v.corners_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    return obj, img


def solve(views: Sequence[Detection], image_size: tuple[int, int], options: ModelOptions) -> Solution:
    """Calibrate from ``views`` (at least 3); raises :class:`CalibrationError` if OpenCV cannot."""
    if len(views) < 3:
        raise CalibrationError(f"cannot calibrate from {len(views)} views: at least 3 are needed")
    obj, img = _arrays(views)
    k0 = np.eye(3)  # with CALIB_FIX_ASPECT_RATIO OpenCV keeps this fx/fy ratio: 1
    d0 = np.zeros(options.n_coeffs)
    try:
        rms, k, d, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
            obj, img, image_size, k0, d0, flags=options.flags, criteria=_CRITERIA
        )
    except cv2.error as e:
        msg = " ".join(str(e).split())[-160:]
        raise CalibrationError(f"OpenCV could not calibrate from these {len(views)} views ({msg})") from e
    d = np.asarray(d, np.float64).ravel()[: options.n_coeffs]
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d)) and k[0, 0] > 0 and k[1, 1] > 0):
        raise CalibrationError(
            f"the calibration from these {len(views)} views diverged: the views are too alike "
            "(tilt the board "
            "more, towards and away from the camera) or the board size is wrong"
        )
    std_arr = np.asarray(std_in, np.float64).ravel()  # fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1..s4 tx ty
    names = ["fx", "fy", "cx", "cy", *sorted(options.free_coeffs(), key=STD_NAMES.index)]
    std = {n: float(std_arr[STD_NAMES.index(n)]) for n in names}
    return Solution(
        np.asarray(k, np.float64),
        d,
        (int(image_size[0]), int(image_size[1])),
        float(rms),
        np.asarray(per_view, np.float64).ravel(),
        std,
        [np.asarray(r, np.float64).ravel() for r in rvecs],
        [np.asarray(t, np.float64).ravel() for t in tvecs],
    )


def solve_rejecting_outliers(
    views: Sequence[Detection],
    image_size: tuple[int, int],
    options: ModelOptions,
    reject: bool = True,
    progress: Progress | None = None,
) -> tuple[Solution, list[Detection], list[Rejected]]:
    """Solve, then drop the worst view while it is an outlier (see the module docstring) and solve again.

    Returns the final solution, the views it used and the views dropped with their reasons.
    """
    used = list(views)
    rejected: list[Rejected] = []
    max_rejected = int(MAX_REJECTED_FRACTION * len(used))
    step = 0
    while True:
        step += 1
        if progress:
            progress("solve", step, step + 1)
        sol = solve(used, image_size, options)
        if not reject or len(rejected) >= max_rejected or len(used) <= MIN_VIEWS:
            break
        err = sol.per_view_px
        worst = int(np.argmax(err))
        med = float(np.median(np.delete(err, worst)))
        limit = max(OUTLIER_FACTOR * med, OUTLIER_FLOOR_PX)
        if err[worst] <= limit:
            break
        rejected.append(
            Rejected(
                used[worst].name,
                f"reprojection error {err[worst]:.2f} px, "
                f"{err[worst] / max(med, 1e-9):.0f}x the other views' "
                f"median {med:.2f} px: a wrong detection, a bent board or motion blur",
                "solve",
            )
        )
        del used[worst]
    if progress:
        progress("solve", step, step)
    return sol, used, rejected


def view_residuals_px(view: Detection, camera: CameraModel) -> np.ndarray:
    """Per-corner reprojection error (px) of one view with its own best pose through ``camera``."""
    obj = view.object_mm.reshape(-1, 1, 3)
    img = view.corners_px.reshape(-1, 1, 2)
    k, d = camera.camera_matrix, camera.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, d, flags=cv2.SOLVEPNP_ITERATIVE)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, d, rvec, tvec)
    proj = camera.project(view.object_mm, rvec.ravel(), tvec.ravel())
    return np.linalg.norm(proj - view.corners_px, axis=1)
