"""Temporal filter: less jitter on a still marker, little lag on a moving one (rendered streams)."""

from __future__ import annotations

import numpy as np
import pytest

from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_z, rotation_angle_deg, rvec_to_matrix
from posedetector.io.settings import TagSettings
from posedetector.pipeline import PosePipeline
from posedetector.pose.filters import OneEuro, PoseFilter
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame

CAM = default_camera(1280, 720)
EFFECTS = Effects(0.9, 0.015, 0.012, 0.0, False)
R = rot_x(20) @ FACING_CAMERA


def _stream(positions: list[np.ndarray], fps: float = 30.0):
    renderer = Renderer(CAM, 2)
    target = MarkerTarget("DICT_6X6_250", 3, 50.0)
    cache: dict[tuple, np.ndarray] = {}
    for k, t in enumerate(positions):
        key = tuple(t)
        if key not in cache:
            cache[key] = renderer.render([Placement(target, matrix_to_rvec(R), t)], 0.6)
        yield Frame(to_uint8(apply_camera(cache[key], EFFECTS, np.random.default_rng(k))), k, k / fps)


def test_still_marker_jitter_is_three_times_lower() -> None:
    frames = list(_stream([np.array([30.0, 20.0, 600.0])] * 60))
    raw = PosePipeline(CAM, TagSettings("DICT_6X6_250", 50.0))
    filtered = PosePipeline(CAM, TagSettings("DICT_6X6_250", 50.0), pose_filter=PoseFilter())
    raw_t = np.array([raw.process(f).markers[0].tvec_mm for f in frames])[15:]
    filt = [filtered.process(f).markers[0] for f in frames][15:]
    filt_t = np.array([m.tvec_mm for m in filt])
    jitter_raw = float(np.linalg.norm(raw_t.std(axis=0)))
    jitter_filt = float(np.linalg.norm(filt_t.std(axis=0)))
    assert jitter_raw > 0.0
    assert jitter_raw / jitter_filt >= 3.0, (jitter_raw, jitter_filt)
    assert np.linalg.norm(filt_t.mean(axis=0) - [30.0, 20.0, 600.0]) < 0.5  # no bias from smoothing
    assert max(rotation_angle_deg(rvec_to_matrix(m.rvec), R) for m in filt) < 0.5


def test_moving_marker_lag_is_under_one_frame() -> None:
    speed = 200.0  # mm/s
    truth = [np.array([-150.0 + speed * k / 30, 20.0, 600.0]) for k in range(45)]
    pipe = PosePipeline(CAM, TagSettings("DICT_6X6_250", 50.0), pose_filter=PoseFilter())
    lag = [t[0] - pipe.process(f).markers[0].tvec_mm[0] for f, t in zip(_stream(truth), truth, strict=True)]
    steady = np.median(lag[10:])
    assert 0 <= steady < speed / 30  # behind, by less than one frame's motion


def test_rotating_marker_lag_is_under_one_frame() -> None:
    renderer = Renderer(CAM, 2)
    target = MarkerTarget("DICT_6X6_250", 3, 50.0)
    pipe = PosePipeline(CAM, TagSettings("DICT_6X6_250", 50.0), pose_filter=PoseFilter())
    lag = []
    for k in range(40):
        r = rot_z(30.0 * k / 30) @ R  # 30°/s about the optical axis
        radiance = renderer.render([Placement(target, matrix_to_rvec(r), np.array([30.0, 20.0, 600.0]))], 0.6)
        frame = Frame(to_uint8(apply_camera(radiance, EFFECTS, np.random.default_rng(k))), k, k / 30)
        lag.append(rotation_angle_deg(rvec_to_matrix(pipe.process(frame).markers[0].rvec), r))
    assert np.median(lag[10:]) < 1.0  # one frame's rotation at 30°/s


def test_one_euro_on_a_step_and_restart() -> None:
    f = OneEuro(1.0, 0.0)
    assert f(np.array([0.0]), 0.0)[0] == 0.0
    vals = [f(np.array([10.0]), k / 30)[0] for k in range(1, 60)]
    assert 0 < vals[0] < 10 and vals[-1] == pytest.approx(10.0, abs=0.05)
    assert all(a <= b for a, b in zip(vals, vals[1:], strict=False))  # monotone, no overshoot
    assert f(np.array([5.0]), 0.0)[0] == 5.0  # time went backwards: start afresh
