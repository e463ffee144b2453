"""The Cramér-Rao bound that ``posedetector bench --efficiency`` compares against.

It is the least any unbiased method can scatter, so real methods must land above it, and it
must follow the noise the way Fisher information does.
"""

from __future__ import annotations

import numpy as np
import pytest

from posedetector.evaluation.bench import SCENARIOS, accuracy_floor, pipeline_method, single_marker
from posedetector.evaluation.cramer_rao import cramer_rao, error_floor, observed_spread, pose_information
from posedetector.evaluation.truth import plain_opencv
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rvec_to_matrix
from posedetector.io.settings import TagSettings
from posedetector.pipeline import PosePipeline
from posedetector.sim.effects import Effects
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget

CAMERA = default_camera(640, 480)
TARGET = MarkerTarget("DICT_6X6_250", 3, 50.0)
RVEC = matrix_to_rvec(rot_x(45.0) @ FACING_CAMERA)
TVEC = np.array([-40.0, 20.0, 500.0])
WEBCAM = Effects(0.9, 0.015, 0.012, 0.0, False)


@pytest.fixture(scope="module")
def bound():
    return cramer_rao(CAMERA, TARGET, RVEC, TVEC, WEBCAM)


@pytest.mark.parametrize("name", ["posedetector", "opencv-apriltag"])
def test_real_methods_scatter_more_than_the_bound(bound, name: str) -> None:
    if name == "posedetector":
        method = pipeline_method(PosePipeline(CAMERA, TagSettings("DICT_6X6_250", 50.0)))
    else:
        method = plain_opencv(CAMERA, "DICT_6X6_250", 50.0, "apriltag")
    spread, posed = observed_spread(
        single_marker(method, TARGET.marker_id), CAMERA, TARGET, RVEC, TVEC, WEBCAM, draws=24
    )
    assert posed == 24
    assert np.all(spread.t_mm > bound.t_mm)
    assert spread.rot_total_deg > bound.rot_total_deg
    # Not vacuous: the bound is within reach of real methods (ours is 1.5-3x it, APRILTAG 4-6x).
    assert spread.t_mm[2] < 10.0 * bound.t_mm[2]


def test_bound_follows_the_noise(bound) -> None:
    noisier = Effects(0.9, 0.030, 0.024, 0.0, False)
    doubled = cramer_rao(CAMERA, TARGET, RVEC, TVEC, noisier)
    # Twice the noise, half the information per pixel: twice the spread (8-bit rounding aside).
    np.testing.assert_allclose(doubled.t_mm / bound.t_mm, 2.0, rtol=0.03)
    np.testing.assert_allclose(doubled.rot_deg / bound.rot_deg, 2.0, rtol=0.03)


def test_bound_grows_with_distance(bound) -> None:
    # Twice as far, the marker covers a quarter of the pixels and each pixel of it is twice the size:
    # the depth spread grows much faster than the distance.
    far = cramer_rao(CAMERA, TARGET, RVEC, TVEC * 2.0, WEBCAM)
    assert far.t_mm[2] > 4.0 * bound.t_mm[2]
    assert far.rot_total_deg > 2.0 * bound.rot_total_deg


def test_bound_off_axis_is_not_lost_in_finite_differences() -> None:
    # A move along the line of sight barely changes the image. As a sum of camera-axis moves its
    # information drowned in their finite-difference errors: a marker 30 degrees off axis got a
    # range bound 4x smaller than the same marker on axis. Same view, same range: same bound.
    rvec = matrix_to_rvec(rot_x(20.0) @ FACING_CAMERA)
    ray = np.array([-0.40, -0.30, 0.87])
    ray /= np.linalg.norm(ray)

    def range_sd(tvec: np.ndarray) -> float:
        # The marker turned with the sight line, so the camera sees it the same way.
        z = np.array([0.0, 0.0, 1.0])
        axis = np.cross(z, tvec / np.linalg.norm(tvec))
        sin = min(float(np.linalg.norm(axis)), 1.0)
        turn = rvec_to_matrix(axis / max(sin, 1e-12) * np.arcsin(sin))
        info = pose_information(CAMERA, TARGET, matrix_to_rvec(turn @ rvec_to_matrix(rvec)), tvec, WEBCAM)
        u = np.concatenate([np.zeros(3), tvec / np.linalg.norm(tvec)])
        return float(np.sqrt(u @ np.linalg.inv(info) @ u))

    on_axis, off_axis = range_sd(np.array([0.0, 0.0, 800.0])), range_sd(800.0 * ray)
    assert 0.6 < off_axis / on_axis < 1.6


def test_dimmer_light_loosens_the_bound() -> None:
    # With read noise only, half the light halves the contrast against the same noise: twice the
    # scatter. With shot noise too, the noise drops with the light, so less than twice.
    read_only = Effects(0.9, 0.015, 0.0, 0.0, False)
    full = np.linalg.inv(pose_information(CAMERA, TARGET, RVEC, TVEC, read_only))
    half = np.linalg.inv(pose_information(CAMERA, TARGET, RVEC, TVEC, read_only, gain=0.5))
    assert np.sqrt(np.diag(half) / np.diag(full)) == pytest.approx(2.0, rel=0.02)
    shot = np.linalg.inv(pose_information(CAMERA, TARGET, RVEC, TVEC, WEBCAM, gain=0.5))
    ratio = np.sqrt(
        np.diag(shot) / np.diag(np.linalg.inv(pose_information(CAMERA, TARGET, RVEC, TVEC, WEBCAM)))
    )
    assert (ratio > 1.6).all() and (ratio < 1.95).all()


def test_error_floor_scales_with_the_bound(bound) -> None:
    # Depth dominates a near-frontal view's error, so its p90 is that of one normal variable.
    floor = error_floor([(CAMERA, TARGET, RVEC, TVEC)], WEBCAM, draws=4000)
    assert floor.views == 1
    assert floor.p90_t_mm == pytest.approx(1.645 * bound.t_mm[2], rel=0.1)


def test_methods_score_worse_than_the_floor() -> None:
    rows = accuracy_floor(6, lambda s: None, [s for s in SCENARIOS if s.name == "480p"])
    assert [r.refine for r in rows] == ["edges", "model"]
    for row in rows:
        assert row.floor.views == 6
        # A lower bound that real methods do not reach, and not a vacuous one.
        assert row.floor.median_t_mm < row.ours.median_t_mm < 10.0 * row.floor.median_t_mm
        assert row.floor.median_rot_deg < row.ours.median_rot_deg < 10.0 * row.floor.median_rot_deg
