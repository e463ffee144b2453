"""The live accuracy estimate: predicted σ of the position against the scatter over fresh noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from posedetector.geometry.transforms import matrix_to_rvec, rot_x
from posedetector.io.settings import TagSettings
from posedetector.pipeline import PosePipeline
from posedetector.pose.single import translation_sigma_mm
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame

CAM = default_camera(1280, 720)


@pytest.mark.parametrize(
    ("size", "t_mm", "tilt", "effects", "bounds"),
    [
        ((1280, 720), (30.0, 20.0, 400.0), 20.0, Effects(0.9, 0.015, 0.012, 0.0, False), (0.75, 1.35)),
        ((1280, 720), (100.0, -50.0, 800.0), 40.0, Effects(1.5, 0.04, 0.02, 0.0, False), (0.75, 1.35)),
        # A 23 px marker: the level's own error counts as much as the scatter of the edge points.
        ((640, 480), (20.0, 10.0, 900.0), 30.0, Effects(0.9, 0.015, 0.012, 0.0, False), (0.5, 1.5)),
    ],
)
def test_predicted_sigma_matches_observed_scatter(
    size: tuple, t_mm: tuple, tilt: float, effects: Effects, bounds: tuple
) -> None:
    cam = default_camera(*size)
    r = rot_x(tilt) @ FACING_CAMERA
    radiance = Renderer(cam, 2).render(
        [Placement(MarkerTarget("DICT_6X6_250", 3, 50.0), matrix_to_rvec(r), np.array(t_mm))], 0.6
    )
    pipe = PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0))
    results = [
        pipe.process(Frame(to_uint8(apply_camera(radiance, effects, np.random.default_rng(k))), k, k / 30))
        for k in range(50)
    ]
    markers = [r.markers[0] for r in results if r.markers and r.markers[0].sigma_mm is not None]
    assert len(markers) >= 40  # OpenCV misses the small marker in a frame or two
    observed = np.array([m.tvec_mm for m in markers]).std(axis=0)
    predicted = np.median([m.sigma_mm for m in markers], axis=0)
    ratio = predicted / observed
    assert np.all((ratio > bounds[0]) & (ratio < bounds[1])), ratio


def test_calibration_uncertainty_adds_depth_error() -> None:
    r = FACING_CAMERA
    t = np.array([0.0, 0.0, 800.0])
    rvec = matrix_to_rvec(r)
    tiny = translation_sigma_mm(rvec, t, 50.0, CAM, 0.01)
    # A focal length known to 1 %: depth is then known to about 1 % (8 mm at 800 mm).
    std = {"fx": 0.01 * CAM.fx, "fy": 0.01 * CAM.fy}
    cam = dataclasses.replace(CAM, extra={"intrinsics_std": std})
    sigma = translation_sigma_mm(rvec, t, 50.0, cam, 0.01)
    assert tiny[2] < 0.5
    assert sigma[2] == pytest.approx(8.0, rel=0.3)


def test_sigma_uses_the_intervals_posedetector_calibrate_writes() -> None:
    rvec, t = matrix_to_rvec(FACING_CAMERA), np.array([0.0, 0.0, 800.0])
    cam = dataclasses.replace(CAM, extra={"fx_ci95_pct": 1.959964, "fy_ci95_pct": 1.959964})  # σ = 1 %
    assert translation_sigma_mm(rvec, t, 50.0, cam, 0.01)[2] == pytest.approx(8.0, rel=0.3)
