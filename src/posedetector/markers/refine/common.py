"""What the corner refinements share: quadrilateral helpers, a cheap median, the fits' results.

Corners are (4, 2) px (or (K, 4, 2) for K markers) in OpenCV's order: top-left first, then
clockwise in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEXT = np.array([1, 2, 3, 0])
"""Corner k's next corner (clockwise); side k runs from corner k to corner NEXT[k]."""
PREV = np.array([3, 0, 1, 2])
"""Corner k's previous corner; corner k is where side PREV[k] meets side k."""
OPPOSITE = np.array([2, 3, 0, 1])
"""The corner (or side) across the quadrilateral from k."""

CONTOUR_INSET_PX = 0.5
"""OpenCV's unrefined edges run through the centres of the border's outermost dark pixels, about
half a pixel inside the true edges: refinements start this far further out (see ``expand``)."""

START_BLUR_PX = 0.8
"""The blur σ (px) a fit starts from when there is no earlier estimate (a camera's first marker)."""


def median_rows(x: np.ndarray) -> np.ndarray:
    """Median along the last axis: one partition, cheaper than ``np.median``. For an even length
    it is the upper of the two middle values."""
    k = x.shape[-1] // 2
    return np.partition(x, k, axis=-1)[..., k]


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 2) scaled to unit length along the last axis."""
    return v / np.sqrt((v * v).sum(axis=-1, keepdims=True))


def perp(v: np.ndarray) -> np.ndarray:
    """(x, y) → (y, -x): for a clockwise polygon's edge direction, the outward normal."""
    out = np.empty_like(v)
    out[..., 0], out[..., 1] = v[..., 1], -v[..., 0]
    return out


def expand(corners: np.ndarray, px: float) -> np.ndarray:
    """Corners (K, 4, 2) of the quadrilaterals whose edges lie ``px`` outside those of ``corners``
    (K, 4, 2), convex and clockwise.

    Two lines with unit normals n1, n2 each moved d along their normal meet d (n1 + n2) / (1 + n1·n2)
    from where they met (convex corners: n1·n2 > -1).
    """
    normal = unit(perp(corners[:, NEXT] - corners))
    prev = normal[:, PREV]
    return corners + px * (prev + normal) / (1.0 + (prev * normal).sum(axis=2, keepdims=True))


def corner_sigma_px(cov: np.ndarray | None) -> float | None:
    """RMS standard error (px) of a corner coordinate from the corners' (8, 8) covariance px²."""
    return None if cov is None else float(np.sqrt(np.trace(cov) / 8.0))


@dataclass(frozen=True)
class Fit:
    """One marker's corners fitted to its pixels."""

    corners_px: np.ndarray
    """(4, 2) px, OpenCV's order."""
    cov_px: np.ndarray
    """(8, 8) px², the covariance of (x0, y0, ..., x3, y3)."""
    steps: int
    """Gauss-Newton steps of the last pass."""


@dataclass(frozen=True)
class FitOutcome:
    """What a fit of one marker gives: its corners, if they are to be trusted, and the blur for
    the next marker's fit to start from."""

    fit: Fit | None
    """None where the fit gave up or is not to be trusted (the caller keeps its corners)."""
    blur_px: float
    """The blur σ (px) estimate after this marker, to start the next marker's fit from (the
    camera's blur changes slowly); the blur it started from where the fit got nowhere."""
