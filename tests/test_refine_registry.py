"""The corner refinements by name (``markers.refine.registry``): one protocol for OpenCV's and ours."""

from __future__ import annotations

import typing

import cv2
import numpy as np
import pytest

from posedetector.evaluation.truth import accuracy_frames
from posedetector.markers import dictionaries
from posedetector.markers.detector import OPENCV_REFINEMENTS, REFINEMENTS, MarkerDetector, Refinement
from posedetector.markers.refine.registry import REGISTRY
from posedetector.pose.single import marker_object_points


def test_every_name_is_registered_in_the_clis_order() -> None:
    assert REFINEMENTS == ("edges", "model", "none", "subpix", "contour", "apriltag")
    assert set(typing.get_args(Refinement)) == set(REGISTRY)
    assert OPENCV_REFINEMENTS == {
        "none": cv2.aruco.CORNER_REFINE_NONE,
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    }
    assert REGISTRY["edges"].opencv_method == cv2.aruco.CORNER_REFINE_NONE
    assert REGISTRY["model"].opencv_method == cv2.aruco.CORNER_REFINE_CONTOUR


@pytest.mark.parametrize("name", ["none", "subpix", "contour", "apriltag"])
def test_opencvs_refinements_are_opencvs_corners(name: str) -> None:
    # Against OpenCV's detector set up by hand: the same markers, the same corners to the bit,
    # and no covariance (OpenCV does not measure one).
    (frame,) = accuracy_frames(1, 640, 480, seed=3, markers_per_frame=2)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = OPENCV_REFINEMENTS[name]
    plain = cv2.aruco.ArucoDetector(dictionaries.get_dictionary(frame.dictionary), params)
    corners, ids, _ = plain.detectMarkers(frame.image)
    expected = {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners, strict=True)}
    found = MarkerDetector(frame.dictionary, name).detect(frame.image, frame.camera)  # type: ignore[arg-type]
    assert sorted(d.marker_id for d in found) == sorted(frame.truth) == sorted(expected)
    for d in found:
        np.testing.assert_array_equal(d.corners_px, expected[d.marker_id].astype(np.float64))
        assert d.corner_cov_px is None


@pytest.mark.parametrize("name", ["edges", "model"])
def test_our_refinements_measure_their_corners(name: str) -> None:
    # Every marker refined, with a covariance, nearer the truth than OpenCV's unrefined corners.
    (frame,) = accuracy_frames(1, 1280, 720, seed=3, markers_per_frame=2)
    found = MarkerDetector(frame.dictionary, name).detect(frame.image, frame.camera)  # type: ignore[arg-type]
    raw = {d.marker_id: d.corners_px for d in MarkerDetector(frame.dictionary, "none").detect(frame.image)}
    assert sorted(d.marker_id for d in found) == sorted(frame.truth)
    for d in found:
        rvec, tvec = frame.truth[d.marker_id]
        truth = frame.camera.project(marker_object_points(frame.side_mm), rvec, tvec)
        assert d.corner_cov_px is not None and d.corner_cov_px.shape == (8, 8)
        assert np.abs(d.corners_px - truth).max() < 0.5 * np.abs(raw[d.marker_id] - truth).max()
