"""The camera model's own numpy projection against OpenCV's."""

from __future__ import annotations

import numpy as np
import pytest

from posedetector.geometry.camera_model import CameraModel


@pytest.mark.parametrize(
    "dist",
    [
        (0.0, 0.0, 0.0, 0.0),
        (-0.12, 0.06, 0.0004, -0.0003, -0.01),
        (0.2, -0.1, 0.001, 0.002, 0.01, 0.05, -0.02, 0.01),  # rational model
        tuple(np.linspace(-0.02, 0.02, 14)),  # thin prism and tilt: handed to OpenCV
    ],
)
def test_distort_normalized_matches_project_points(dist: tuple) -> None:
    cam = CameraModel(
        np.array([[900.0, 0.0, 640.0], [0.0, 910.0, 360.0], [0.0, 0.0, 1.0]]), np.array(dist), (1280, 720)
    )
    # Many points are distorted in numpy, a few (FEW_POINTS) by OpenCV: both, in any shape.
    for shape in [(3, 50, 2), (2, 2, 2), (4, 2), (0, 2)]:
        xy = np.random.default_rng(0).uniform(-0.8, 0.8, shape)
        flat = xy.reshape(-1, 2)
        obj = np.c_[flat, np.ones(len(flat))]
        expected = cam.project(obj, np.zeros(3), np.zeros(3)) if len(flat) else flat
        np.testing.assert_allclose(cam.distort_normalized(xy), expected.reshape(shape), atol=1e-9)
