"""How precise a pose from one frame can be, and how close a method comes to it.

The Cramér–Rao bound: no unbiased estimator of a marker's pose from one image can scatter less
than ``inverse(Fisher information)``, where the information adds up, over every pixel, how much
the pixel's expected grey level changes with each pose parameter against that pixel's noise.
The expected image comes from the renderer (the same optics as the benchmark frames, without
noise), its derivatives from central differences. Rotations are small turns about the camera's
x, y, z axes (rad); translations are the marker's origin in the camera frame (mm).

Assumes no clipping: pixels pushed past white or black by noise would carry less information.
Used by ``posedetector bench --efficiency`` and the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rvec_to_matrix
from posedetector.sim.effects import Effects, apply_camera, noise_sigma, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.targets import Target

# A pose method maps an image to marker2cam (rvec rad, tvec mm) of the one marker in view, or None.
PoseMethod = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray] | None]

_QUANTIZATION_VAR = (1.0 / 255.0) ** 2 / 12.0
"""Variance an 8-bit image adds by rounding, in full-scale units."""


@dataclass(frozen=True)
class PoseSpread:
    """Standard deviations of a pose: rotation about the camera axes (deg), translation (mm)."""

    rot_deg: np.ndarray
    t_mm: np.ndarray

    @property
    def rot_total_deg(self) -> float:
        return float(np.sqrt((self.rot_deg**2).sum()))


def _perturbed(rvec: np.ndarray, tvec_mm: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose turned by d[:3] rad about the camera axes (about the marker's origin) and moved by
    d[3:] mm."""
    turn = rvec_to_matrix(d[:3])
    return matrix_to_rvec(turn @ rvec_to_matrix(rvec)), tvec_mm + d[3:]


def pose_information(
    camera: CameraModel,
    target: Target,
    rvec: np.ndarray,
    tvec_mm: np.ndarray,
    effects: Effects,
    background: float = 0.6,
    supersample: int = 6,
    gain: float = 1.0,
) -> np.ndarray:
    """(6, 6) Fisher information of (turn about x, y, z in rad; x, y, z in mm) from one frame.

    ``gain`` dims the scene (uneven light, taken as even across the marker) before the blur and
    the noise, as in the rendered frames.

    The steps of the central differences move edges by about a quarter of a pixel: small enough
    for blurred edges to change linearly, large enough that the supersampled coverage of a
    pixel changes smoothly.
    """
    rvec = np.asarray(rvec, np.float64).reshape(3)
    tvec_mm = np.asarray(tvec_mm, np.float64).reshape(3)
    renderer = Renderer(camera, supersample)
    size_mm = float(np.ptp(target.outline_mm(), axis=0).max())
    # Moves are taken across and along the line of sight: a move along it barely changes the image,
    # and as a sum of large camera-axis moves it would be lost in their finite-difference errors
    # (off-axis markers got a range bound 4-13x too small).
    range_mm = float(np.linalg.norm(tvec_mm))
    sight = _sight_axes(tvec_mm)  # (3, 3): columns across, across, along
    size_px = camera.fx * size_mm / range_mm
    lateral_mm = 0.25 * range_mm / camera.fx  # a quarter pixel sideways
    # Turns and range: the pattern's rim (half its size from the centre) moves a quarter pixel.
    steps = np.array([0.5 / size_px] * 3 + [lateral_mm, lateral_mm, 0.5 * range_mm / size_px])
    blur_only = replace(effects, noise_sigma=0.0, shot_noise=0.0, lighting=0.0)

    def expected(d: np.ndarray) -> np.ndarray:
        rv, tv = _perturbed(rvec, tvec_mm, np.concatenate([d[:3], sight @ d[3:]]))
        img = renderer.render([Placement(target, rv, tv)], background) * np.float32(gain)
        return apply_camera(img, blur_only, np.random.default_rng(0)).astype(np.float64)

    weight = 1.0 / (noise_sigma(expected(np.zeros(6)), effects) ** 2 + _QUANTIZATION_VAR)
    grads = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = steps[k]
        grads.append(((expected(d) - expected(-d)) / (2.0 * steps[k])).ravel())
    jac = np.stack(grads, axis=1)  # (pixels, 6): per turn, and per mm across / along the sight line
    info = (jac * weight.ravel()[:, None]).T @ jac
    # To camera-axis moves: the sight-line coordinates of a camera move m are sightᵀ m.
    to_sight = np.eye(6)
    to_sight[3:, 3:] = sight.T
    return to_sight.T @ info @ to_sight


def _sight_axes(tvec_mm: np.ndarray) -> np.ndarray:
    """Orthonormal columns: two directions across the line of sight to ``tvec_mm``, then along it."""
    along = tvec_mm / np.linalg.norm(tvec_mm)
    helper = np.array([1.0, 0.0, 0.0]) if abs(along[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    across = np.cross(along, helper)
    across /= np.linalg.norm(across)
    return np.stack([across, np.cross(along, across), along], axis=1)


def cramer_rao(
    camera: CameraModel,
    target: Target,
    rvec: np.ndarray,
    tvec_mm: np.ndarray,
    effects: Effects,
    background: float = 0.6,
) -> PoseSpread:
    """The smallest standard deviations any unbiased estimator of the pose can reach from one frame."""
    cov = np.linalg.inv(pose_information(camera, target, rvec, tvec_mm, effects, background))
    sd = np.sqrt(np.diag(cov))
    return PoseSpread(np.degrees(sd[:3]), sd[3:])


def observed_spread(
    method: PoseMethod,
    camera: CameraModel,
    target: Target,
    rvec: np.ndarray,
    tvec_mm: np.ndarray,
    effects: Effects,
    draws: int,
    background: float = 0.6,
    seed: int = 0,
) -> tuple[PoseSpread, int]:
    """Standard deviations of ``method``'s poses over ``draws`` frames of the same still view,
    each with fresh noise; and how many frames gave a pose."""
    rvec = np.asarray(rvec, np.float64).reshape(3)
    tvec_mm = np.asarray(tvec_mm, np.float64).reshape(3)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec_mm)], background)
    rng = np.random.default_rng(seed)
    r_true = rvec_to_matrix(rvec)
    turns, moves = [], []
    for _ in range(draws):
        pose = method(to_uint8(apply_camera(radiance, effects, rng)))
        if pose is None:
            continue
        rv, tv = pose
        # The error as a turn about the camera axes, like the bound's parameters.
        turns.append(cv2.Rodrigues(rvec_to_matrix(np.asarray(rv).reshape(3)) @ r_true.T)[0].ravel())
        moves.append(np.asarray(tv, np.float64).reshape(3))
    if len(moves) < 2:
        return PoseSpread(np.full(3, np.nan), np.full(3, np.nan)), len(moves)
    return PoseSpread(np.degrees(np.std(turns, axis=0)), np.std(moves, axis=0)), len(moves)


@dataclass(frozen=True)
class ErrorFloor:
    """What an unbiased method scattering exactly as the bound allows would score on a set of views."""

    median_t_mm: float
    p90_t_mm: float
    median_rot_deg: float
    views: int


View = (
    tuple[CameraModel, Target, np.ndarray, np.ndarray]
    | tuple[CameraModel, Target, np.ndarray, np.ndarray, float]
)
"""(camera, target, marker2cam rvec rad, tvec mm) and, optionally, the light's gain on it."""


def error_floor(views: Iterable[View], effects: Effects, draws: int = 200, seed: int = 0) -> ErrorFloor:
    """Median and 90th percentile of the translation error (mm) and median rotation error (deg)
    of an efficient estimator on ``views``: errors drawn from each view's Cramér–Rao covariance.

    The accuracy goals are medians and percentiles over many views, so this says whether a goal
    can be met at all, and how close to the bound a method must come to meet it.
    """
    rng = np.random.default_rng(seed)
    t_err, rot_err = [], []
    for camera, target, rvec, tvec, *gain in views:
        cov = np.linalg.inv(
            pose_information(camera, target, rvec, tvec, effects, gain=gain[0] if gain else 1.0)
        )
        d = rng.standard_normal((draws, 6)) @ np.linalg.cholesky(cov).T
        t_err.append(np.linalg.norm(d[:, 3:], axis=1))
        rot_err.append(np.degrees(np.linalg.norm(d[:, :3], axis=1)))  # small turns: angle = |turn|
    if not t_err:
        return ErrorFloor(math.nan, math.nan, math.nan, 0)
    t, r = np.concatenate(t_err), np.concatenate(rot_err)
    return ErrorFloor(float(np.median(t)), float(np.percentile(t, 90)), float(np.median(r)), len(t_err))
