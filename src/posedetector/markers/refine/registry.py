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
from posedetector.markers.refine.common import CONTOUR_INSET_PX, START_BLUR_PX, corner_sigma_px, expand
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
        A marker the refinement cannot measure keeps its corners. ``camera`` is None where pixels
        are taken as undistorted; another camera object than the last frame's starts afresh
        what the refinement carries from marker to marker (its blur estimates)."""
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
    """The project's fits for one camera, and the blur estimates they carry from marker to marker."""

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = camera
        self.edges = EdgeRefiner(camera)
        self.model = ModelRefiner(camera)
        self.template = TemplateRefiner(camera, self.model)
        self.template_blur_px = START_BLUR_PX
        self.model_blur_px = START_BLUR_PX
        """The template fit's and the model fit's last blur estimates: where their next markers'
        fits start (a camera's blur changes slowly)."""

    @staticmethod
    def of(fits: _Fits | None, camera: CameraModel | None) -> _Fits:
        """``fits`` if they are for ``camera`` (the same object), else new ones for it."""
        return fits if fits is not None and fits.camera is camera else _Fits(camera)


class EdgeRefinement:
    """``edges``: lines fitted to each marker's outer edges (:mod:`.edges`)."""

    def __init__(self, dictionary: str) -> None:
        self._cells = dictionaries.info(dictionary).bits + 2
        self._fits: _Fits | None = None

    def refine(self, gray: np.ndarray, found: Sequence[Found], camera: CameraModel | None) -> list[Refined]:
        self._fits = fits = _Fits.of(self._fits, camera)
        refined: list[Refined] = [(corners, None) for _, corners in found]
        by_edges = fits.edges.refine_many(gray, [corners for _, corners in found], self._cells)
        for k, fit in enumerate(by_edges):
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
        self._fits = fits = _Fits.of(self._fits, camera)
        refined: list[Refined] = [(corners, None) for _, corners in found]
        pending = []  # the markers the template fit gives up on
        for k, marker in enumerate(found):
            fitted = self._by_template(gray, marker, fits)
            if fitted is None:
                pending.append(k)
            else:
                refined[k] = fitted
        if pending:
            self._by_edges_and_model(gray, found, pending, fits, refined)
        return refined

    def _by_template(self, gray: np.ndarray, marker: Found, fits: _Fits) -> Refined | None:
        """The template fit of ``marker``; None where it gives up."""
        marker_id, corners = marker
        cells = dictionaries.marker_cells(self._dictionary, marker_id)
        start = expand(corners[None], CONTOUR_INSET_PX)[0]
        outcome = fits.template.refine(gray, start, cells, fits.template_blur_px)
        fits.template_blur_px = outcome.blur_px
        return None if outcome.fit is None else (outcome.fit.corners_px, outcome.fit.cov_px)

    def _by_edges_and_model(
        self,
        gray: np.ndarray,
        found: Sequence[Found],
        pending: list[int],
        fits: _Fits,
        refined: list[Refined],
    ) -> None:
        """The markers ``pending`` (indices into ``found``) into ``refined``: the edge fit of all
        of them, then the model fit of each from the edge fit's corners (or OpenCV's)."""
        by_edges = fits.edges.refine_many(gray, [refined[k][0] for k in pending], self._cells)
        for k, fit in zip(pending, by_edges, strict=True):
            if fit is not None:
                refined[k] = fit
        for k in pending:
            corners, cov = refined[k]
            cells = dictionaries.marker_cells(self._dictionary, found[k][0])
            # The edge fit's uncertainty: how far the model fit may move from its corners.
            outcome = fits.model.refine(gray, corners, cells, corner_sigma_px(cov), fits.model_blur_px)
            fits.model_blur_px = outcome.blur_px
            if outcome.fit is not None:
                refined[k] = (outcome.fit.corners_px, outcome.fit.cov_px)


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
