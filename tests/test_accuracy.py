"""Accuracy on rendered webcam-like frames against ground truth, beside OpenCV in the same run.

The frames: 50 mm markers 250-1000 mm away, tilted up to 60°, blur, noise, uneven light, half of
them on a cluttered background (``posedetector.evaluation.truth``, the same as ``posedetector bench``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from posedetector.evaluation.bench import pipeline_method
from posedetector.evaluation.truth import (
    AccuracyStats,
    accuracy_frames,
    clutter_frames,
    evaluate,
    plain_opencv,
)
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y
from posedetector.io.settings import TagSettings
from posedetector.markers.boards import marker_object_points
from posedetector.markers.refine.edges import EdgeRefiner, _level_planes
from posedetector.pipeline import PosePipeline
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame


@pytest.fixture(scope="module")
def frames_720p():
    return accuracy_frames(40, 1280, 720, seed=11)


def ours(frames, side_mm: float = 50.0):
    return pipeline_method(PosePipeline(frames[0].camera, TagSettings(frames[0].dictionary, side_mm)))


def test_beats_opencv_subpix_with_no_flips(frames_720p) -> None:
    cam = frames_720p[0].camera
    ours_stats = evaluate(ours(frames_720p), frames_720p)
    subpix = evaluate(plain_opencv(cam, "DICT_6X6_250", 50.0, "subpix"), frames_720p)
    default = evaluate(plain_opencv(cam, "DICT_6X6_250", 50.0, "none"), frames_720p)
    assert ours_stats.detected >= default.detected == len(frames_720p)
    assert ours_stats.false_detections == 0
    assert ours_stats.median_t_mm <= subpix.median_t_mm
    assert ours_stats.flips == 0


def test_sub_millimetre_goal_at_720p(frames_720p) -> None:
    s: AccuracyStats = evaluate(ours(frames_720p), frames_720p)
    assert s.median_t_mm <= 0.35
    assert s.p90_t_mm <= 1.0
    assert s.median_rot_deg <= 0.08


def test_no_depth_bias_at_1m_and_2m() -> None:
    # Unrefined and SUBPIX corners land inwards, so distances read long; ours must not.
    for distance, side in [(1000.0, 50.0), (2000.0, 100.0)]:
        frames = accuracy_frames(
            16, seed=9, distance_mm=(distance, distance), side_mm=side, max_tilt_deg=30.0
        )
        s = evaluate(ours(frames, side), frames)
        subpix = evaluate(plain_opencv(frames[0].camera, "DICT_6X6_250", side, "subpix"), frames)
        assert s.detected == len(frames)
        assert abs(s.median_depth_bias_mm) < 0.0005 * distance  # < 0.5 mm at 1 m, < 1 mm at 2 m
        assert subpix.median_depth_bias_mm > 0.003 * distance  # the bias really is there to remove


@pytest.mark.parametrize("background", [0.25, 0.55, 0.85])
def test_no_inward_bias_on_small_cells(background: float) -> None:
    # 480p, 1 m: cells of 2.9 px. Blur mixes the background (or a white code bit) into the border's
    # and quiet zone's levels; uncorrected, on a dark background that moved corners 0.09 px inwards.
    cam = default_camera(640, 480)
    renderer = Renderer(cam, 3)
    pipe = PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0))
    inward = []
    for k in range(8):
        r = rot_x(10 * (k % 3)) @ rot_y(8 * (k % 2)) @ FACING_CAMERA
        t = np.array([-60.0 + 17 * k, 30.0 - 9 * k, 1000.0])
        target = MarkerTarget("DICT_6X6_250", 10 + 7 * k, 50.0)
        radiance = renderer.render([Placement(target, matrix_to_rvec(r), t)], np.float32(background))
        img = to_uint8(apply_camera(radiance, Effects(0.9, 0.0, 0.0, 0.0, False), np.random.default_rng(k)))
        (found,) = pipe.process(Frame(img, k, 0.0)).markers
        true_px = cam.project(marker_object_points(50.0), matrix_to_rvec(r), t)
        out = true_px - true_px.mean(axis=0)
        out /= np.linalg.norm(out, axis=1, keepdims=True)
        inward.append(-np.mean(((found.corners_px - true_px) * out).sum(axis=1)))
    assert abs(np.mean(inward)) < 0.02  # px
    assert np.max(np.abs(inward)) < 0.05


def test_edges_follow_light_that_changes_across_the_marker() -> None:
    # A quarter darker from one side of the marker to the other (a shadow, a lamp to one side). One
    # level per edge cannot follow light that changes along the edge: it moved corners 0.16-0.22 px.
    cam = default_camera(1280, 720)
    renderer = Renderer(cam, 3)
    pipe = PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0))
    errors = []
    for k in range(6):
        rvec = matrix_to_rvec(rot_x(15 * (k % 3)) @ rot_y(10 * (k % 2)) @ FACING_CAMERA)
        t = np.array([-40.0 + 15 * k, 20.0 - 8 * k, 350.0])
        true_px = cam.project(marker_object_points(50.0), rvec, t)
        radiance = renderer.render([Placement(MarkerTarget("DICT_6X6_250", 3 + k, 50.0), rvec, t)], 0.5)
        yy, xx = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32)
        centre, width = true_px.mean(axis=0), np.ptp(true_px[:, 0])
        along = (np.cos(0.7 * k) * (xx - centre[0]) + np.sin(0.7 * k) * (yy - centre[1])) / width
        gain = np.clip(1.0 - 0.25 * (along + 0.5), 0.5, 1.0).astype(np.float32)
        effects = Effects(0.9, 0.0, 0.0, 0.0, False)
        img = to_uint8(apply_camera(radiance, effects, np.random.default_rng(k), gain))
        (found,) = pipe.process(Frame(img, k, 0.0)).markers
        errors.append(np.abs(found.corners_px - true_px).max())
    assert np.mean(errors) < 0.05  # px
    assert np.max(errors) < 0.1


def test_levels_are_a_plane_unless_an_edge_disagrees() -> None:
    # Two markers' border and quiet-zone levels read on 4 x 25 profiles, with noise (grey levels).
    rng = np.random.default_rng(3)
    n = 25
    along = np.linspace(-0.8, 0.8, n)
    where = np.zeros((8, n, 2))
    for marker in range(2):  # the edges of a square: top, right, bottom, left
        where[4 * marker + 0] = np.stack([along, -np.ones(n)], axis=1)
        where[4 * marker + 1] = np.stack([np.ones(n), along], axis=1)
        where[4 * marker + 2] = np.stack([-along, np.ones(n)], axis=1)
        where[4 * marker + 3] = np.stack([-np.ones(n), -along], axis=1)
    mid = where.mean(axis=1)
    light = 1.0 + 0.15 * where[..., 0] - 0.1 * where[..., 1]  # brighter to the right and top
    truth = np.stack([20.0 * light, 200.0 * light])  # (2, 8, n)
    used = np.ones((8, n), bool)
    plane_err, own_err, followed = [], [], 0
    for _ in range(40):
        levels = truth + rng.normal(0.0, 4.0, truth.shape)
        levels[:, 4] += 40.0  # the second marker's top edge reads far off the plane
        plane, var = _level_planes(levels, used, where, mid, np.full(8, float(n)))
        assert (var > 0).all()
        # The first marker: the plane follows the light along and across the edges (now and then
        # noise alone puts an edge 3 σ off, and the marker keeps its edges' own levels).
        followed += np.abs(plane[:, :4] - truth[:, :4]).max() < 3.0
        plane_err.append(plane[:, :4].mean(axis=2) - truth[:, :4].mean(axis=2))
        own_err.append(np.median(levels[:, :4], axis=2) - truth[:, :4].mean(axis=2))
        # The second: each edge keeps its own level, the disagreeing one included.
        assert np.allclose(plane[:, 4:], np.median(levels[:, 4:], axis=2, keepdims=True), atol=1e-9)
    assert followed >= 34
    # Each edge's level from all four edges: less error than its own median (ideally half, 1/√4;
    # the slopes' error and the draws that kept their own levels take some of that back).
    assert np.sqrt(np.mean(np.square(plane_err))) < 0.85 * np.sqrt(np.mean(np.square(own_err)))


def test_1080p() -> None:
    frames = accuracy_frames(12, 1920, 1080, seed=5)
    s = evaluate(ours(frames), frames)
    assert s.detected == len(frames) and s.flips == 0
    assert s.median_t_mm <= 0.35


def test_zero_false_detections_on_clutter() -> None:
    frames = clutter_frames(12)
    ours_method = ours(accuracy_frames(1, seed=2))
    assert sum(len(ours_method(img)) for img in frames) == 0


def test_refinement_never_worse_than_unrefined_corners(frames_720p) -> None:
    # Where the edge fit cannot measure a marker it must fall back, not make things worse.
    cam = frames_720p[0].camera
    mine = ours(frames_720p)
    plain = plain_opencv(cam, "DICT_6X6_250", 50.0, "none")
    worse = 0
    for f in frames_720p:
        a = {i: t for i, _, t in mine(f.image)}
        b = {i: t for i, _, t in plain(f.image)}
        for i, (_, tv) in f.truth.items():
            if i in a and i in b and np.linalg.norm(a[i] - tv) > np.linalg.norm(b[i] - tv) + 1.0:
                worse += 1
    assert worse <= 1


def test_refiner_gives_up_on_quadrilaterals_it_cannot_measure() -> None:
    # Degenerate, non-finite, too small or outside the image: None for those, the good one refined.
    cam = default_camera(640, 480)
    t = np.array([0.0, 0.0, 400.0])
    radiance = Renderer(cam, 3).render(
        [Placement(MarkerTarget("DICT_6X6_250", 3, 50.0), matrix_to_rvec(FACING_CAMERA), t)], 0.5
    )
    img = to_uint8(apply_camera(radiance, Effects(0.9, 0.01, 0.0, 0.0, False), np.random.default_rng(0)))
    true_px = cam.project(marker_object_points(50.0), matrix_to_rvec(FACING_CAMERA), t)
    square = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])
    bad = [
        np.array([[100.0, 100.0], [100.0, 100.0], [140.0, 140.0], [100.0, 140.0]]),
        np.where(np.eye(4, 2, dtype=bool), np.nan, square),
        square * 0.05 + 300.0,
        square + [620.0, 0.0],
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NaN arithmetic on the way
        out = EdgeRefiner(cam).refine_many(img, [*bad, true_px.round()], 8)
    assert out[:4] == [None] * 4
    assert out[4] is not None and np.abs(out[4][0] - true_px).max() < 0.1
