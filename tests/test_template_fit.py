"""The template fit (``posedetector.markers.refine.template``): the ``model`` refinement's first try."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from posedetector.evaluation.truth import accuracy_frames
from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y
from posedetector.markers import dictionaries
from posedetector.markers.boards import marker_object_points
from posedetector.markers.detector import MarkerDetector
from posedetector.markers.refine.common import CONTOUR_INSET_PX, START_BLUR_PX, expand
from posedetector.markers.refine.model import ModelRefiner
from posedetector.markers.refine.template import TemplateRefiner
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget


def _render(
    camera: CameraModel, rvec: np.ndarray, tvec: np.ndarray, effects: Effects, seed: int = 0
) -> np.ndarray:
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    return to_uint8(apply_camera(radiance, effects, np.random.default_rng(seed)))


def _opencv_start(image: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Where the ``model`` refinement starts: OpenCV's contour-fitted corners, half a pixel out."""
    (found,) = MarkerDetector("DICT_6X6_250", "model")._find(image)
    return expand(found[1][None], CONTOUR_INSET_PX)[0]


@pytest.mark.parametrize(
    ("size", "tilt_deg", "distance_mm", "blur_px"),
    [((640, 480), 20.0, 600.0, 0.9), ((640, 480), 55.0, 450.0, 0.9), ((1280, 720), 35.0, 600.0, 1.5)],
)
def test_noise_free_markers_land_on_the_truth(
    size: tuple[int, int], tilt_deg: float, distance_mm: float, blur_px: float
) -> None:
    # From OpenCV's corners (about a pixel off) to a few hundredths of a pixel from the truth, in
    # a few steps, and to within 0.03 px of the model fit's corners (whose own error on these
    # 8-bit renders of cells of 4-8 px is 0.01-0.03 px): the blur's shape taken at the marker's
    # centre is the template fit's one approximation, largest under a steep tilt.
    camera = default_camera(*size)
    rvec = matrix_to_rvec(rot_y(10.0) @ rot_x(tilt_deg) @ FACING_CAMERA)
    tvec = np.array([15.0, -10.0, distance_mm])
    image = _render(camera, rvec, tvec, Effects(blur_px, 0.0, 0.0, 0.0, False))
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    start = _opencv_start(image, camera)
    outcome = TemplateRefiner(camera).refine(image, start, cells)
    fitted, model = outcome.fit, ModelRefiner(camera).refine(image, truth + 0.05, cells).fit
    assert fitted is not None and model is not None
    assert np.abs(start - truth).max() > 0.2  # a real start, not the answer
    assert np.linalg.norm(fitted.corners_px - truth, axis=1).max() < 0.05
    assert np.linalg.norm(fitted.corners_px - model.corners_px, axis=1).max() < 0.03
    assert fitted.steps <= 4
    assert outcome.blur_px == pytest.approx(blur_px, abs=0.15)


def test_converges_from_corners_a_pixel_off() -> None:
    camera = default_camera(640, 480)
    rvec = matrix_to_rvec(rot_x(30.0) @ FACING_CAMERA)
    tvec = np.array([20.0, 10.0, 700.0])
    image = _render(camera, rvec, tvec, Effects(0.9, 0.0, 0.0, 0.0, False))
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    rng = np.random.default_rng(5)
    for _ in range(8):
        start = truth + rng.uniform(-1.0, 1.0, truth.shape)
        fitted = TemplateRefiner(camera).refine(image, start, cells).fit
        assert fitted is not None
        assert np.linalg.norm(fitted.corners_px - truth, axis=1).max() < 0.05


def test_covariance_matches_scatter() -> None:
    # The corners' standard error from the fit (the noise through its normal equations) against
    # their scatter over frames with fresh noise.
    camera = default_camera(640, 480)
    rvec = matrix_to_rvec(rot_x(30.0) @ FACING_CAMERA)
    tvec = np.array([20.0, 10.0, 700.0])
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    refiner = TemplateRefiner(camera)
    rng = np.random.default_rng(3)
    corners, sigmas = [], []
    blur_px = START_BLUR_PX  # each frame's fit starts from the last one's blur
    for _ in range(32):
        image = to_uint8(apply_camera(radiance, Effects(0.9, 0.015, 0.012, 0.0), rng))
        outcome = refiner.refine(image, _opencv_start(image, camera), cells, blur_px)
        fitted, blur_px = outcome.fit, outcome.blur_px
        assert fitted is not None
        corners.append(fitted.corners_px.ravel())
        sigmas.append(float(np.sqrt(np.trace(fitted.cov_px) / 8.0)))
    observed = float(np.sqrt(np.mean(np.var(np.array(corners), axis=0))))
    assert 0.7 < np.median(sigmas) / observed < 1.4
    assert np.abs(np.mean(corners, axis=0) - truth.ravel()).max() < 0.03  # and no bias beyond the renders'


def test_gives_up_where_a_corner_is_hidden() -> None:
    # A blob over a corner pulls OpenCV's corner pixels away: the fit either gives up (the
    # ``model`` refinement then falls back to the edge fit) or lands on the truth.
    frames = accuracy_frames(12, 1280, 720, seed=4, occlude=True)
    refiner = TemplateRefiner(frames[0].camera)
    gave_up = 0
    blur_px = START_BLUR_PX  # each frame's fit starts from the last one's blur
    for f in frames:
        (marker_id,) = f.truth
        rvec, tvec = f.truth[marker_id]
        truth = f.camera.project(marker_object_points(f.side_mm), rvec, tvec)
        cells = dictionaries.marker_cells(f.dictionary, marker_id)
        outcome = refiner.refine(f.image, _opencv_start(f.image, f.camera), cells, blur_px)
        fitted, blur_px = outcome.fit, outcome.blur_px
        if fitted is None:
            gave_up += 1
        else:
            assert np.linalg.norm(fitted.corners_px - truth, axis=1).max() < 0.1
    assert gave_up >= 3


def test_without_a_camera_the_fit_is_in_pixels() -> None:
    # No calibration: the same fit with pixels for the plane. On a lens without distortion the
    # corners are those found with the camera.
    camera = CameraModel.from_focal(640, 480, 600.0)
    rvec = matrix_to_rvec(rot_x(35.0) @ FACING_CAMERA)
    tvec = np.array([10.0, 5.0, 600.0])
    image = _render(camera, rvec, tvec, Effects(0.9, 0.0, 0.0, 0.0, False))
    start = _opencv_start(image, camera)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    with_camera = TemplateRefiner(camera).refine(image, start, cells).fit
    without = TemplateRefiner(None).refine(image, start, cells).fit
    assert with_camera is not None and without is not None
    np.testing.assert_allclose(without.corners_px, with_camera.corners_px, atol=2e-3)
    sd_without, sd_with = np.sqrt(np.diag(without.cov_px)), np.sqrt(np.diag(with_camera.cov_px))
    np.testing.assert_allclose(sd_without, sd_with, rtol=0.05)


def test_model_refinement_tries_the_template_fit_first() -> None:
    # On an ordinary frame the ``model`` refinement's corners are the template fit's.
    camera = default_camera(640, 480)
    rvec = matrix_to_rvec(rot_x(25.0) @ FACING_CAMERA)
    tvec = np.array([0.0, 0.0, 500.0])
    image = _render(camera, rvec, tvec, Effects(0.9, 0.015, 0.012, 0.0), seed=1)
    detector = MarkerDetector("DICT_6X6_250", "model")
    (found,) = detector.detect(image, camera)
    again = (
        TemplateRefiner(camera)
        .refine(image, _opencv_start(image, camera), dictionaries.marker_cells("DICT_6X6_250", 7))
        .fit
    )
    assert again is not None
    np.testing.assert_allclose(found.corners_px, again.corners_px, atol=1e-9)


def test_switching_the_refinement_switches_opencvs_under_it() -> None:
    # The TUI's `m` switches the refinement between frames (from its own thread): the template fit
    # starts from OpenCV's contour lines, the edge fit from OpenCV's raw corners, and OpenCV's
    # detector changes at the next search, in the thread that searches.
    detector = MarkerDetector("DICT_6X6_250", "edges")
    blank = np.full((48, 64), 200, np.uint8)
    method = lambda: detector._detector.getDetectorParameters().cornerRefinementMethod  # noqa: E731
    assert method() == cv2.aruco.CORNER_REFINE_NONE
    detector.refine = "model"
    assert method() == cv2.aruco.CORNER_REFINE_NONE  # not yet
    detector.detect(blank)
    assert method() == cv2.aruco.CORNER_REFINE_CONTOUR
    detector.refine = "edges"
    detector.detect(blank)
    assert method() == cv2.aruco.CORNER_REFINE_NONE
    with pytest.raises(ValueError, match="unknown refinement"):
        detector.refine = "sharpest"  # type: ignore[assignment]


def test_a_blur_far_from_the_last_is_drawn_again() -> None:
    # A fresh refiner draws its template at σ 0.8 px; on a marker blurred by 2 px the fit's
    # first-order change with σ is not enough, so it draws the template again at the blur it
    # found, and ends where a refiner that started at 2 px does.
    camera = default_camera(1280, 720)
    rvec = matrix_to_rvec(rot_x(25.0) @ FACING_CAMERA)
    tvec = np.array([-15.0, 10.0, 700.0])
    image = _render(camera, rvec, tvec, Effects(2.0, 0.0, 0.0, 0.0, False))
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    start = _opencv_start(image, camera)
    refiner = TemplateRefiner(camera)
    fresh, primed = refiner.refine(image, start, cells), refiner.refine(image, start, cells, blur_px=2.0)
    first, second = fresh.fit, primed.fit
    assert first is not None and second is not None
    assert fresh.blur_px == pytest.approx(primed.blur_px, abs=0.02)
    assert np.abs(first.corners_px - second.corners_px).max() < 0.01  # the steps stop within about 0.003 px


def test_large_sharp_markers_are_left_to_the_model_fit() -> None:
    # Cells of 29 px (1080p, 300 mm) under a webcam's blur: a template fine enough for that blur
    # would cost more than the model fit, so the template fit declines and the model refinement's
    # corners are the model fit's (from the edge fit's), a few thousandths of a pixel from the truth.
    camera = default_camera(1920, 1080)
    rvec = matrix_to_rvec(rot_x(10.0) @ FACING_CAMERA)
    tvec = np.array([-50.0, 10.0, 300.0])
    image = _render(camera, rvec, tvec, Effects(0.9, 0.0, 0.0, 0.0, False))
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    assert TemplateRefiner(camera).refine(image, _opencv_start(image, camera), cells).fit is None
    (found,) = MarkerDetector("DICT_6X6_250", "model").detect(image, camera)
    assert np.linalg.norm(found.corners_px - truth, axis=1).max() < 0.02


def test_a_refiner_carries_nothing_from_marker_to_marker() -> None:
    # The blur a fit starts from is the caller's to pass: a refiner that just fitted a marker
    # blurred by 2 px fits the next one as a fresh refiner does, to the bit.
    camera = default_camera(1280, 720)
    rvec = matrix_to_rvec(rot_x(25.0) @ FACING_CAMERA)
    tvec = np.array([-15.0, 10.0, 700.0])
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    blurred = _render(camera, rvec, tvec, Effects(2.0, 0.0, 0.0, 0.0, False))
    sharp = _render(camera, rvec, tvec, Effects(0.9, 0.015, 0.012, 0.0), seed=2)
    used = TemplateRefiner(camera)
    assert used.refine(blurred, _opencv_start(blurred, camera), cells).blur_px > 1.8
    again = used.refine(sharp, _opencv_start(sharp, camera), cells).fit
    fresh = TemplateRefiner(camera).refine(sharp, _opencv_start(sharp, camera), cells).fit
    assert again is not None and fresh is not None
    np.testing.assert_array_equal(again.corners_px, fresh.corners_px)
    np.testing.assert_array_equal(again.cov_px, fresh.cov_px)
