"""Calibration patterns: what the board is, finding it in an image, and how sharp it looks.

A chessboard is given by its INNER corners (``cols`` x ``rows``, as ``findChessboardCornersSB`` and
the original system count them); a ChArUco board by its squares (``cols`` x ``rows``, as OpenCV's
``CharucoBoard`` counts them). Object points are in mm in OpenCV's frame for each pattern (see
:mod:`posedetector.markers.boards`), so a detection feeds ``calibrateCamera`` directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.markers import dictionaries
from posedetector.markers.boards import BoardGeometry, CharucoGeometry, ChessboardGeometry

CHESSBOARD = "chessboard"
CHARUCO = "charuco"
PATTERNS = (CHESSBOARD, CHARUCO)

MIN_CHARUCO_CORNERS = 6
"""A partial ChArUco view needs at least this many corners (and not all on one line) to be used."""

SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE
# SB then cornerSubPix beats CALIB_CB_ACCURACY, at a quarter of its time (docs/calibration.md).
SUBPIX_WINDOW = 0.35
"""cornerSubPix's half-window as a fraction of the smallest corner spacing."""
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


@dataclass(frozen=True)
class PatternSpec:
    """A calibration board.

    chessboard: ``cols`` x ``rows`` inner corners, ``square_mm`` squares.
    charuco: ``cols`` x ``rows`` squares of ``square_mm`` with markers of ``marker_mm`` from
    ``dictionary``; ``legacy`` for boards made with OpenCV < 4.6 (and many online generators).
    """

    kind: str
    cols: int
    rows: int
    square_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_6X6_250"
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.kind not in PATTERNS:
            raise InputError(f"unknown pattern {self.kind!r}: use chessboard or charuco")
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise InputError(f"--square-mm {self.square_mm:g} must be a positive length in mm")
        if self.kind == CHESSBOARD:
            if self.cols < 2 or self.rows < 2:
                raise InputError(
                    f"a {self.cols}x{self.rows} chessboard is too small: --cols/--rows count INNER corners "
                    "(a board of 10x7 squares has 9x6 inner corners), at least 2 each"
                )
            return
        if self.cols < 3 or self.rows < 3:
            raise InputError(f"a {self.cols}x{self.rows} ChArUco board is too small: at least 3x3 squares")
        if self.marker_mm is None:
            raise InputError("--pattern charuco needs --marker-mm (the side of the markers' black square)")
        if not (math.isfinite(self.marker_mm) and 0 < self.marker_mm < self.square_mm):
            raise InputError(
                f"--marker-mm {self.marker_mm:g} must be positive and smaller than --square-mm "
                f"{self.square_mm:g}"
            )
        d = dictionaries.info(self.dictionary)
        object.__setattr__(self, "dictionary", d.name)
        needed = (self.cols * self.rows) // 2
        if needed > d.num_ids:
            raise InputError(
                f"a {self.cols}x{self.rows} ChArUco board needs {needed} markers but {d.name} has only "
                f"{d.num_ids}"
            )

    # -- geometry ------------------------------------------------------------------------------
    @property
    def grid(self) -> tuple[int, int]:
        """(columns, rows) of the corner grid: the chessboard's inner corners, or ChArUco's squares - 1."""
        if self.kind == CHESSBOARD:
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    @property
    def n_corners(self) -> int:
        gx, gy = self.grid
        return gx * gy

    def object_points(self) -> np.ndarray:
        """(N, 3) corners in mm in OpenCV's frame for the pattern, indexed by corner id."""
        return self.geometry().corners_mm()

    def geometry(self) -> BoardGeometry:
        """The board's geometry (what the synthetic board source and the renderer draw, too)."""
        if self.kind == CHESSBOARD:
            return ChessboardGeometry(self.cols, self.rows, self.square_mm)
        return CharucoGeometry(
            self.cols, self.rows, self.square_mm, float(self.marker_mm or 0), self.dictionary, self.legacy
        )

    def board(self) -> cv2.aruco.CharucoBoard:
        """OpenCV's ChArUco board; raises ``ValueError`` for a chessboard."""
        geometry = self.geometry()
        if not isinstance(geometry, CharucoGeometry):
            raise ValueError("a chessboard has no ChArUco board")
        return geometry.board()

    def describe(self) -> str:
        if self.kind == CHESSBOARD:
            return f"chessboard {self.cols}x{self.rows} inner corners, {self.square_mm:g} mm squares"
        legacy = ", legacy pattern" if self.legacy else ""
        return (
            f"ChArUco {self.cols}x{self.rows} squares, {self.square_mm:g} mm squares, "
            f"{self.marker_mm:g} mm markers, {self.dictionary}{legacy}"
        )

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"pattern": self.kind, "cols": self.cols, "rows": self.rows}
        d["square_mm"] = self.square_mm
        if self.kind == CHARUCO:
            d.update(marker_mm=self.marker_mm, dictionary=self.dictionary, legacy=self.legacy)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PatternSpec:
        return cls(
            str(d["pattern"]),
            int(d["cols"]),
            int(d["rows"]),
            float(d["square_mm"]),
            None if d.get("marker_mm") is None else float(d["marker_mm"]),
            str(d.get("dictionary") or "DICT_6X6_250"),
            bool(d.get("legacy", False)),
        )


@dataclass
class Detection:
    """The pattern found in one image: corner ``ids`` (index into the object points) and their pixels.

    ``corners_px`` (N, 2) px, ``object_mm`` (N, 3) mm, ``sharpness_px`` the median 10-90 % edge rise
    width (None when no edge was long enough to measure). ChArUco detections also keep the markers'
    corner correspondences (``marker_object_mm``, ``marker_image_px``) for a first calibration.
    """

    name: str
    image_size: tuple[int, int]
    ids: np.ndarray
    corners_px: np.ndarray
    object_mm: np.ndarray
    sharpness_px: float | None = None
    n_markers: int = 0
    marker_object_mm: np.ndarray | None = None
    marker_image_px: np.ndarray | None = None

    @property
    def n_corners(self) -> int:
        return int(self.ids.size)


class PatternDetector:
    """Finds a :class:`PatternSpec` in images (BGR or gray uint8).

    Chessboards: ``findChessboardCornersSB`` then ``cornerSubPix`` with a window scaled to the corner
    spacing. ChArUco: OpenCV's ``CharucoDetector``; a ``camera`` (a first calibration) makes it place
    the corners from the markers' pose instead of local homographies before refining them, as OpenCV's
    calibration sample does.
    """

    def __init__(self, spec: PatternSpec, camera: CameraModel | None = None) -> None:
        self.spec = spec
        self._object = spec.object_points()
        self._charuco: cv2.aruco.CharucoDetector | None = None
        self._board: cv2.aruco.CharucoBoard | None = None
        self._marker_obj: dict[int, np.ndarray] = {}
        if spec.kind == CHARUCO:
            self._board = spec.board()
            params = cv2.aruco.CharucoParameters()
            if camera is not None:
                params.cameraMatrix = camera.camera_matrix
                params.distCoeffs = camera.dist_coeffs.reshape(1, -1)
            self._charuco = cv2.aruco.CharucoDetector(self._board, params)
            self._marker_obj = {
                int(i): np.asarray(p, np.float64).reshape(4, 3)
                for i, p in zip(self._board.getIds().ravel(), self._board.getObjPoints(), strict=True)
            }

    def detect(self, image: np.ndarray, name: str = "") -> Detection | None:
        """The pattern in ``image``, or None when it is not there (ChArUco: no corner at all)."""
        gray = to_gray(image)
        h, w = gray.shape[:2]
        if self._charuco is None:
            found, corners = cv2.findChessboardCornersSB(gray, self.spec.grid, flags=SB_FLAGS)
            if not found or corners is None:
                return None
            pts = _refine(gray, corners, self.spec.grid)
            ids = np.arange(len(pts), dtype=np.int32)
            det = Detection(name, (w, h), ids, pts, self._object[ids].copy())
        else:
            cc, ci, mc, mi = self._charuco.detectBoard(gray)
            if ci is None or len(ci) == 0:
                return None
            ids = ci.ravel().astype(np.int32)
            order = np.argsort(ids)
            ids = ids[order]
            pts = cc.reshape(-1, 2).astype(np.float64)[order]
            det = Detection(name, (w, h), ids, pts, self._object[ids].copy())
            if mi is not None and len(mi):
                det.n_markers = len(mi)
                obj = [self._marker_obj[int(i)] for i in mi.ravel() if int(i) in self._marker_obj]
                img = [
                    c.reshape(4, 2) for c, i in zip(mc, mi.ravel(), strict=True) if int(i) in self._marker_obj
                ]
                if obj:
                    det.marker_object_mm = np.concatenate(obj).astype(np.float64)
                    det.marker_image_px = np.concatenate(img).astype(np.float64)
        det.sharpness_px = edge_sharpness_px(gray, det, self.spec)
        return det

    def usable(self, det: Detection) -> str | None:
        """Why a detection cannot be used for calibration, or None when it can."""
        if self.spec.kind == CHESSBOARD:
            return None
        if det.n_corners < MIN_CHARUCO_CORNERS:
            return f"only {det.n_corners} ChArUco corners visible (at least {MIN_CHARUCO_CORNERS} needed)"
        assert self._board is not None
        if self._board.checkCharucoCornersCollinear(det.ids.reshape(-1, 1)):
            return "the visible ChArUco corners are all on one line"
        return None


def _refine(gray: np.ndarray, corners: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """cornerSubPix with a half-window of SUBPIX_WINDOW x the smallest corner spacing (2..15 px)."""
    gx, gy = grid
    p = corners.reshape(gy, gx, 2).astype(np.float64)
    spacing = min(
        float(np.linalg.norm(np.diff(p, axis=1), axis=2).min()) if gx > 1 else np.inf,
        float(np.linalg.norm(np.diff(p, axis=0), axis=2).min()) if gy > 1 else np.inf,
    )
    win = int(np.clip(SUBPIX_WINDOW * spacing, 2, 15))
    refined = cv2.cornerSubPix(
        gray, corners.astype(np.float32).copy(), (win, win), (-1, -1), _SUBPIX_CRITERIA
    )
    return refined.reshape(-1, 2).astype(np.float64)


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


# ------------------------------------------------------------------------------------------ sharpness

MIN_EDGE_PX = 10.0
_PROFILE_SAMPLES = 41
_ALONG = (-0.15, 0.0, 0.15)


def edge_sharpness_px(gray: np.ndarray, det: Detection, spec: PatternSpec) -> float | None:
    """Median width in px over which the board's black-white edges rise from 10 % to 90 %.

    The measure of ``cv2.estimateChessboardSharpness`` (which needs a complete chessboard), taken on
    the edge between every two neighbouring corners found, so partial ChArUco views work too. Each
    profile runs along the grid's other axis, from inside one square to inside its neighbour (within
    the two squares however skewed, clear of ChArUco markers); its width is converted to the distance
    across the edge. None if no edge of at least ``MIN_EDGE_PX`` with enough contrast was found.
    """
    gx, _ = spec.grid
    pos = {int(i): k for k, i in enumerate(det.ids)}
    p = det.corners_px
    a_idx, b_idx, v_list = [], [], []
    for k, i in enumerate(det.ids):
        i = int(i)
        col = i % gx
        # (neighbour along one axis, the two candidates along the other axis)
        for j, across in (
            ((i + 1) if col + 1 < gx else -1, (i + gx, i - gx)),
            (i + gx, ((i + 1) if col + 1 < gx else -1, (i - 1) if col > 0 else -1)),
        ):
            if j not in pos:
                continue
            other = next((c for c in across if c in pos), None)
            if other is None:
                continue
            sign = 1.0 if other in (i + gx, i + 1) else -1.0
            a_idx.append(k)
            b_idx.append(pos[j])
            v_list.append(sign * (p[pos[other]] - p[k]))
    if not a_idx:
        return None
    a, b, v = p[a_idx], p[b_idx], np.asarray(v_list)
    length = np.linalg.norm(b - a, axis=1)
    vlen = np.linalg.norm(v, axis=1)
    keep = (length >= MIN_EDGE_PX) & (vlen >= MIN_EDGE_PX)
    if not np.any(keep):
        return None
    a, b, v, length, vlen = a[keep], b[keep], v[keep], length[keep], vlen[keep]
    d = (b - a) / length[:, None]
    across_sin = np.abs(d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0]) / vlen
    if spec.kind == CHARUCO:
        margin = (spec.square_mm - float(spec.marker_mm or 0)) / 2 / spec.square_mm
        frac = min(0.4, 0.8 * margin)
    else:
        frac = 0.4
    t = np.linspace(-frac, frac, _PROFILE_SAMPLES)
    mid = (a + b) / 2
    pts = (
        mid[:, None, None, :]
        + np.asarray(_ALONG)[None, :, None, None] * length[:, None, None, None] * d[:, None, None, :]
        + t[None, None, :, None] * v[:, None, None, :]
    )  # (E, 3, M, 2)
    e = len(mid)
    maps = pts.reshape(e * len(_ALONG), _PROFILE_SAMPLES, 2).astype(np.float32)
    vals = cv2.remap(gray.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR)
    prof = vals.reshape(e, len(_ALONG), _PROFILE_SAMPLES).mean(axis=1)
    ends = 4
    lo, hi = prof[:, :ends].mean(axis=1), prof[:, -ends:].mean(axis=1)
    flip = hi < lo
    prof[flip] = prof[flip][:, ::-1]
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    contrast = hi - lo
    ok = contrast > 20.0
    if not np.any(ok):
        return None
    norm = (prof[ok] - lo[ok, None]) / contrast[ok, None]
    norm = np.maximum.accumulate(norm, axis=1)
    step = 2 * frac * vlen[ok] / (_PROFILE_SAMPLES - 1)
    widths = (_crossing(norm, 0.9) - _crossing(norm, 0.1)) * step * across_sin[ok]
    return float(np.median(widths))


def _crossing(norm: np.ndarray, level: float) -> np.ndarray:
    """Fractional sample index where each monotone row first reaches ``level``."""
    above = norm >= level
    k = np.argmax(above, axis=1)
    k = np.clip(k, 1, norm.shape[1] - 1)
    rows = np.arange(len(norm))
    v0, v1 = norm[rows, k - 1], norm[rows, k]
    frac = np.where(v1 > v0, (level - v0) / np.where(v1 > v0, v1 - v0, 1.0), 0.0)
    return (k - 1) + np.clip(frac, 0.0, 1.0)
