"""The corner refinements by name, behind one protocol: OpenCV's own and the project's fits.

Every refinement runs on top of one of OpenCV's (``opencv_method``, applied by ``detectMarkers``
itself) and then refines the corners it found. OpenCV's own (``none``, ``subpix``, ``contour``,
``apriltag``) stop there. ``edges`` fits lines to each marker's outer edges from OpenCV's
unrefined corners (:mod:`.edges`). ``model`` fits the decoded marker to its pixels from OpenCV's
contour-fitted corners (:mod:`.template`); where that gives up, the edge fit and then the model
fit from the edges' corners (:mod:`.model`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers import dictionaries
from posedetector.markers.refine.common import CONTOUR_INSET_PX, corner_sigma_px, expand
from posedetector.markers.refine.edges import EdgeRefiner
from posedetector.markers.refine.model import ModelRefiner
from posedetector.markers.refine.template import TemplateRefiner

Found = tuple[int, np.ndarray]
"""A marker OpenCV found: its id and its corners (4, 2) px, float64."""
Refined = tuple[np.ndarray, np.ndarray | None]
"""A marker's refined corners (4, 2) px and their covariance (8, 8) px² (None: not measured)."""


class CornerRefiner(Protocol):
    """Refines the corners of the markers of one dictionary that OpenCV found in a frame."""

    def refine(self, gray: np.ndarray, found: Sequence[Found], camera: CameraModel | None) -> list[Refined]:
        """Each marker of ``found`` (in order) refined on the 8-bit gray frame it was found in.
        A marker the refinement cannot measure keeps its corners. ``camera`` (None: pixels are
        taken as undistorted) must be the same object from frame to frame of one camera."""
        ...


@dataclass(frozen=True)
class Registered:
    """A refinement in the registry."""

    opencv_method: int
    """OpenCV's corner refinement (``cv2.aruco.CORNER_REFINE_*``) that finds the corners it starts from."""
    make: Callable[[str], CornerRefiner]
    """Makes the refiner for markers of a dictionary (by name)."""


class OpenCVRefinement:
    """OpenCV's own refinement: the corners as ``detectMarkers`` found them, no covariance."""

    def __init__(self, dictionary: str) -> None:
        del dictionary  # OpenCV already refined the corners, whatever the dictionary

    def refine(self, gray: np.ndarray, found: Sequence[Found], camera: CameraModel | None) -> list[Refined]:
        return [(corners, None) for _, corners in found]


class _Fits:
    """The project's fits for one camera; ``_for`` makes them anew when the camera changes."""

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = camera
        self.edges = EdgeRefiner(camera)
        self.model = ModelRefiner(camera)
        self.template = TemplateRefiner(camera, self.model)


class EdgeRefinement:
    """``edges``: lines fitted to each marker's outer edges (:mod:`.edges`)."""

    def __init__(self, dictionary: str) -> None:
        self._cells = dictionaries.info(dictionary).bits + 2
        self._fits: _Fits | None = None

    def refine(self, gray: np.ndarray, found: Sequence[Found], camera: CameraModel | None) -> list[Refined]:
        if self._fits is None or self._fits.camera is not camera:
            self._fits = _Fits(camera)
        refined: list[Refined] = [(corners, None) for _, corners in found]
        fitted = self._fits.edges.refine_many(gray, [corners for _, corners in found], self._cells)
        for k, fit in enumerate(fitted):
            if fit is not None:
                refined[k] = fit
        return refined


class ModelRefinement:
    """``model``: the decoded marker fitted to its pixels (:mod:`.template`, :mod:`.model`).

    From OpenCV's contour-fitted corners, moved half a pixel out to the border's outer edges, the
    template fit; where it gives up, the edge fit and then, from its corners, the model fit, used
    where it agrees with the edge fit within the edge fit's uncertainty.
    """

    def __init__(self, dictionary: str) -> None:
        self._dictionary = dictionary
        self._cells = dictionaries.info(dictionary).bits + 2
        self._fits: _Fits | None = None

    def refine(self, gray: np.ndarray, found: Sequence[Found], camera: CameraModel | None) -> list[Refined]:
        if self._fits is None or self._fits.camera is not camera:
            self._fits = _Fits(camera)
        fits = self._fits
        refined: list[Refined] = [(corners, None) for _, corners in found]
        pending = []  # markers the template fit gave up on
        for k, (marker_id, corners) in enumerate(found):
            cells = dictionaries.marker_cells(self._dictionary, marker_id)
            fitted = fits.template.refine(gray, expand(corners[None], CONTOUR_INSET_PX)[0], cells)
            if fitted is None:
                pending.append(k)
            else:
                refined[k] = fitted
        if not pending:
            return refined
        by_edges = fits.edges.refine_many(gray, [refined[k][0] for k in pending], self._cells)
        for k, fit in zip(pending, by_edges, strict=True):
            if fit is not None:
                refined[k] = fit
        for k in pending:
            corners, cov = refined[k]
            cells = dictionaries.marker_cells(self._dictionary, found[k][0])
            # The edge fit's uncertainty: how far the model fit may move from its corners.
            fitted = fits.model.refine(gray, corners, cells, corner_sigma_px(cov))
            if fitted is not None:
                refined[k] = fitted
        return refined


REGISTRY: dict[str, Registered] = {
    "edges": Registered(cv2.aruco.CORNER_REFINE_NONE, EdgeRefinement),
    # OpenCV's contour lines start the template fit half as far off as its raw corners.
    "model": Registered(cv2.aruco.CORNER_REFINE_CONTOUR, ModelRefinement),
    "none": Registered(cv2.aruco.CORNER_REFINE_NONE, OpenCVRefinement),
    "subpix": Registered(cv2.aruco.CORNER_REFINE_SUBPIX, OpenCVRefinement),
    "contour": Registered(cv2.aruco.CORNER_REFINE_CONTOUR, OpenCVRefinement),
    "apriltag": Registered(cv2.aruco.CORNER_REFINE_APRILTAG, OpenCVRefinement),
}
"""Every refinement by name, the CLI's order."""
