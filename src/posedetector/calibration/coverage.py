"""How well a set of views covers what a calibration needs: ROS-style bars and a grid of the image.

The four numbers of a view follow ROS ``camera_calibration``: X and Y (where the board is, 0..1,
the image shrunk by half the board so a large board can still reach 0 and 1), Size (sqrt of the
board's image area / the image's area) and Skew (2 x |90° - the angle at one outer corner|, in rad,
capped at 1). A view is worth keeping when its numbers differ from every kept view's by more than
0.2 in sum (ROS's threshold). A bar's progress is the range covered / its target: X 0.7, Y 0.7,
Size 0.4, Skew 0.5 (small sizes and skews are not rewarded, as in ROS).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from posedetector.calibration.patterns import Detection

PARAM_NAMES = ("X", "Y", "Size", "Skew")
PARAM_TARGETS = (0.7, 0.7, 0.4, 0.5)
MIN_PARAM_DISTANCE = 0.2
ROS_ENOUGH_VIEWS = 40


@dataclass(frozen=True)
class ViewParams:
    x: float
    y: float
    size: float
    skew: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.size, self.skew)

    def distance(self, other: ViewParams) -> float:
        return float(sum(abs(a - b) for a, b in zip(self.as_tuple(), other.as_tuple(), strict=True)))


@dataclass(frozen=True)
class Bar:
    """One coverage bar: the range [lo, hi] covered and ``progress`` (0..1) toward its target."""

    name: str
    lo: float
    hi: float
    progress: float


def outer_corners(det: Detection, grid: tuple[int, int]) -> np.ndarray | None:
    """(4, 2) px of the largest grid rectangle whose four corners were all found (up-left, up-right,
    down-right, down-left in board order), or None when no rectangle exists."""
    gx, gy = grid
    present = np.zeros((gy, gx), bool)
    cols, rows = det.ids % gx, det.ids // gx
    present[rows, cols] = True
    pos = {int(i): k for k, i in enumerate(det.ids)}
    if present.all():
        best = (0, gx - 1, 0, gy - 1)
    else:
        best, best_area = None, 0
        row_sets = [np.flatnonzero(present[r]) for r in range(gy)]
        for r0 in range(gy):
            for r1 in range(r0 + 1, gy):
                both = np.intersect1d(row_sets[r0], row_sets[r1], assume_unique=True)
                if len(both) >= 2:
                    area = (both[-1] - both[0]) * (r1 - r0)
                    if area > best_area:
                        best, best_area = (int(both[0]), int(both[-1]), r0, r1), area
        if best is None:
            return None
    c0, c1, r0, r1 = best
    ids = (r0 * gx + c0, r0 * gx + c1, r1 * gx + c1, r1 * gx + c0)
    return np.array([det.corners_px[pos[i]] for i in ids])


def view_params(det: Detection, grid: tuple[int, int]) -> ViewParams | None:
    """ROS camera_calibration's (X, Y, Size, Skew) of one detection, or None without an outer rectangle."""
    quad = outer_corners(det, grid)
    if quad is None:
        return None
    w, h = det.image_size
    ul, ur, dr, dl = quad
    a, b, c = ur - ul, dr - ur, dl - dr
    p, q = b + c, a + b
    area = abs(p[0] * q[1] - p[1] * q[0]) / 2
    border = math.sqrt(area)
    mean = det.corners_px.mean(axis=0)
    px = min(1.0, max(0.0, (mean[0] - border / 2) / max(w - border, 1e-9)))
    py = min(1.0, max(0.0, (mean[1] - border / 2) / max(h - border, 1e-9)))
    size = math.sqrt(area / (w * h))
    ab, cb = ul - ur, dr - ur
    cosang = float(np.dot(ab, cb) / max(np.linalg.norm(ab) * np.linalg.norm(cb), 1e-12))
    angle = math.acos(max(-1.0, min(1.0, cosang)))
    skew = min(1.0, 2.0 * abs(math.pi / 2 - angle))
    return ViewParams(px, py, size, skew)


def bars(params: Sequence[ViewParams]) -> list[Bar]:
    """Coverage bars over kept views (all zero with none)."""
    if not params:
        return [Bar(n, 0.0, 0.0, 0.0) for n in PARAM_NAMES]
    arr = np.array([p.as_tuple() for p in params])
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    lo[2:] = 0.0  # ROS: don't reward small size or skew
    return [
        Bar(n, float(lo_i), float(hi_i), float(min((hi_i - lo_i) / t, 1.0)))
        for n, lo_i, hi_i, t in zip(PARAM_NAMES, lo, hi, PARAM_TARGETS, strict=True)
    ]


def bars_complete(bs: Sequence[Bar]) -> bool:
    return all(b.progress >= 1.0 for b in bs)


def nearest_view(p: ViewParams, kept: Sequence[ViewParams]) -> tuple[int, float]:
    """(index, distance) of the kept view closest to ``p``; (-1, inf) when nothing is kept."""
    if not kept:
        return -1, math.inf
    d = [p.distance(k) for k in kept]
    i = int(np.argmin(d))
    return i, d[i]


def grid_shape(image_size: tuple[int, int], cols: int = 8) -> tuple[int, int]:
    """(cols, rows) of the coverage grid: ``cols`` across, rows to keep cells roughly square."""
    w, h = image_size
    return cols, max(3, round(cols * h / w))


def grid_counts(dets: Sequence[Detection], image_size: tuple[int, int], cols: int = 8) -> np.ndarray:
    """(rows, cols) array: how many views put at least one corner in each cell of the image."""
    gc, gr = grid_shape(image_size, cols)
    w, h = image_size
    out = np.zeros((gr, gc), np.int32)
    for det in dets:
        c = np.clip((det.corners_px[:, 0] / w * gc).astype(int), 0, gc - 1)
        r = np.clip((det.corners_px[:, 1] / h * gr).astype(int), 0, gr - 1)
        hit = np.zeros_like(out, bool)
        hit[r, c] = True
        out += hit
    return out


CORNER_NAMES = ("top-left", "top-right", "bottom-right", "bottom-left")


def corner_counts(dets: Sequence[Detection], image_size: tuple[int, int], fraction: float = 0.2) -> list[int]:
    """Views with a corner within ``fraction`` of the width and height of each image corner
    (top-left, top-right, bottom-right, bottom-left): where distortion is largest and least seen."""
    w, h = image_size
    counts = [0, 0, 0, 0]
    for det in dets:
        u, v = det.corners_px[:, 0], det.corners_px[:, 1]
        left, right = u < fraction * w, u > (1 - fraction) * w
        top, bottom = v < fraction * h, v > (1 - fraction) * h
        for k, m in enumerate((top & left, top & right, bottom & right, bottom & left)):
            counts[k] += bool(np.any(m))
    return counts


def coverage_quality(dets: Sequence[Detection], image_size: tuple[int, int]) -> float:
    """OpenCV interactive-calibration's coverage figure: mean / std of corner counts over a 10 x 10
    grid of the image (it asks for > 1.8: corners spread evenly)."""
    w, h = image_size
    counts = np.zeros((10, 10))
    for det in dets:
        c = np.clip((det.corners_px[:, 0] / (w // 10)).astype(int), 0, 9)
        r = np.clip((det.corners_px[:, 1] / (h // 10)).astype(int), 0, 9)
        np.add.at(counts, (r, c), 1)
    return float(counts.mean() / (counts.std() + 1e-7))


# --------------------------------------------------------------------------------------------- text


def format_bar(bar: Bar, width: int = 10) -> str:
    """``X [#######---] 0.71`` (the number is the covered range)."""
    n = int(bar.progress * width + 1e-9)  # a full bar only when the target is reached
    return f"{bar.name} [{'#' * n}{'-' * (width - n)}] {bar.hi - bar.lo:.2f}"


def format_bars(bs: Sequence[Bar], width: int = 10) -> str:
    return "  ".join(format_bar(b, width) for b in bs)


def format_grid(counts: np.ndarray) -> list[str]:
    """The coverage grid as text: per cell, the number of views that reached it ('.' none, '+' 10 or more)."""
    gc = counts.shape[1]
    lines = ["+" + "-" * gc + "+"]
    for row in counts:
        lines.append("|" + "".join("." if v == 0 else ("+" if v >= 10 else str(int(v))) for v in row) + "|")
    lines.append("+" + "-" * gc + "+")
    return lines
