"""How far a calibration can be trusted: held-out error, two-halves agreement, uncertainty, a verdict.

- **Held-out error** (k-fold): each fold of views is left out, the camera solved from the others, and
  the left-out views' corners predicted through it (each view's pose fitted on its own corners).
  A calibration that only fits its own views, not new ones, is overfitted.
- **Two halves**: the views split in two interleaved halves, each solved alone; the two cameras'
  projections are compared (as mrcal compares models: after the rotation that best aligns them over
  the central part of the image, since a small rotation is indistinguishable from a shift of the
  principal point) at the image centre and corners, in px.
- **Uncertainty**: 95 % confidence intervals of fx, fy, cx, cy (1.96 sigma from OpenCV), and what
  they mean for a marker's pose in mm.
- **Verdict**: good / usable / redo with reasons, following OpenCV's interactive-calibration rules
  (more than 10 views, RMS < 0.5 px, 95 % intervals of f and c under 5 %) plus held-out error,
  two-halves agreement and image-corner coverage; thresholds in :data:`RULES`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from posedetector.calibration.coverage import CORNER_NAMES
from posedetector.calibration.patterns import Detection
from posedetector.calibration.solve import ModelOptions, Solution, solve, view_residuals_px
from posedetector.calibration.views import CalibrationError, Progress
from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec
from posedetector.markers.boards import marker_object_points

Z95 = 1.96
MIN_HALF_VIEWS = 4

RULES = {
    "good_views": 11,  # OpenCV: more than 10
    "usable_views": 6,
    "good_rms_px": 0.5,  # OpenCV
    "usable_rms_px": 1.0,
    "good_ci_pct": 1.0,
    "usable_ci_pct": 5.0,  # OpenCV: 95 % interval under 5 % of f and c
    "heldout_ratio": 1.5,
    "heldout_slack_px": 0.1,
    "usable_heldout_px": 1.0,
    "halves_centre_px": 0.5,
    "halves_corner_px": 1.5,
    "corner_views": 2,
}
"""Verdict thresholds (see docs/calibration.md)."""


# ------------------------------------------------------------------------------------------ held out


@dataclass
class Heldout:
    """k-fold cross-validation: RMS (px) of views predicted by a camera solved without them."""

    folds: int
    rms_px: float
    per_view_px: np.ndarray


def heldout_error(
    views: Sequence[Detection],
    image_size: tuple[int, int],
    options: ModelOptions,
    folds: int = 5,
    progress: Progress | None = None,
) -> Heldout | None:
    """k-fold held-out error (``folds`` interleaved folds); None with fewer than 4 views."""
    n = len(views)
    k = min(folds, n)
    if n < 4:
        return None
    sq = np.zeros(n)
    counts = np.zeros(n)
    for f in range(k):
        if progress:
            progress("validate", f + 1, k + 2)
        test = [i for i in range(n) if i % k == f]
        train = [views[i] for i in range(n) if i % k != f]
        try:
            cam = solve(train, image_size, options).camera()
        except CalibrationError:
            return None
        for i in test:
            r = view_residuals_px(views[i], cam)
            sq[i], counts[i] = float(np.sum(r**2)), len(r)
    per_view = np.sqrt(sq / np.maximum(counts, 1))
    return Heldout(k, float(np.sqrt(sq.sum() / counts.sum())), per_view)


# ------------------------------------------------------------------------------------ model compare


@dataclass
class ModelDifference:
    """Projection difference (px) between two cameras after the best aligning rotation.

    ``centre_px`` at the image centre, ``corners_px`` at the four image corners (top-left, top-right,
    bottom-right, bottom-left; NaN where a model cannot be inverted), ``rms_px``/``max_px`` over the
    central ``fit_fraction`` of the image (where the rotation is fitted).
    """

    centre_px: float
    corners_px: list[float]
    rms_px: float
    max_px: float
    rotation_deg: float
    fit_fraction: float

    @property
    def worst_corner_px(self) -> float:
        c = np.asarray(self.corners_px)
        return float(np.nanmax(c)) if np.any(np.isfinite(c)) else float("nan")

    def to_dict(self) -> dict:
        return {
            "centre_px": self.centre_px,
            "corners_px": dict(zip(CORNER_NAMES, self.corners_px, strict=True)),
            "central_rms_px": self.rms_px,
            "central_max_px": self.max_px,
            "rotation_deg": self.rotation_deg,
            "central_fraction": self.fit_fraction,
        }


def _rays(camera: CameraModel, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (N, 3) of pixels and whether the undistortion actually maps back to them."""
    norm = camera.undistort_to_normalized(pix)
    rays = np.column_stack([norm, np.ones(len(norm))])
    back = cv2.projectPoints(
        rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.camera_matrix, camera.dist_coeffs
    )[0]
    ok = np.linalg.norm(back.reshape(-1, 2) - pix, axis=1) < 0.01
    return rays / np.linalg.norm(rays, axis=1, keepdims=True), ok


def _project(camera: CameraModel, rays: np.ndarray, rvec: np.ndarray) -> np.ndarray:
    out = cv2.projectPoints(
        rays.reshape(-1, 1, 3), rvec, np.zeros(3), camera.camera_matrix, camera.dist_coeffs
    )
    return out[0].reshape(-1, 2)


def compare_models(a: CameraModel, b: CameraModel, fit_fraction: float = 0.8) -> ModelDifference:
    """How far pixels of ``a`` land in ``b``: a pixel's ray through ``a``, rotated by the best small
    rotation, projected through ``b`` (rays at infinity, as mrcal compares models)."""
    if a.image_size != b.image_size:
        b = b.for_image_size(*a.image_size)
    w, h = a.image_size
    m = (1 - fit_fraction) / 2
    uu, vv = np.meshgrid(
        np.linspace(m * (w - 1), (1 - m) * (w - 1), 33), np.linspace(m * (h - 1), (1 - m) * (h - 1), 19)
    )
    grid = np.column_stack([uu.ravel(), vv.ravel()])
    ra, ok_a = _rays(a, grid)
    rb, ok_b = _rays(b, grid)
    ok = ok_a & ok_b
    if ok.sum() < 10:
        raise CalibrationError("cannot compare the two calibrations: their distortion cannot be inverted")
    ra_ok, q = ra[ok], grid[ok]
    # Wahba's problem for the rotation taking a's rays to b's, then Gauss-Newton on the pixel error.
    u, _, vt = np.linalg.svd(rb[ok].T @ ra_ok)
    r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    rvec = matrix_to_rvec(r)
    for _ in range(5):
        res = (_project(b, ra_ok, rvec) - q).ravel()
        jac = np.empty((res.size, 3))
        for j in range(3):
            dv = np.zeros(3)
            dv[j] = 1e-7
            jac[:, j] = ((_project(b, ra_ok, rvec + dv) - q).ravel() - res) / 1e-7
        step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        rvec = rvec + step
        if np.linalg.norm(step) < 1e-12:
            break
    diff = np.linalg.norm(_project(b, ra_ok, rvec) - q, axis=1)
    pts = np.array([[(w - 1) / 2, (h - 1) / 2], [0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    pa, oka = _rays(a, pts)
    _, okb = _rays(b, pts)
    d5 = np.linalg.norm(_project(b, pa, rvec) - pts, axis=1)
    d5[~(oka & okb)] = np.nan
    angle = float(np.degrees(np.linalg.norm(rvec)))
    return ModelDifference(
        float(d5[0]),
        [float(x) for x in d5[1:]],
        float(np.sqrt(np.mean(diff**2))),
        float(diff.max()),
        angle,
        fit_fraction,
    )


@dataclass
class Halves:
    n_a: int
    n_b: int
    difference: ModelDifference


def two_halves(
    views: Sequence[Detection], image_size: tuple[int, int], options: ModelOptions
) -> Halves | None:
    """Solve each interleaved half alone and compare; None with fewer than 2 x 4 views."""
    a, b = list(views[0::2]), list(views[1::2])
    if min(len(a), len(b)) < MIN_HALF_VIEWS:
        return None
    try:
        ca = solve(a, image_size, options).camera()
        cb = solve(b, image_size, options).camera()
        return Halves(len(a), len(b), compare_models(ca, cb))
    except CalibrationError:
        return None


# ------------------------------------------------------------------------------------- uncertainty


def ci95_pct(sol: Solution) -> dict[str, float]:
    """95 % confidence interval half-widths of fx, fy, cx, cy as % of their values (OpenCV's measure)."""
    k = sol.camera_matrix
    values = {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]}
    return {n: float(100 * Z95 * sol.std.get(n, 0.0) / abs(v)) for n, v in values.items()}


@dataclass
class PoseError:
    """Expected 95 % error of a marker's position from the intrinsics' uncertainty alone (mm)."""

    marker_mm: float
    distance_mm: float
    depth_mm: float
    lateral_mm: float

    @property
    def total_mm(self) -> float:
        return float(np.hypot(self.depth_mm, self.lateral_mm))

    def to_dict(self) -> dict:
        return {
            "marker_mm": self.marker_mm,
            "distance_mm": self.distance_mm,
            "depth_mm": self.depth_mm,
            "lateral_mm": self.lateral_mm,
            "total_mm": self.total_mm,
        }


def pose_error(camera: CameraModel, std: dict[str, float], marker_mm: float, distance_mm: float) -> PoseError:
    """95 % position error of a ``marker_mm`` marker facing the camera on its axis at ``distance_mm``.

    Linear propagation: the focal lengths (fx and fy together: their errors are strongly correlated
    and move the distance), then cx, then cy, are each moved by their standard deviation, the
    marker's pose solved again (``SOLVEPNP_IPPE_SQUARE``) from the same pixels, and the shifts added in
    quadrature. Corner noise and distortion uncertainty are not included.
    """
    obj = marker_object_points(marker_mm)
    rvec = np.array([np.pi, 0.0, 0.0])  # facing the camera (marker y up, z towards the camera)
    tvec = np.array([0.0, 0.0, distance_mm])
    pix = camera.project(obj, rvec, tvec).reshape(-1, 1, 2)
    var = np.zeros(3)
    for moves in ((("fx", 0, 0), ("fy", 1, 1)), (("cx", 0, 2),), (("cy", 1, 2),)):
        k = camera.camera_matrix.copy()
        for name, r, c in moves:
            k[r, c] += std.get(name, 0.0)
        ok, _, t = cv2.solvePnP(obj, pix, k, camera.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if ok:
            var += (t.ravel() - tvec) ** 2
    sd = np.sqrt(var)
    return PoseError(marker_mm, distance_mm, float(Z95 * sd[2]), float(Z95 * np.hypot(sd[0], sd[1])))


# ------------------------------------------------------------------------------------------ verdict

GOOD, USABLE, REDO = "good", "usable", "redo"
_LEVEL = {GOOD: 0, USABLE: 1, REDO: 2}


def rms_level(rms_px: float) -> str:
    """The level (:data:`GOOD`, :data:`USABLE` or :data:`REDO`) a reprojection RMS in px earns alone."""
    if rms_px >= RULES["usable_rms_px"]:
        return REDO
    return USABLE if rms_px >= RULES["good_rms_px"] else GOOD


def heldout_limit_px(rms_px: float) -> float:
    """The held-out RMS (px) above which a calibration of reprojection RMS ``rms_px`` is overfitted."""
    return max(RULES["heldout_ratio"] * rms_px, rms_px + RULES["heldout_slack_px"])


def heldout_level(heldout_px: float, rms_px: float) -> str:
    """The level a held-out RMS ``heldout_px`` earns alone, for a fit of reprojection RMS ``rms_px``."""
    if heldout_px >= RULES["usable_heldout_px"]:
        return REDO
    return USABLE if heldout_px > heldout_limit_px(rms_px) else GOOD


@dataclass
class Verdict:
    level: str
    reasons: list[str] = field(default_factory=list)
    """Every check that fell short, worst first: ``(level, reason)`` flattened to text."""

    def text(self) -> str:
        if self.level == GOOD:
            return "GOOD: ready to use"
        head = "USABLE" if self.level == USABLE else "REDO"
        return f"{head}: " + "; ".join(self.reasons)


def verdict(
    n_views: int,
    rms_px: float,
    ci_pct: dict[str, float],
    heldout: Heldout | None,
    halves: Halves | None,
    corner_views: Sequence[int],
) -> Verdict:
    """Apply :data:`RULES`; the verdict is the worst level of any check."""
    found: list[tuple[str, str]] = []

    def add(level: str, reason: str) -> None:
        found.append((level, reason))

    r = RULES
    if n_views < r["usable_views"]:
        add(REDO, f"only {n_views} views used (more than 10 needed)")
    elif n_views < r["good_views"]:
        add(USABLE, f"only {n_views} views used (more than 10 needed)")
    rms = rms_level(rms_px)
    if rms == REDO:
        add(
            REDO,
            f"reprojection RMS {rms_px:.2f} px (under 0.5 px needed): blurred views or a wrong board size",
        )
    elif rms == USABLE:
        add(USABLE, f"reprojection RMS {rms_px:.2f} px (under 0.5 px needed)")
    for what, names in (("focal length", ("fx", "fy")), ("principal point", ("cx", "cy"))):
        worst = max(ci_pct[n] for n in names)
        if worst >= r["usable_ci_pct"]:
            add(REDO, f"{what} uncertain to ±{worst:.1f} % (under 5 % needed)")
        elif worst >= r["good_ci_pct"]:
            add(USABLE, f"{what} uncertain to ±{worst:.1f} %")
    if heldout is not None:
        held = heldout_level(heldout.rms_px, rms_px)
        if held == REDO:
            add(REDO, f"views left out of the fit are off by {heldout.rms_px:.2f} px (under 1 px needed)")
        elif held == USABLE:
            add(
                USABLE,
                f"views left out of the fit are off by {heldout.rms_px:.2f} px, "
                f"{heldout.rms_px / rms_px:.1f}x "
                "the fit's RMS (overfitted: more varied views, or --fix-k3)",
            )
    if halves is not None:
        d = halves.difference
        if d.centre_px > r["halves_centre_px"]:
            add(
                USABLE,
                f"calibrations from the two halves of the views differ by {d.centre_px:.2f} px at the centre",
            )
        corner = d.worst_corner_px
        if not np.isfinite(corner):
            add(USABLE, "the distortion folds over near the image corners (overfitted: try --fix-k3)")
        elif corner > r["halves_corner_px"]:
            add(
                USABLE,
                f"calibrations from the two halves of the views differ by {corner:.1f} px at the image "
                "corners",
            )
    short = [n for n, c in zip(CORNER_NAMES, corner_views, strict=True) if c < r["corner_views"]]
    if short:
        add(USABLE, f"too few views near the image corners ({', '.join(short)})")
    found.sort(key=lambda lr: -_LEVEL[lr[0]])
    level = found[0][0] if found else GOOD
    return Verdict(level, [reason for _, reason in found])
