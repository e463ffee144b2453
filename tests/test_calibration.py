"""Calibration measured against truth: rendered views of a known distorted camera, and OpenCV's real photos.

Every number here is a real OpenCV result on rendered or real images; nothing is mocked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.calibration import (
    CalibrationError,
    CaptureSession,
    Detection,
    ModelOptions,
    PatternDetector,
    PatternSpec,
    ViewSet,
    calibrate,
    compare_models,
    detect_views,
    pose_error,
    view_params,
)
from posedetector.calibration import coverage as cov
from posedetector.calibration.capture import BLURRED, KEPT, SIMILAR
from posedetector.calibration.patterns import to_gray
from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import rvec_to_matrix
from posedetector.io.settings import CameraSettings
from posedetector.sim.boards import WavingBoard
from posedetector.sim.effects import Effects
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import board_target
from posedetector.sources.synthetic_board import SyntheticBoardSource

CAMERA = default_camera(1280, 720)  # fx = fy = 915 px, mild barrel distortion with k3
CHESS = PatternSpec("chessboard", 9, 6, 25.0)
CHARUCO = PatternSpec("charuco", 5, 7, 40.0, 20.0, "DICT_6X6_250")
PUBLISHED = {"fx": 452.51072219637672, "fy": 456.76707935146891, "rms": 0.18234905535936044}


@dataclass
class Rendered:
    board: WavingBoard
    images: list[tuple[str, np.ndarray]]
    viewset: ViewSet


def _render(spec: PatternSpec, n: int, seed: int, **board_kw: object) -> Rendered:
    """``n`` still poses of a board waved in front of CAMERA, with the webcam's blur and noise."""
    board = WavingBoard(board_target(spec.geometry()), CAMERA, seed=seed, supersample=2, **board_kw)
    images = []
    for k in range(n):
        images.append((f"view_{k:02d}", board.render_key(k)))
    return Rendered(board, images, detect_views(images, spec))


@pytest.fixture(scope="module")
def chess() -> Rendered:
    return _render(CHESS, 20, seed=1, partial_fraction=0.0)


@pytest.fixture(scope="module")
def charuco() -> Rendered:
    return _render(CHARUCO, 25, seed=0)


def _assert_close_to_truth(camera: CameraModel) -> float:
    k, t = camera.camera_matrix, CAMERA.camera_matrix
    assert abs(k[0, 0] / t[0, 0] - 1) < 0.003, f"fx {k[0, 0]:.2f} vs {t[0, 0]:.2f}"
    assert abs(k[1, 1] / t[1, 1] - 1) < 0.003, f"fy {k[1, 1]:.2f} vs {t[1, 1]:.2f}"
    assert abs(k[0, 2] - t[0, 2]) < 3.0 and abs(k[1, 2] - t[1, 2]) < 3.0
    diff = compare_models(camera, CAMERA, fit_fraction=0.8)
    assert diff.max_px < 0.3, f"projection differs by up to {diff.max_px:.3f} px over the central 80 %"
    return diff.max_px


def _tilt_deg(rvec: np.ndarray) -> float:
    return math.degrees(math.acos(abs(rvec_to_matrix(rvec)[2, 2])))


# ------------------------------------------------------------------------------- measured on truth


def test_chessboard_20_tilted_blurred_views_recover_the_camera(chess: Rendered) -> None:
    tilts = [_tilt_deg(chess.board.key_pose(k)[0]) for k in range(20)]
    assert max(tilts) > 40 and max(tilts) <= 50.5  # tilted up to 50 degrees
    result = calibrate(chess.viewset)
    assert len(result.used) == 20 and not result.all_rejected
    _assert_close_to_truth(result.camera)
    assert result.rms_px < 0.1
    assert result.heldout is not None and result.rms_px <= result.heldout.rms_px < 1.5 * result.rms_px
    assert result.halves is not None and result.halves.difference.centre_px < 0.2
    assert result.verdict.level in ("good", "usable")


def test_charuco_partial_and_occluded_views_recover_the_camera(charuco: Rendered) -> None:
    vs = charuco.viewset
    partial = [v for v in vs.views if v.n_corners < CHARUCO.n_corners]
    hands = [k for k in range(25) if charuco.board.key_hand(k) is not None]
    assert len(partial) >= 5 and len(hands) >= 5  # really partial / occluded views
    result = calibrate(vs)
    assert len(result.used) >= 22
    _assert_close_to_truth(result.camera)


def _warp(image: np.ndarray, amplitude_px: float = 3.0, wavelength_px: float = 250.0) -> np.ndarray:
    """The view of a bent board: a smooth displacement no camera model can explain."""
    h, w = image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    mx = xx + amplitude_px * np.sin(2 * np.pi * yy / wavelength_px)
    my = yy + amplitude_px * np.sin(2 * np.pi * xx / wavelength_px)
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def test_a_wrong_detection_and_a_blurred_view_are_rejected_and_named(chess: Rendered) -> None:
    board = chess.board
    bent = ("bent_board.png", _warp(board.render_key(3, noise_key=100)))
    blurred = ("blurred.png", board.render_key(5, Effects(blur_sigma_px=4.0), noise_key=101))
    images = chess.images[:10] + [bent] + chess.images[10:] + [blurred]
    vs = detect_views(images, CHESS)
    result = calibrate(vs)
    reasons = {r.name: r.reason for r in result.all_rejected}
    assert set(reasons) == {"bent_board.png", "blurred.png"}
    assert reasons["blurred.png"].startswith("blurred: edges") and "limit 4 px" in reasons["blurred.png"]
    assert (
        "reprojection error" in reasons["bent_board.png"] and "wrong detection" in reasons["bent_board.png"]
    )
    _assert_close_to_truth(result.camera)
    text = "\n".join(result.report_lines())
    assert "bent_board.png: reprojection error" in text and "blurred.png: blurred" in text


def test_real_charuco_photos_match_opencvs_published_calibration(real_data: Path) -> None:
    folder = real_data / "charuco-opencv-tutorial"
    images = [(f"img_0{i}.jpg", cv2.imread(str(folder / f"img_0{i}.jpg"))) for i in range(4)]
    calls: list[tuple[str, int, int]] = []
    vs = detect_views(images, CHARUCO, progress=lambda *a: calls.append(a), total=4)
    assert [v.n_corners for v in vs.views] == [24, 24, 24, 24]
    assert vs.first_pass_rms_px is not None  # calibrated from the markers first, as OpenCV's sample
    result = calibrate(vs, name="tutorial", progress=lambda *a: calls.append(a))
    assert [c for c in calls if c[0] == "detect"] == [("detect", i, 4) for i in range(1, 5)]
    assert {"solve", "validate"} <= {c[0] for c in calls} and calls[-1][1] == calls[-1][2]
    k = result.camera.camera_matrix
    assert abs(k[0, 0] / PUBLISHED["fx"] - 1) < 0.01 and abs(k[1, 1] / PUBLISHED["fy"] - 1) < 0.01
    assert abs(result.rms_px - PUBLISHED["rms"]) < 0.02
    # Four views are too few: the report says so, and why.
    assert result.verdict.level == "redo"
    assert any("only 4 views" in r for r in result.verdict.reasons)
    assert any(r.startswith("focal length uncertain to ±") for r in result.verdict.reasons)


# ---------------------------------------------------------------------------------- the pieces


def test_sharpness_agrees_with_opencv_and_grows_with_blur(chess: Rendered) -> None:
    board = chess.board
    ours, theirs = [], []
    for sigma in (0.5, 1.0, 2.0, 4.0):
        gray = to_gray(board.render_key(0, Effects(blur_sigma_px=sigma), noise_key=7))
        det = PatternDetector(CHESS).detect(gray)
        assert det is not None and det.sharpness_px is not None
        ours.append(det.sharpness_px)
        corners = det.corners_px.reshape(-1, 1, 2).astype(np.float32)
        theirs.append(cv2.estimateChessboardSharpness(gray, CHESS.grid, corners)[0][0])
    assert all(a < b for a, b in zip(ours, ours[1:], strict=False))
    np.testing.assert_allclose(ours, theirs, rtol=0.15)


def test_charuco_sharpness_works_on_partial_views(charuco: Rendered) -> None:
    partial = [v for v in charuco.viewset.views if v.n_corners < CHARUCO.n_corners]
    assert partial and all(v.sharpness_px is not None and 1.0 < v.sharpness_px < 3.5 for v in partial)


def test_view_params_follow_ros() -> None:
    w, h = 1280, 720
    grid = CHESS.grid

    def det_at(rvec: np.ndarray, tvec: np.ndarray) -> Detection:
        pts = CAMERA.project(CHESS.object_points(), rvec, tvec)
        return Detection("x", (w, h), np.arange(CHESS.n_corners), pts, CHESS.object_points())

    centre = -CHESS.object_points().mean(axis=0) + np.array([0, 0, 600.0])
    frontal = view_params(det_at(np.zeros(3), centre), grid)
    assert frontal is not None
    assert frontal.x == pytest.approx(0.5, abs=0.01) and frontal.y == pytest.approx(0.5, abs=0.01)
    assert frontal.skew < 0.02
    pts = det_at(np.zeros(3), centre).corners_px
    quad = pts[[0, 8, 53, 45]]
    d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    assert frontal.size == pytest.approx(math.sqrt(area / (w * h)), rel=1e-6)
    tilted = view_params(det_at(np.array([0.6, 0.6, 0.0]), centre), grid)
    assert tilted is not None and tilted.skew > 0.1
    bars = cov.bars([frontal, tilted])
    assert [b.name for b in bars] == ["X", "Y", "Size", "Skew"]
    assert bars[3].progress == pytest.approx(min(tilted.skew / 0.5, 1.0))  # small skews are not rewarded


def test_partial_charuco_rectangle_is_the_largest_present() -> None:
    # Corner grid 4 x 6; rows 0-1 complete, then only columns 1-2 down to row 4: the tall rectangle
    # (columns 1-2, rows 0-4, area 4) beats the wide one (columns 0-3, rows 0-1, area 3).
    ids = np.array([0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 13, 14, 17, 18])
    pts = np.random.default_rng(0).uniform(0, 400, (len(ids), 2))
    det = Detection("p", (640, 480), ids, pts, np.zeros((len(ids), 3)))
    quad = cov.outer_corners(det, CHARUCO.grid)
    pos = {int(i): k for k, i in enumerate(ids)}
    assert quad is not None
    np.testing.assert_array_equal(quad, pts[[pos[1], pos[2], pos[18], pos[17]]])


def test_pose_error_follows_focal_and_centre_uncertainty() -> None:
    std = {"fx": 0.9, "fy": 0.9, "cx": 1.5, "cy": 1.5}
    near = pose_error(CAMERA, std, 50.0, 500.0)
    far = pose_error(CAMERA, std, 50.0, 1000.0)
    assert near.depth_mm == pytest.approx(1.96 * 500 * 0.9 / 915, rel=0.05)  # distance scales with f
    assert near.lateral_mm == pytest.approx(1.96 * 500 * 1.5 * math.sqrt(2) / 915, rel=0.05)
    assert far.depth_mm == pytest.approx(2 * near.depth_mm, rel=0.02)


def test_model_comparison_absorbs_a_rotation_but_not_a_focal_change() -> None:
    k = CAMERA.camera_matrix.copy()
    k[0, 2] += 0.5  # a shift of the principal point is nearly a rotation (but moves the distortion centre)
    shifted = CameraModel(k, CAMERA.dist_coeffs, CAMERA.image_size)
    d = compare_models(shifted, CAMERA)
    assert d.max_px < 0.1 and d.centre_px < 0.05 and d.rotation_deg > 0.02
    k = CAMERA.camera_matrix.copy()
    k[0, 0] *= 1.003
    longer = CameraModel(k, CAMERA.dist_coeffs, CAMERA.image_size)
    d = compare_models(longer, CAMERA)
    assert 0.5 < d.worst_corner_px < 3.0 and d.centre_px < 0.05


def test_model_options_fix_parameters(chess: Rendered) -> None:
    vs = chess.viewset
    rendered_views = ViewSet(vs.spec, vs.image_size, vs.views[:8], n_images=8, source="first 8")
    fixed = calibrate(rendered_views, ModelOptions(fix_k3=True, zero_tangent=True, fix_aspect=True))
    d = fixed.camera.dist_coeffs
    assert d[4] == 0 and d[2] == 0 and d[3] == 0 and fixed.camera.fx == pytest.approx(fixed.camera.fy)
    rational = calibrate(rendered_views, ModelOptions("rational"))
    assert rational.camera.dist_coeffs.size == 8 and "k6" in rational.solution.std


def test_pattern_specs_refuse_nonsense() -> None:
    with pytest.raises(InputError, match="INNER"):
        PatternSpec("chessboard", 1, 6, 25.0)
    with pytest.raises(InputError, match="--marker-mm"):
        PatternSpec("charuco", 5, 7, 40.0)
    with pytest.raises(InputError, match="smaller than --square-mm"):
        PatternSpec("charuco", 5, 7, 40.0, 45.0)
    with pytest.raises(InputError, match="needs 50 markers but DICT_4X4_50 has only 50|markers but"):
        PatternSpec("charuco", 11, 11, 20.0, 10.0, "DICT_4X4_50")
    with pytest.raises(InputError, match="unknown pattern"):
        PatternSpec("circles", 4, 11, 20.0)


def test_too_few_views_is_an_error_that_says_how_many() -> None:
    board = WavingBoard(
        board_target(CHESS.geometry()), default_camera(640, 480), seed=4, partial_fraction=0.0
    )
    images = [(f"v{k}", board.render_key(k)) for k in range(3)]
    with pytest.raises(CalibrationError, match=r"usable in only 3 of 3 images: at least 4 views"):
        detect_views(images, CHESS)


# ------------------------------------------------------------------------------------- capture


def test_capture_session_keeps_sharp_views_that_differ() -> None:
    settings = CameraSettings("synthetic-board:2", 640, 480)
    source = SyntheticBoardSource(settings, CHESS.geometry())
    session = CaptureSession(CHESS, every=9, max_views=6)
    outcomes = []
    with source:
        for progress in session.run(source.frames(), max_frames=2000):
            outcomes.append(progress.last.outcome)
    assert progress.views_kept == 6 and progress.done
    assert {KEPT, SIMILAR, BLURRED} <= set(outcomes)
    params = session.kept_params
    assert all(a.distance(b) > 0.2 for i, a in enumerate(params) for b in params[i + 1 :])
    assert all(v.sharpness_px is not None and v.sharpness_px <= 4.0 for v in session.kept)
    assert progress.grid.sum() >= 6 and progress.bars[0].progress > 0
