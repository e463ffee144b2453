"""Geometry of what is printed: a square marker, chessboards and OpenCV's ChArUco boards.

Object points are in mm in the target's plane frame (z = 0), the frame OpenCV's detectors,
``solvePnP`` and ``calibrateCamera`` use for it:

- marker: origin at its centre, x right, y up, z out of the face; corner 0 (top-left) at
  (-L/2, L/2, 0), then clockwise;
- chessboard: origin at the first inner corner, x along a row, y down the columns;
- ChArUco: OpenCV's board frame, origin at the board's top-left outer corner, x right, y down.

Pose, calibration and the simulator all take their object points from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.markers import dictionaries


def marker_object_points(side_mm: float) -> np.ndarray:
    """(4, 3) corners (mm) of a marker of side ``side_mm`` in its own frame.

    OpenCV's order (top-left, then clockwise), as ``SOLVEPNP_IPPE_SQUARE`` requires.
    """
    h = side_mm / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class ChessboardGeometry:
    """A chessboard with ``cols`` x ``rows`` INNER corners and squares of ``square_mm``."""

    cols: int = 9
    rows: int = 6
    square_mm: float = 25.0

    def corners_mm(self) -> np.ndarray:
        """(rows * cols, 3) inner corners in mm, row by row, in the board frame."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.stack([j.ravel() * self.square_mm, i.ravel() * self.square_mm, np.zeros(j.size)], axis=1)
        return pts.astype(np.float64)


@dataclass(frozen=True)
class CharucoGeometry:
    """OpenCV's ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square_mm``.

    The markers' black squares are ``marker_mm`` wide and come from ``dictionary``; ``legacy`` is the
    layout of OpenCV < 4.6 (and many online generators).
    """

    squares_x: int = 5
    squares_y: int = 7
    square_mm: float = 40.0
    marker_mm: float = 20.0
    dictionary: str = "DICT_6X6_250"
    legacy: bool = False

    def board(self) -> cv2.aruco.CharucoBoard:
        """OpenCV's board object, lengths in mm (raises ``InputError`` for an unknown dictionary)."""
        b = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y),
            self.square_mm,
            self.marker_mm,
            dictionaries.get_dictionary(self.dictionary),
        )
        b.setLegacyPattern(self.legacy)
        return b

    def corners_mm(self) -> np.ndarray:
        """(N, 3) ChArUco corners in mm in the board frame, in OpenCV's corner id order."""
        return np.asarray(self.board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)


BoardGeometry = ChessboardGeometry | CharucoGeometry
