"""Marker detection with OpenCV's ``ArucoDetector`` (the OpenCV ≥ 4.7 / 5 API)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from posedetector import dictionaries

Refinement = Literal["none", "subpix", "contour", "apriltag"]
REFINEMENTS: dict[str, int] = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


@dataclass(frozen=True)
class Detection:
    """A decoded marker: ``corners_px`` (4, 2) in OpenCV's order (top-left, then clockwise)."""

    marker_id: int
    corners_px: np.ndarray


def detector_parameters(refine: Refinement = "subpix") -> cv2.aruco.DetectorParameters:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = REFINEMENTS[refine]
    return params


class MarkerDetector:
    """Finds markers of one dictionary in BGR or gray images.

    ``subpix`` refinement is the default: on rendered webcam-like frames it halves the median
    translation error of no refinement at no measurable cost (see ``posedetector bench``).
    """

    def __init__(
        self,
        dictionary: str,
        refine: Refinement = "subpix",
        params: cv2.aruco.DetectorParameters | None = None,
    ) -> None:
        self.dictionary = dictionaries.info(dictionary).name
        self.refine = refine
        self._detector = cv2.aruco.ArucoDetector(
            dictionaries.get_dictionary(self.dictionary), params or detector_parameters(refine)
        )

    def detect(self, image: np.ndarray) -> list[Detection]:
        corners, ids, _rejected = self._detector.detectMarkers(image)
        if ids is None:
            return []
        return [
            Detection(int(i), c.reshape(4, 2).astype(np.float64))
            for i, c in zip(ids.ravel(), corners, strict=True)
        ]
