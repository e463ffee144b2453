"""Planar targets the renderer can draw: markers, chessboards and ChArUco boards.

Each target lives in the plane frame (z = 0) OpenCV uses for it, so a rendered pose compares
directly with what OpenCV's detectors and ``solvePnP`` return: a marker's is centred, x right, y up,
z out of the face, corners as :func:`~posedetector.markers.boards.marker_object_points`; boards' are
those of :mod:`posedetector.markers.boards`, extended here with a printed margin.

Lengths in mm. A texture is a float32 image in [0, 1] (0 black, 1 white) plus the affine map from
plane mm to texel coordinates (texel centres at integers, as ``cv2.remap`` wants).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from posedetector.markers import dictionaries
from posedetector.markers.boards import (
    BoardGeometry,
    CharucoGeometry,
    ChessboardGeometry,
    marker_object_points,
)

MAX_TEXTURE_PX = 8192


@dataclass(frozen=True)
class Texture:
    image: np.ndarray
    plane2tex: np.ndarray
    """(3, 3) affine map from plane (x, y, 1) in mm to texture pixel coordinates."""


class Target:
    """A printed planar pattern: ``cell_mm`` is the size of its smallest feature."""

    cell_mm: float

    def outline_mm(self) -> np.ndarray:
        """(N, 2) polygon of the printed area (quiet zone included) in plane mm."""
        raise NotImplementedError

    def cells(self) -> tuple[np.ndarray, float, float]:
        """(grid of cell values in {0, 1}, plane x of the grid's left edge, plane y of its top edge)."""
        raise NotImplementedError

    y_down: bool = True
    """True when plane y grows downwards in the texture (boards); markers have y up."""

    def texture(self, texels_per_mm: float) -> Texture:
        """The pattern rasterized with an integer number of texels per cell so edges land on texel edges."""
        grid, x0, y0 = self.cells()
        n = max(2, math.ceil(texels_per_mm * self.cell_mm))
        n = min(n, max(2, MAX_TEXTURE_PX // max(grid.shape)))
        image = _kron(grid, n)
        s = n / self.cell_mm  # texels per mm
        sy = s if self.y_down else -s
        # Texel i covers [i, i+1) from the left edge; its centre is at integer i in remap coordinates.
        plane2tex = np.array([[s, 0.0, -x0 * s - 0.5], [0.0, sy, -y0 * sy - 0.5], [0.0, 0.0, 1.0]])
        return Texture(image, plane2tex)


def _kron(grid: np.ndarray, n: int) -> np.ndarray:
    return np.kron(grid.astype(np.float32), np.ones((n, n), np.float32))


@dataclass(frozen=True)
class MarkerTarget(Target):
    """One marker of side ``side_mm`` (outer edge of the black border) with a white quiet zone."""

    dictionary: str
    marker_id: int
    side_mm: float = 50.0
    quiet_zone_cells: int = 1

    y_down = False

    def __post_init__(self) -> None:
        dictionaries.check_id(self.dictionary, self.marker_id)

    @property
    def cell_mm(self) -> float:  # type: ignore[override]
        return self.side_mm / (dictionaries.info(self.dictionary).bits + 2)

    def corners_mm(self) -> np.ndarray:
        """(4, 3) corners in OpenCV's order: top-left, top-right, bottom-right, bottom-left."""
        return marker_object_points(self.side_mm)

    def outline_mm(self) -> np.ndarray:
        h = self.side_mm / 2 + self.quiet_zone_cells * self.cell_mm
        return np.array([[-h, h], [h, h], [h, -h], [-h, -h]])

    def cells(self) -> tuple[np.ndarray, float, float]:
        grid = dictionaries.marker_cells(self.dictionary, self.marker_id)
        q = self.quiet_zone_cells
        grid = np.pad(grid, q, constant_values=1)
        h = self.side_mm / 2 + q * self.cell_mm
        return grid, -h, h


@dataclass(frozen=True)
class ChessboardTarget(ChessboardGeometry, Target):
    """A :class:`ChessboardGeometry` printed top-left square black with a white margin of
    ``margin_squares`` squares beyond its outer squares."""

    margin_squares: int = 1

    @property
    def cell_mm(self) -> float:  # type: ignore[override]
        return self.square_mm

    def _extent(self) -> tuple[float, float, float, float]:
        m = (1 + self.margin_squares) * self.square_mm
        return -m, -m, (self.cols - 1) * self.square_mm + m, (self.rows - 1) * self.square_mm + m

    def outline_mm(self) -> np.ndarray:
        x0, y0, x1, y1 = self._extent()
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def cells(self) -> tuple[np.ndarray, float, float]:
        sq_y, sq_x = np.mgrid[0 : self.rows + 1, 0 : self.cols + 1]
        grid = ((sq_x + sq_y) % 2).astype(np.uint8)  # top-left square black
        grid = np.pad(grid, self.margin_squares, constant_values=1)
        x0, y0, _, _ = self._extent()
        return grid, x0, y0


@dataclass(frozen=True)
class CharucoTarget(CharucoGeometry, Target):
    """A :class:`CharucoGeometry` drawn by OpenCV itself, with a white margin of ``margin_squares``."""

    margin_squares: float = 0.5

    @property
    def cell_mm(self) -> float:  # type: ignore[override]
        return self.square_mm

    def outline_mm(self) -> np.ndarray:
        m = self.margin_squares * self.square_mm
        x1, y1 = self.squares_x * self.square_mm + m, self.squares_y * self.square_mm + m
        return np.array([[-m, -m], [x1, -m], [x1, y1], [-m, y1]])

    def texture(self, texels_per_mm: float) -> Texture:
        n = max(8, math.ceil(texels_per_mm * self.square_mm))
        n = min(n, MAX_TEXTURE_PX // (max(self.squares_x, self.squares_y) + 1))
        size = (self.squares_x * n, self.squares_y * n)
        img = self.board().generateImage(size, marginSize=0, borderBits=1)
        mpx = round(self.margin_squares * n)
        img = np.pad(img, mpx, constant_values=255).astype(np.float32) / 255.0
        s = n / self.square_mm
        plane2tex = np.array([[s, 0.0, mpx - 0.5], [0.0, s, mpx - 0.5], [0.0, 0.0, 1.0]])
        return Texture(img, plane2tex)


BoardTarget = ChessboardTarget | CharucoTarget


def board_target(board: BoardGeometry) -> BoardTarget:
    """The renderer's target for ``board``: ``board`` itself if it is a target, else the board with the
    default white margin."""
    if isinstance(board, ChessboardTarget | CharucoTarget):
        return board
    cls = CharucoTarget if isinstance(board, CharucoGeometry) else ChessboardTarget
    return cls(**{f.name: getattr(board, f.name) for f in dataclasses.fields(board)})
