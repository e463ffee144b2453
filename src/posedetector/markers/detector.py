"""Marker detection with OpenCV's ``ArucoDetector`` (the OpenCV ≥ 4.7 / 5 API)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers import dictionaries
from posedetector.markers.refine.common import corner_sigma_px
from posedetector.markers.refine.registry import REGISTRY, CornerRefiner

Refinement = Literal["edges", "model", "none", "subpix", "contour", "apriltag"]
"""A corner refinement's name: see :mod:`posedetector.markers.refine.registry`."""
REFINEMENTS: tuple[str, ...] = tuple(REGISTRY)
OPENCV_REFINEMENTS: dict[str, int] = {
    name: REGISTRY[name].opencv_method for name in ("none", "subpix", "contour", "apriltag")
}
"""OpenCV's own refinements by name (``cv2.aruco.CORNER_REFINE_*``)."""


@dataclass(frozen=True)
class Detection:
    """A decoded marker: ``corners_px`` (4, 2) in OpenCV's order (top-left, then clockwise)."""

    marker_id: int
    corners_px: np.ndarray
    corner_cov_px: np.ndarray | None = None
    """Covariance (8, 8) px² of the corners (x0, y0, ..., x3, y3), when the refinement measured it."""

    @property
    def corner_sigma_px(self) -> float | None:
        """RMS standard error of a corner coordinate, px (None when not measured)."""
        return corner_sigma_px(self.corner_cov_px)


def opencv_refinement(refine: Refinement) -> int:
    """OpenCV's corner refinement (``cv2.aruco.CORNER_REFINE_*``) under ``refine``: it finds the corners."""
    return REGISTRY[refine].opencv_method


def detector_parameters(refine: Refinement = "edges") -> cv2.aruco.DetectorParameters:
    """OpenCV's default detector parameters with the corner refinement under ``refine``."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = opencv_refinement(refine)
    return params


class MarkerDetector:
    """Finds markers of one dictionary in BGR or gray images.

    The default refinement, ``edges``, fits lines to each marker's outer edges, reading only short
    profiles across them (:mod:`posedetector.markers.refine.edges`): on rendered webcam-like frames it is
    several times more accurate than OpenCV's ``APRILTAG`` refinement for a fraction of a
    millisecond per frame (see ``posedetector bench``). Give the camera to :meth:`detect` so edges
    are fitted where they are straight (undistorted); without it they are fitted in pixels.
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
        self._refine_name: Refinement = refine
        self._refiners: dict[str, CornerRefiner] = {}
        """By name, made at their first frame (each keeps what it carries from marker to marker)."""
        self._detector = cv2.aruco.ArucoDetector(
            dictionaries.get_dictionary(self.dictionary), params or detector_parameters(refine)
        )
        self._opencv_method = self._detector.getDetectorParameters().cornerRefinementMethod

    @property
    def refine(self) -> Refinement:
        """The corner refinement; it may be changed between frames (the TUI's ``m``)."""
        return self._refine_name

    @refine.setter
    def refine(self, refine: Refinement) -> None:
        if refine not in REFINEMENTS:
            raise ValueError(f"unknown refinement {refine!r}")
        self._refine_name = refine  # OpenCV's under it changes at the next search (see _find)

    def detect(self, image: np.ndarray, camera: CameraModel | None = None) -> list[Detection]:
        """Every marker in the frame."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        return self._refine(gray, self._find(gray), camera)

    def _find(self, gray: np.ndarray, origin: tuple[int, int] = (0, 0)) -> list[tuple[int, np.ndarray]]:
        """OpenCV's detection: (id, corners (4, 2) px) in the coordinates of the image ``gray`` came from."""
        # The refinement may have been switched from another thread (the TUI's); OpenCV's detector
        # is only touched here, in the thread that detects.
        method = opencv_refinement(self._refine_name)
        if method != self._opencv_method:
            params = self._detector.getDetectorParameters()
            params.cornerRefinementMethod = method
            self._detector.setDetectorParameters(params)
            self._opencv_method = method
        corners, ids, _rejected = self._detector.detectMarkers(gray)
        if ids is None:
            return []
        off = np.array(origin, dtype=np.float64)
        return [
            (int(i), c.reshape(4, 2).astype(np.float64) + off)
            for i, c in zip(ids.ravel(), corners, strict=True)
        ]

    def _refine(
        self, gray: np.ndarray, found: list[tuple[int, np.ndarray]], camera: CameraModel | None
    ) -> list[Detection]:
        name = self.refine  # once: the TUI may switch it from its own thread
        if name not in self._refiners:
            self._refiners[name] = REGISTRY[name].make(self.dictionary)
        refined = self._refiners[name].refine(gray, found, camera)
        return [Detection(i, p, cov) for (i, _), (p, cov) in zip(found, refined, strict=True)]


class TrackingDetector(MarkerDetector):
    """For streams: looks for each marker near where it was in the previous frame.

    Only windows around the last corners are searched; the whole frame is searched every
    ``full_every`` frames (to find markers that came into view) and whenever a tracked marker
    is not found in its window. The windows grow with the marker (``margin`` of its side) so a
    marker moving that far between frames is still found.
    """

    def __init__(
        self,
        dictionary: str,
        refine: Refinement = "edges",
        params: cv2.aruco.DetectorParameters | None = None,
        full_every: int = 15,
        margin: float = 0.75,
    ) -> None:
        super().__init__(dictionary, refine, params)
        self.full_every = full_every
        self.margin = margin
        self._tracks: list[tuple[int, np.ndarray]] = []
        self._since_full = 0
        self.full_searches = 0
        """How many frames needed a whole-frame search (for benchmarks and tests)."""

    def reset(self) -> None:
        self._tracks, self._since_full = [], 0

    def _windows(self, shape: tuple[int, int]) -> list[tuple[int, int, int, int]]:
        h, w = shape
        boxes = []
        for _, c in self._tracks:
            side = float(np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[1])) / 2
            pad = self.margin * side + 8
            x0, y0 = np.floor(c.min(axis=0) - pad).astype(int)
            x1, y1 = np.ceil(c.max(axis=0) + pad).astype(int)
            boxes.append([max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)])
        # Merge overlapping windows so no pixel is searched twice.
        merged = True
        while merged:
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                        boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                        del boxes[j]
                        merged = True
                        break
                if merged:
                    break
        return [tuple(b) for b in boxes if b[2] - b[0] > 8 and b[3] - b[1] > 8]  # type: ignore[misc]

    def detect(self, image: np.ndarray, camera: CameraModel | None = None) -> list[Detection]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        found: list[tuple[int, np.ndarray]] | None = None
        if self._tracks and self._since_full < self.full_every:
            found = []
            for x0, y0, x1, y1 in self._windows(gray.shape):
                found += self._find(gray[y0:y1, x0:x1], (x0, y0))
            if sorted(i for i, _ in found) != sorted(i for i, _ in self._tracks):
                found = None  # lost one (or found a stranger): look everywhere
        if found is None:
            found = self._find(gray)
            self._since_full = 0
            self.full_searches += 1
        else:
            self._since_full += 1
        self._tracks = found
        return self._refine(gray, found, camera)
