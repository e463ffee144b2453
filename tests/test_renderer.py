"""The renderer is the project's ground truth: prove it against OpenCV's own detectors and projection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y, rot_z
from posedetector.markers.detector import MarkerDetector
from posedetector.sim.effects import to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.targets import CharucoTarget, ChessboardTarget, MarkerTarget

DISTORTED = CameraModel.from_focal(1280, 720, 900, dist=(-0.25, 0.08, 0.001, -0.0005, 0.0))


def board_pose(board: ChessboardTarget, ax: float, ay: float, az: float, z: float) -> Placement:
    r = rot_x(ax) @ rot_y(ay) @ rot_z(az)
    centre = board.corners_mm().mean(axis=0)
    return Placement(board, matrix_to_rvec(r), np.array([0.0, 0.0, z]) - r @ centre)


@pytest.mark.parametrize("pose", [(0, 0, 0, 500), (20, 10, 5, 550), (-25, 15, -10, 600), (10, -30, 30, 450)])
def test_chessboard_corners_match_projection_within_0_05px(pose: tuple[float, ...]) -> None:
    board = ChessboardTarget(9, 6, 25.0)
    p = board_pose(board, *pose)
    img = to_uint8(Renderer(DISTORTED, supersample=4).render([p], background=0.6))
    found, corners = cv2.findChessboardCornersSB(img, (9, 6), flags=cv2.CALIB_CB_ACCURACY)
    assert found
    truth = DISTORTED.project(board.corners_mm(), p.rvec, p.tvec_mm)
    detected = corners.reshape(-1, 2)
    d = np.linalg.norm(detected[:, None, :] - truth[None, :, :], axis=2)
    assert len(set(d.argmin(axis=1))) == 54  # one detected corner per true corner
    rms = float(np.sqrt(np.mean(d.min(axis=1) ** 2)))
    assert rms < 0.05, f"SB corners {rms:.4f} px RMS from projectPoints"


def test_subpixel_rays_match_direct_undistortion() -> None:
    r = Renderer(DISTORTED, supersample=4)
    rays = r.rays(0, 0, 40, 30)  # the strongly distorted top-left corner
    ss = 4
    vv, uu = np.mgrid[0 : 30 * ss, 0 : 40 * ss]
    pix = np.stack([(uu + 0.5) / ss - 0.5, (vv + 0.5) / ss - 0.5], axis=-1).reshape(-1, 2)
    direct = DISTORTED.undistort_to_normalized(pix).reshape(30 * ss, 40 * ss, 2)
    err_px = np.abs(rays - direct).max() * DISTORTED.fx
    assert err_px < 2e-3


def test_pixel_centres_are_at_integer_coordinates() -> None:
    cam = CameraModel.from_focal(40, 40, 100.0, cx=0.0, cy=0.0)
    board = ChessboardTarget(1, 1, 10.0, margin_squares=0)  # 2x2 squares of 10 mm, top-left black
    # At z = 100 mm, 1 mm = 1 px; the inner corner (board origin) at (19.5, 19.5) px puts the
    # outer corner at (9.5, 9.5): black squares cover pixels 10..19 and 20..29 (diagonally).
    p = Placement(board, np.zeros(3), np.array([19.5, 19.5, 100.0]))
    img = Renderer(cam, supersample=8).render([p], background=1.0).astype(np.float64)
    dark = 1.0 - img
    assert dark.sum() == pytest.approx(200.0, abs=0.05)  # area is conserved by the anti-aliasing
    assert np.allclose(img[11:19, 11:19], 0.0, atol=1e-4) and np.allclose(img[21:29, 11:19], 1.0, atol=1e-4)
    q = dark[:20, :20]
    vv, uu = np.mgrid[0:20, 0:20]
    centroid = ((q * uu).sum() / q.sum(), (q * vv).sum() / q.sum())
    assert centroid == pytest.approx((14.5, 14.5), abs=0.01)
    # Half a pixel to the right: pixel 10 is half covered.
    p2 = Placement(board, np.zeros(3), np.array([20.0, 19.5, 100.0]))
    img2 = Renderer(cam, supersample=8).render([p2], background=1.0)
    assert img2[15, 10] == pytest.approx(0.5, abs=0.02)


@pytest.mark.parametrize(
    "dictionary", ["DICT_4X4_50", "DICT_6X6_250", "DICT_APRILTAG_36h11", "DICT_ARUCO_ORIGINAL"]
)
def test_rendered_marker_corners_match_projection(dictionary: str) -> None:
    target = MarkerTarget(dictionary, 3, 60.0)
    r = rot_x(180 + 25) @ rot_y(15)
    p = Placement(target, matrix_to_rvec(r), np.array([30.0, -20.0, 400.0]))
    img = to_uint8(Renderer(DISTORTED).render([p], background=0.5))
    dets = MarkerDetector(dictionary, "subpix").detect(img)
    assert [d.marker_id for d in dets] == [3]
    truth = DISTORTED.project(target.corners_mm(), p.rvec, p.tvec_mm)
    assert np.abs(dets[0].corners_px - truth).max() < 0.6  # OpenCV's own corner bias, not the renderer's


def test_charuco_board_frame_matches_opencv() -> None:
    target = CharucoTarget(5, 7, 40.0, 20.0, "DICT_6X6_250")
    r = rot_x(20) @ rot_y(-10)
    centre = np.array([100.0, 140.0, 0.0])
    p = Placement(target, matrix_to_rvec(r), np.array([0.0, 0.0, 650.0]) - r @ centre)
    img = to_uint8(Renderer(DISTORTED).render([p], background=0.5))
    det = cv2.aruco.CharucoDetector(target.board())
    ch_corners, ch_ids, _, marker_ids = det.detectBoard(img)
    assert marker_ids is not None and len(marker_ids) == 17
    assert ch_ids is not None and len(ch_ids) == 24
    truth = DISTORTED.project(target.corners_mm(), p.rvec, p.tvec_mm)
    err = np.linalg.norm(ch_corners.reshape(-1, 2) - truth[ch_ids.ravel()], axis=1)
    assert err.max() < 0.15


def test_target_behind_camera_is_not_drawn() -> None:
    target = MarkerTarget("DICT_6X6_250", 1, 50.0)
    p = Placement(target, matrix_to_rvec(rot_x(180)), np.array([0.0, 0.0, -300.0]))
    img = Renderer(DISTORTED).render([p], background=0.25)
    assert np.all(img == np.float32(0.25))
