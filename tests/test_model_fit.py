"""The ``model`` refinement: the decoded marker fitted to its pixels (``markers.refine.model``)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from posedetector.evaluation.bench import pipeline_method
from posedetector.evaluation.truth import accuracy_frames, evaluate
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rvec_to_matrix
from posedetector.io.settings import TagSettings
from posedetector.markers import dictionaries
from posedetector.markers.boards import marker_object_points
from posedetector.markers.detector import MarkerDetector
from posedetector.markers.refine.model import MARGIN_CELLS, ModelRefiner, _Crop, _homography, render, template
from posedetector.pipeline import PosePipeline
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget


@pytest.mark.parametrize(
    ("tilt_deg", "distance_mm", "blur_px"), [(20.0, 600.0, 0.9), (65.0, 500.0, 0.9), (30.0, 300.0, 1.5)]
)
def test_prediction_matches_the_renderer(tilt_deg: float, distance_mm: float, blur_px: float) -> None:
    # The model's picture of a marker, at the true corners and blur, against the project's renderer
    # (an independent supersampled rasteriser, blurred on its pixels): within 0.7 % of the contrast
    # RMS and 3 % on any fitted pixel, steep tilt about a diagonal and a shrunk image (cells over
    # 12 px at 300 mm) included. Corners 0.1 px off give 0.8-1.7 % RMS and 3-7 % at worst.
    camera = default_camera(1280, 720)
    tilt_axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    rvec = matrix_to_rvec(rvec_to_matrix(tilt_axis * math.radians(tilt_deg)) @ FACING_CAMERA)
    tvec = np.array([30.0, -20.0, distance_mm])
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 6).render([Placement(target, rvec, tvec)], 0.6)
    image = apply_camera(radiance, Effects(blur_px, 0.0, 0.0, 0.0, False), np.random.default_rng(0))
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    refiner = ModelRefiner(camera)
    crop, per_cell, h = refiner.prepare((image * 255.0).astype(np.float32), truth, cells)
    drawn = template(cells, per_cell, beyond=True)
    white, beyond = render(drawn, per_cell, crop, np.linalg.inv(h), blur_px).transpose(2, 0, 1)
    predicted = white + 0.6 * beyond  # black 0, white 1, the background 0.6
    uv = cv2.perspectiveTransform(crop.plane, np.linalg.inv(h))
    inside = ((uv > -MARGIN_CELLS) & (uv < 8 + MARGIN_CELLS)).all(axis=2)
    error = (predicted - crop.image / 255.0)[inside]
    assert inside.sum() > 500
    assert (distance_mm < 400.0) == (crop.shrink > 1)
    assert np.sqrt(np.mean(error**2)) < 0.007
    assert np.abs(error).max() < 0.03


def _corner_errors(refine: str, rvec: np.ndarray, tvec: np.ndarray, draws: int) -> np.ndarray:
    camera = default_camera(640, 480)
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    detector = MarkerDetector("DICT_6X6_250", refine)
    rng = np.random.default_rng(5)
    errors = []
    for _ in range(draws):
        found = detector.detect(
            to_uint8(apply_camera(radiance, Effects(0.9, 0.015, 0.012, 0.0), rng)), camera
        )
        assert [d.marker_id for d in found] == [7]
        errors.append(found[0].corners_px - truth)
    return np.array(errors)


def test_steeply_tilted_small_marker() -> None:
    # 65° of tilt about a diagonal: the cell grid's directions meet at ~50° in the image, where a
    # product of two one-dimensional blurs misplaces cell corners; a blur drawn in the image does not.
    tilt_axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    rvec = matrix_to_rvec(rvec_to_matrix(tilt_axis * math.radians(65.0)) @ FACING_CAMERA)
    tvec = np.array([30.0, -20.0, 600.0])
    model = _corner_errors("model", rvec, tvec, 12)
    edges = _corner_errors("edges", rvec, tvec, 12)
    assert np.abs(model.mean(axis=0)).max() < 0.04  # px: no corner is biased
    assert np.sqrt((model**2).mean()) < 0.8 * np.sqrt((edges**2).mean())


def test_far_marker_scatter_halves() -> None:
    # At 900 mm on 480p (cells of 3.7 px) the edge profiles scatter 2-3x the Cramér-Rao bound;
    # the whole-marker fit about 1.2x.
    rvec = matrix_to_rvec(rot_x(30.0) @ FACING_CAMERA)
    tvec = np.array([20.0, 10.0, 900.0])
    model = _corner_errors("model", rvec, tvec, 16)
    edges = _corner_errors("edges", rvec, tvec, 16)
    assert np.sqrt((model**2).mean()) < 0.75 * np.sqrt((edges**2).mean())


def test_sub_millimetre_goal_at_480p() -> None:
    # The goal the edge refinement misses at 480p (p90 and rotation), met by the model fit.
    frames = accuracy_frames(32, 640, 480, seed=11)
    pipe = PosePipeline(frames[0].camera, TagSettings("DICT_6X6_250", 50.0), "model")
    s = evaluate(pipeline_method(pipe), frames)
    assert s.detected == 31  # as OpenCV's default detector on these frames
    assert s.flips == 0
    assert s.median_t_mm <= 0.35
    assert s.p90_t_mm <= 1.0
    assert s.median_rot_deg <= 0.08


def test_occluded_corner_is_not_worse_than_edges() -> None:
    frames = accuracy_frames(16, 1280, 720, seed=4, occlude=True)
    stats = {
        refine: evaluate(
            pipeline_method(PosePipeline(frames[0].camera, TagSettings("DICT_6X6_250", 50.0), refine)), frames
        )
        for refine in ("edges", "model")
    }
    assert stats["model"].detected == stats["edges"].detected
    assert stats["model"].median_t_mm <= stats["edges"].median_t_mm
    assert stats["model"].p90_t_mm <= 1.0


def test_covariance_matches_scatter() -> None:
    rvec = matrix_to_rvec(rot_x(30.0) @ FACING_CAMERA)
    tvec = np.array([20.0, 10.0, 700.0])
    camera = default_camera(640, 480)
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    detector = MarkerDetector("DICT_6X6_250", "model")
    rng = np.random.default_rng(2)
    corners, sigmas = [], []
    for _ in range(24):
        d = detector.detect(to_uint8(apply_camera(radiance, Effects(0.9, 0.015, 0.012, 0.0), rng)), camera)[0]
        corners.append(d.corners_px.ravel())
        sigmas.append(d.corner_sigma_px)
    observed = float(np.sqrt(np.mean(np.var(np.array(corners), axis=0))))
    assert 0.6 < np.median(sigmas) / observed < 1.6


def test_marker_cells_match_dictionary_bits() -> None:
    cells = dictionaries.marker_cells("DICT_4X4_50", 0)
    assert cells.shape == (6, 6)
    assert not cells[0].any() and not cells[:, 0].any()  # the black border
    bits = dictionaries.get_dictionary("DICT_4X4_50").getBitsFromByteList(
        dictionaries.get_dictionary("DICT_4X4_50").bytesList[0:1], 4
    )
    np.testing.assert_array_equal(cells[1:-1, 1:-1], bits)


def test_gives_up_instead_of_failing() -> None:
    camera = default_camera(640, 480)
    refiner = ModelRefiner(camera)
    image = np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    collinear = np.array([[100.0, 100.0], [150.0, 100.0], [200.0, 100.0], [250.0, 100.0]])
    assert refiner.refine(image, collinear, cells).fit is None
    with pytest.raises(np.linalg.LinAlgError):  # not a degenerate homography to fit from
        _homography(collinear, 8)
    assert refiner.refine(image, np.full((4, 2), np.nan), cells).fit is None
    tiny = np.array([[100.0, 100.0], [105.0, 100.0], [105.0, 105.0], [100.0, 105.0]])
    assert refiner.refine(image, tiny, cells).fit is None  # cells under 2 px
    # Off the image's corner, on noise: no exception, and no trusted fit.
    off = np.array([[-40.0, -40.0], [20.0, -40.0], [20.0, 20.0], [-40.0, 20.0]])
    assert refiner.refine(image, off, cells).fit is None


@pytest.mark.parametrize("background", [0.1, 0.6, 1.0])
def test_background_beyond_a_narrow_quiet_zone_does_not_bias(background: float) -> None:
    # Cells of 6 px under a blur of σ 2 px: what lies beyond the one-cell quiet zone blurs into
    # the half cell of it that is fitted. Fitting that region's level keeps the corners' bias
    # (mean error over 16 frames) under 0.04 px on a dark, grey or white background; taking it for
    # white, as the version before did, left 0.07 px on the dark one and 0.04 on the grey.
    camera = default_camera(1280, 720)
    rvec = matrix_to_rvec(rot_x(30.0) @ FACING_CAMERA)
    tvec = np.array([20.0, 10.0, 900.0])
    target = MarkerTarget("DICT_6X6_250", 7, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], background)
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    detector = MarkerDetector("DICT_6X6_250", "model")
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(16):
        found = detector.detect(
            to_uint8(apply_camera(radiance, Effects(2.0, 0.015, 0.012, 0.0), rng)), camera
        )
        assert [d.marker_id for d in found] == [7]
        errors.append(found[0].corners_px - truth)
    assert np.abs(np.mean(errors, axis=0)).max() < 0.04


@pytest.mark.parametrize("shrink", [1, 2])
@pytest.mark.parametrize("box", [(96, 64, 160, 120), (97, 61, 161, 125), (600, 440, 640, 480)])
def test_crop_plane_is_the_undistorted_pixel_centres(shrink: int, box: tuple[int, int, int, int]) -> None:
    # Crops on the node grid read the refiner's nodes worked out once, others their own; both must
    # put each working pixel (the average of shrink x shrink pixels) where the lens says, between
    # the outermost nodes (the outer 2 px are padding, never fitted).
    camera = default_camera(640, 480)
    refiner = ModelRefiner(camera)
    x0, y0, x1, y1 = box
    x1, y1 = x0 + (x1 - x0) // shrink * shrink, y0 + (y1 - y0) // shrink * shrink
    crop = _Crop(refiner, np.zeros((480, 640), np.uint8), (x0, y0, x1, y1), shrink)
    rows, cols = np.mgrid[0 : crop.height, 0 : crop.width]
    centres = np.stack([cols, rows], axis=2).reshape(-1, 2) * shrink + (x0, y0) + (shrink - 1) / 2.0
    exact = camera.undistort_to_normalized(centres, 10).reshape(crop.height, crop.width, 2)
    error_px = np.abs(crop.plane - exact)[2:-2, 2:-2] * (camera.fx, camera.fy)
    assert error_px.max() < 3e-3
    assert crop.fine_plane.shape == (crop.height * crop.subpixels, crop.width * crop.subpixels, 2)


def test_a_blur_wider_than_the_crop_holds_is_fitted_on_a_wider_crop() -> None:
    # The crop's margin holds the last fit's blur and a little more (SIGMA_HEADROOM_PX). A fresh
    # refiner starts from σ 0.8 px; on a marker blurred by σ 2.2 px it must notice that its crop
    # is too narrow and fit again on a wider one, ending where a refiner that started at 2.2 does.
    camera = default_camera(1280, 720)
    rvec = matrix_to_rvec(rot_x(25.0) @ FACING_CAMERA)
    tvec = np.array([-15.0, 10.0, 500.0])
    target = MarkerTarget("DICT_6X6_250", 5, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    image = to_uint8(apply_camera(radiance, Effects(2.2, 0.0, 0.0, 0.0, False), np.random.default_rng(0)))
    truth = camera.project(marker_object_points(50.0), rvec, tvec)
    (found,) = MarkerDetector("DICT_6X6_250", "edges").detect(image, camera)
    cells = dictionaries.marker_cells("DICT_6X6_250", 5)
    refiner = ModelRefiner(camera)
    fresh = refiner.refine(image, found.corners_px, cells)
    primed = refiner.refine(image, found.corners_px, cells, blur_px=2.2)
    first, second = fresh.fit, primed.fit
    assert first is not None and second is not None
    assert fresh.blur_px == pytest.approx(primed.blur_px, abs=0.01)
    assert fresh.blur_px > 2.0
    assert np.abs(first.corners_px - second.corners_px).max() < 2e-3
    assert np.abs(first.corners_px - truth).max() < 0.03


def test_a_refiner_carries_nothing_from_marker_to_marker() -> None:
    # The blur a fit starts from is the caller's to pass: a refiner that just fitted a marker
    # blurred by 2.2 px (on a crop widened for it) fits the next one as a fresh refiner does.
    camera = default_camera(1280, 720)
    rvec = matrix_to_rvec(rot_x(25.0) @ FACING_CAMERA)
    tvec = np.array([-15.0, 10.0, 500.0])
    target = MarkerTarget("DICT_6X6_250", 5, 50.0)
    radiance = Renderer(camera, 4).render([Placement(target, rvec, tvec)], 0.6)
    cells = dictionaries.marker_cells("DICT_6X6_250", 5)
    rng = np.random.default_rng(4)
    blurred = to_uint8(apply_camera(radiance, Effects(2.2, 0.0, 0.0, 0.0, False), rng))
    sharp = to_uint8(apply_camera(radiance, Effects(0.9, 0.015, 0.012, 0.0), rng))
    detector = MarkerDetector("DICT_6X6_250", "edges")
    (blurred_found,), (sharp_found,) = detector.detect(blurred, camera), detector.detect(sharp, camera)
    used = ModelRefiner(camera)
    assert used.refine(blurred, blurred_found.corners_px, cells).blur_px > 2.0
    again = used.refine(sharp, sharp_found.corners_px, cells).fit
    fresh = ModelRefiner(camera).refine(sharp, sharp_found.corners_px, cells).fit
    assert again is not None and fresh is not None
    np.testing.assert_array_equal(again.corners_px, fresh.corners_px)
    np.testing.assert_array_equal(again.cov_px, fresh.cov_px)
