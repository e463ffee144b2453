"""Pose from rendered frames against the known pose, and the frame/angle conventions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from posedetector.geometry.transforms import (
    euler_zyx_deg,
    euler_zyx_to_matrix,
    matrix_to_rvec,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_deg,
    rvec_to_matrix,
)
from posedetector.io.settings import TagSettings
from posedetector.markers.boards import marker_object_points
from posedetector.pantilt.sim.scene import follow_camera
from posedetector.pipeline import PosePipeline
from posedetector.pose.single import MarkerPose, solve_marker_candidates
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame

CAMERA = default_camera(1280, 720)  # has distortion


@pytest.mark.parametrize(
    ("tilt_x", "tilt_y", "spin", "t_mm"),
    [
        (0, 0, 0, (0, 0, 300)),
        (30, 0, 45, (-80, 40, 450)),
        (-20, 35, -120, (120, -60, 600)),
        (50, -20, 170, (60, 90, 380)),
        (10, 55, 10, (-150, -80, 700)),
    ],
)
def test_pose_recovered_from_rendered_frame(tilt_x: float, tilt_y: float, spin: float, t_mm: tuple) -> None:
    side = 60.0
    r = rot_x(tilt_x) @ rot_y(tilt_y) @ FACING_CAMERA @ rot_z(spin)
    truth_r, truth_t = r, np.array(t_mm, dtype=float)
    target = MarkerTarget("DICT_5X5_100", 17, side)
    radiance = Renderer(CAMERA).render([Placement(target, matrix_to_rvec(r), truth_t)], 0.55)
    effects = Effects(blur_sigma_px=0.6, noise_sigma=0.01, shot_noise=0.0, lighting=0.0, clutter=False)
    img = to_uint8(apply_camera(radiance, effects, np.random.default_rng(0)))
    result = PosePipeline(CAMERA, TagSettings("DICT_5X5_100", side)).process(Frame(img, 0, 0.0))
    assert [m.marker_id for m in result.markers] == [17]
    m = result.markers[0]
    dist = np.linalg.norm(truth_t)
    assert np.linalg.norm(m.tvec_mm - truth_t) < 0.015 * dist  # within 1.5 % of the distance
    assert rotation_angle_deg(rvec_to_matrix(m.rvec), truth_r) < 3.0
    assert m.reprojection_error_px < 0.5


def test_cam2marker_is_minus_r_transpose_t() -> None:
    r = rot_z(30) @ rot_x(160)
    t = np.array([10.0, -20.0, 500.0])
    m = MarkerPose(1, "DICT_4X4_50", 50.0, np.zeros((4, 2)), matrix_to_rvec(r), t, 0.0)
    assert np.allclose(m.cam2marker_mm, -r.T @ t)
    # The camera centre maps to the camera origin through marker2cam.
    p = m.marker2cam @ np.append(m.cam2marker_mm, 1.0)
    assert np.allclose(p[:3], 0.0, atol=1e-9)


def test_euler_convention_is_zyx_of_camera_in_marker_rotation() -> None:
    roll, pitch, yaw = 12.0, -25.0, 70.0
    cam_in_marker = euler_zyx_to_matrix(roll, pitch, yaw)
    assert np.allclose(cam_in_marker, rot_z(yaw) @ rot_y(pitch) @ rot_x(roll))
    m = MarkerPose(
        1, "DICT_4X4_50", 50.0, np.zeros((4, 2)), matrix_to_rvec(cam_in_marker.T), np.zeros(3), 0.0
    )
    assert m.euler_deg == pytest.approx((roll, pitch, yaw), abs=1e-9)
    # Gimbal lock: pitch 90° still gives a rotation that rebuilds the matrix.
    r = euler_zyx_to_matrix(30.0, 90.0, 0.0)
    assert np.allclose(euler_zyx_to_matrix(*euler_zyx_deg(r)), r, atol=1e-9)


def test_object_points_order_matches_opencv() -> None:
    pts = marker_object_points(40.0)
    assert pts.tolist() == [[-20, 20, 0], [20, 20, 0], [20, -20, 0], [-20, -20, 0]]


def test_per_id_sizes_scale_the_distance() -> None:
    target = MarkerTarget("DICT_6X6_250", 5, 80.0)
    t = np.array([0.0, 0.0, 600.0])
    img = to_uint8(Renderer(CAMERA).render([Placement(target, matrix_to_rvec(FACING_CAMERA), t)], 0.5))
    frame = Frame(img, 0, 0.0)
    wrong = PosePipeline(CAMERA, TagSettings("DICT_6X6_250", 50.0)).process(frame).markers[0]
    right = PosePipeline(CAMERA, TagSettings("DICT_6X6_250", 50.0, {5: 80.0})).process(frame).markers[0]
    assert right.side_mm == 80.0
    assert right.tvec_mm[2] == pytest.approx(600.0, rel=0.01)
    assert wrong.tvec_mm[2] == pytest.approx(600.0 * 50 / 80, rel=0.01)


def test_stream_keeps_the_consistent_solution_when_ippe_is_ambiguous() -> None:
    # A small, nearly fronto-parallel marker: single frames sometimes pick the mirrored IPPE pose,
    # some of them by an error ratio under AMBIGUOUS (then only the corners' noise tells).
    cam = default_camera(640, 480)
    renderer = Renderer(cam, 3)
    target = MarkerTarget("DICT_6X6_250", 3, 50.0)
    effects = Effects(0.9, 0.025, 0.01, 0.0, False)
    stream = PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0))
    single_flips = stream_flips = 0
    ambiguities = []
    for k in range(80):
        r = rot_x(6) @ rot_y(2 * np.sin(k / 10)) @ FACING_CAMERA
        t = np.array([20 + k * 0.5, -10, 900.0])
        radiance = renderer.render([Placement(target, matrix_to_rvec(r), t)], 0.6)
        frame = Frame(to_uint8(apply_camera(radiance, effects, np.random.default_rng(k))), k, k / 30)
        single = PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0)).process(frame).markers[0]
        streamed = stream.process(frame).markers[0]
        ambiguities.append(single.ambiguity)
        single_flips += rotation_angle_deg(rvec_to_matrix(single.rvec), r) > 10
        stream_flips += rotation_angle_deg(rvec_to_matrix(streamed.rvec), r) > 10
    assert single_flips >= 2  # the sequence really is ambiguous for one-frame IPPE
    assert max(ambiguities) > PosePipeline.AMBIGUOUS
    assert stream_flips == 0


def test_a_frontal_view_that_ippe_square_cannot_solve_still_gets_its_pose() -> None:
    """OpenCV 5's IPPE_SQUARE returns NaN for these corners of a 50 mm marker (found by the follow tests);
    the pose must be finite, reproject onto the corners, and scale with the marker's side."""
    cam = follow_camera(320, 240)
    corners = np.array([(52, 105), (82, 105), (82, 134), (52, 134)], float)
    rvec, tvec, err = solve_marker_candidates(corners, 50.0, cam).solutions[0]
    assert np.isfinite(rvec).all() and np.isfinite(tvec).all() and err < 0.5
    back, _ = cv2.projectPoints(marker_object_points(50.0), rvec, tvec, cam.camera_matrix, cam.dist_coeffs)
    assert np.abs(back.reshape(4, 2) - corners).max() < 0.5
    _, tvec_60, _ = solve_marker_candidates(corners, 60.0, cam).solutions[0]  # solved by IPPE_SQUARE
    assert np.allclose(tvec, tvec_60 * 50.0 / 60.0, rtol=1e-6)
