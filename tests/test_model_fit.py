"""The ``model`` refinement: the decoded marker fitted to its pixels (``posedetector.model_fit``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from posedetector import dictionaries
from posedetector.bench import pipeline_method
from posedetector.evaluation import accuracy_frames, evaluate
from posedetector.markers import MarkerDetector
from posedetector.model_fit import _correction_slice, _lookup, bivariate_correction, normal_cdf
from posedetector.pipeline import PosePipeline
from posedetector.pose import marker_object_points
from posedetector.settings import TagSettings
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.transforms import matrix_to_rvec, rot_x, rvec_to_matrix


def test_normal_cdf() -> None:
    z = np.array([-3.0, -1.0, 0.0, 0.5, 2.0])
    exact = [0.5 * math.erfc(-x / math.sqrt(2.0)) for x in z]
    np.testing.assert_allclose(normal_cdf(z), exact, atol=2e-7)


@pytest.mark.parametrize("rho", [-0.9, -0.4, 0.0, 0.3, 0.8])
def test_bivariate_correction(rho: float) -> None:
    # P(Z < 0, W < 0) = 1/4 + asin(ρ) / 2π, so the correction to Φ(0)Φ(0) is asin(ρ) / 2π.
    at_zero = bivariate_correction(np.array(0.0), np.array(0.0), rho)
    assert at_zero == pytest.approx(math.asin(rho) / (2.0 * math.pi), abs=1e-9)
    # Against sampling, away from the origin.
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 400_000))
    z, w = a, rho * a + math.sqrt(1.0 - rho * rho) * b
    sampled = np.mean((z < 0.7) & (w < -0.4)) - normal_cdf(np.array(0.7)) * normal_cdf(np.array(-0.4))
    assert bivariate_correction(np.array(0.7), np.array(-0.4), rho) == pytest.approx(sampled, abs=3e-3)
    # The table the fit reads agrees with the quadrature between its nodes (to a tenth of a grey
    # level on a marker of 150 levels' contrast, at the steepest correlations).
    pts = rng.uniform(-3.0, 3.0, (2, 200))
    np.testing.assert_allclose(
        _lookup(_correction_slice(rho), pts[0], pts[1]), bivariate_correction(pts[0], pts[1], rho), atol=1e-3
    )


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
    # product of two one-dimensional blurs misplaces cell corners; the bivariate model does not.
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
    from posedetector.model_fit import ModelRefiner

    camera = default_camera(640, 480)
    refiner = ModelRefiner(camera)
    image = np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8)
    cells = dictionaries.marker_cells("DICT_6X6_250", 7)
    collinear = np.array([[100.0, 100.0], [150.0, 100.0], [200.0, 100.0], [250.0, 100.0]])
    assert refiner.refine(image, collinear, cells) is None
    assert refiner.refine(image, np.full((4, 2), np.nan), cells) is None
    tiny = np.array([[100.0, 100.0], [105.0, 100.0], [105.0, 105.0], [100.0, 105.0]])
    assert refiner.refine(image, tiny, cells) is None  # cells under 2 px
    # Off the image's corner, on noise: no exception, and no trusted fit.
    off = np.array([[-40.0, -40.0], [20.0, -40.0], [20.0, 20.0], [-40.0, 20.0]])
    assert refiner.refine(image, off, cells) is None


@pytest.mark.parametrize("rho", [0.0, 0.2, -0.35, 0.6, -0.85])
def test_window_sums_of_the_bivariate_normal(rho: float) -> None:
    # Series below |ρ| = 0.35, table above: both against direct quadrature, on random windows.
    from posedetector.model_fit import _window_value

    rng = np.random.default_rng(1)
    za, wb = (rng.uniform(-4.0, 4.0, (500, 4)) for _ in range(2))
    coef = rng.integers(-1, 2, (500, 4, 4)).astype(np.float64)
    cz, cw = normal_cdf(za), normal_cdf(wb)
    exact = np.einsum(
        "nab,nab->n",
        coef,
        cz[:, :, None] * cw[:, None, :] + bivariate_correction(za[:, :, None], wb[:, None, :], rho, 48),
    )
    got = _window_value(coef, za, wb, cz, cw, rho)
    np.testing.assert_allclose(got, exact, atol=1e-5 if abs(rho) <= 0.35 else 1.5e-3)
