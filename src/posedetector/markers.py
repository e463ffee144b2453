"""Marker detection with OpenCV's ``ArucoDetector`` (the OpenCV ≥ 4.7 / 5 API)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from posedetector import dictionaries
from posedetector.camera_model import CameraModel
from posedetector.refine import EdgeRefiner

Refinement = Literal["edges", "none", "subpix", "contour", "apriltag"]
# OpenCV's own refinements; "edges" is ours (posedetector.refine) on top of unrefined corners.
OPENCV_REFINEMENTS: dict[str, int] = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}
REFINEMENTS = ("edges", *OPENCV_REFINEMENTS)


@dataclass(frozen=True)
class Detection:
    """A decoded marker: ``corners_px`` (4, 2) in OpenCV's order (top-left, then clockwise)."""

    marker_id: int
    corners_px: np.ndarray
    corner_sigma_px: float | None = None
    """Standard error of each corner coordinate, when the refinement measured it."""


def detector_parameters(refine: Refinement = "edges") -> cv2.aruco.DetectorParameters:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = OPENCV_REFINEMENTS.get(refine, cv2.aruco.CORNER_REFINE_NONE)
    return params


class MarkerDetector:
    """Finds markers of one dictionary in BGR or gray images.

    The default refinement, ``edges``, fits lines to each marker's outer edges on a crop around
    it (:mod:`posedetector.refine`): on rendered webcam-like frames it is several times more
    accurate than OpenCV's ``APRILTAG`` refinement at about the cost of no refinement (see
    ``posedetector bench``). Give the camera to :meth:`detect` so edges are fitted where they
    are straight (undistorted); without it they are fitted in pixels.
    """

    def __init__(
        self,
        dictionary: str,
        refine: Refinement = "edges",
        params: cv2.aruco.DetectorParameters | None = None,
    ) -> None:
        self.dictionary = dictionaries.info(dictionary).name
        if refine not in REFINEMENTS:
            raise ValueError(f"unknown refinement {refine!r}")
        self.refine = refine
        self._cells = dictionaries.info(self.dictionary).bits + 2
        self._detector = cv2.aruco.ArucoDetector(
            dictionaries.get_dictionary(self.dictionary), params or detector_parameters(refine)
        )

    def detect(self, image: np.ndarray, camera: CameraModel | None = None) -> list[Detection]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _rejected = self._detector.detectMarkers(gray)
        if ids is None:
            return []
        pts = [c.reshape(4, 2).astype(np.float64) for c in corners]
        sigmas: list[float | None] = [None] * len(pts)
        if self.refine == "edges":
            for k, r in enumerate(EdgeRefiner(camera).refine_many(gray, pts, self._cells)):
                if r is not None:
                    pts[k], sigmas[k] = r
        out = [Detection(int(i), p, sg) for i, p, sg in zip(ids.ravel(), pts, sigmas, strict=True)]
        return out
