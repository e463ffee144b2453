"""Marker corners by fitting the whole decoded marker to its pixels (refinement ``model``).

Once a marker is decoded its pattern is known cell by cell. Its image is then predicted by four
corners (a homography from the marker's cell grid to undistorted image coordinates), the blur of
the lens (a Gaussian of σ px) and the grey levels of black and white (each a plane across the
marker, for uneven light) and, where it blurs into the fitted pixels, of what lies beyond a
one-cell quiet zone. Those are fitted to the marker's pixels and half a cell of its quiet zone by
Gauss-Newton with robust weights: the maximum-likelihood estimate under that model.

The prediction is drawn by OpenCV, in the image: the pattern, one template pixel per drawn point,
is remapped through the homography (and the lens distortion) onto a crop round the marker at
SUBPIXELS x SUBPIXELS points per pixel, blurred there and averaged over each pixel's area, which
is exact for a Gaussian blur whatever the perspective. A step moves the pattern under the pixels,
so the Jacobian is the prediction's gradient times each pixel's motion; a Gaussian's change with
its σ is σ times the Laplacian of the blurred image. Markers with cells over MAX_CELL_PX are
fitted on the image shrunk by an integer factor (their pixels' areas averaged).

The ``model`` refinement first tries the cheaper template fit (:mod:`posedetector.markers.refine.template`,
the same model drawn once per marker) from OpenCV's corners; this fit is for the markers where
that gives up. The edge fit starts it and checks it: where the two disagree beyond the edge fit's
own uncertainty, the image is not what the model describes, and the edge fit's corners are kept.

Coordinates: *cells* on the marker's grid (its outer corners at (0, 0) and (n, n)); the *plane*,
undistorted (normalized with a camera, else px); *working px*, the crop's (maybe shrunk) pixels.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers.refine.common import NEXT, OPPOSITE, START_BLUR_PX, Fit, FitOutcome, median_rows

ITERATIONS = 6
"""Most Gauss-Newton steps from the edge-fitted corners."""
STOP_PX = 3e-3
STOP_SIGMA_PX = 0.01
"""Converged: after the second step, one that moves no corner STOP_PX and the blur less than STOP_SIGMA_PX."""
MARGIN_CELLS = 0.5
"""Quiet zone used round the marker, in cells."""
BEYOND_SHARE = 0.01
"""The background's level is fitted where it blurs into some fitted pixel by more than this share
(of its step from the quiet zone's white): markers with narrow cells. The quiet zone is taken as
one cell wide, the narrowest allowed; where it is wider, the fitted level comes out near white."""
FLAT_SAMPLE = 4
"""One in this many pixels where the prediction is flat is kept, for the grey levels."""
BUSY = 0.005
"""Flat: the prediction changes by less than this share of the contrast per px (along x plus y)."""
SUBPIXELS = 2
"""Points per image pixel along x and y at which the pattern is drawn before each (working) pixel
is averaged; at most MAX_SUBPIXELS per working pixel of a shrunk image."""
MAX_SUBPIXELS = 4
MAX_SIGMA_PX = 2.5
PAD_PX = 8
"""Most crop beyond the fitted pixels, working px: the reach of the largest blur (3 σ) and the
derivative filters."""
SIGMA_HEADROOM_PX = 0.3
"""The crop reaches as far as a blur this much wider than the one the fit starts from (and at most
PAD_PX): fewer pixels to draw. A fit whose blur would grow further is done again on a wider crop."""
MIN_SIGMA_PX = 0.3
"""The narrowest blur a fit takes, px."""
NODE_PX = 4
"""Spacing of the points undistorted exactly; between them, linear (under 2e-3 px for webcam lenses)."""
MAX_CELL_PX = 12.0
"""Cells wider than this (in px) are fitted on the image shrunk to cells of 6-12 px."""
AGREE_SIGMAS = 5.0
AGREE_PX = 0.1
"""The fit is used only where no corner moves more than AGREE_PX + AGREE_SIGMAS standard errors of
the starting (edge-fitted) corners from them."""
MAX_MOVE_CELLS = 0.5
"""A fit that moves a corner further than this from its start (or 1 px) is not trusted."""


def _homography(corners: np.ndarray, n: int) -> np.ndarray:
    """(3, 3) map from cell-grid (u, v) — the marker's outer corners at (0, 0), (n, 0), (n, n),
    (0, n) in OpenCV's corner order — to the points ``corners`` (4, 2)."""
    # OpenCV's takes 32-bit points: ~1e-5 px off, a thousandth of the starting corners' error,
    # which the fit's steps remove; a fraction of the time of an 8x8 system solved by numpy.
    src = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]], np.float32)
    h = cv2.getPerspectiveTransform(src, np.asarray(corners, np.float32))
    # Three corners in a line give no homography, and OpenCV returns a degenerate one instead of
    # failing. A real one's determinant is about the square of a cell's size: over 1e-7 for cells
    # of 2 px in normalized coordinates (fx up to 5000 px); the degenerate ones, ~1e-17.
    if not abs(cv2.determinant(h)) > 1e-12:  # NaN included
        raise np.linalg.LinAlgError("corners in a line: no homography")
    return h


def _across(corners: np.ndarray) -> np.ndarray:
    """Widths (4,) of a quadrilateral across each side: from its middle to the opposite side's, px."""
    mids = (corners + corners[NEXT]) / 2.0
    return np.sqrt(((mids - mids[OPPOSITE]) ** 2).sum(axis=1))


def _sides(corners: np.ndarray) -> np.ndarray:
    """Lengths (4,) of a quadrilateral's sides, px."""
    return np.sqrt(((corners - corners[NEXT]) ** 2).sum(axis=1))


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` x = ``b`` for a symmetric positive definite ``a`` (normal equations); a third of
    numpy's per-call cost, which matters at a few calls per step."""
    ok, x = cv2.solve(a, b.reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        raise np.linalg.LinAlgError("normal equations not positive definite")
    return x.ravel()


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """The points ``pts`` (N, 2) through the homography ``h`` (3, 3)."""
    p = pts @ h[:, :2].T + h[:, 2]
    return p[:, :2] / p[:, 2:3]


def _entry_jacobian(uv: np.ndarray, xy: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(N, 2, 8): how the image ``xy`` = H (u, v) of each grid point moves with H's 8 free entries."""
    u, v = uv[:, 0], uv[:, 1]
    d = h[2, 0] * u + h[2, 1] * v + 1.0
    out = np.zeros((len(uv), 2, 8))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = u / d, v / d, 1.0 / d
    out[:, 1, 3], out[:, 1, 4], out[:, 1, 5] = u / d, v / d, 1.0 / d
    out[:, :, 6] = -xy * (u / d)[:, None]
    out[:, :, 7] = -xy * (v / d)[:, None]
    return out


@functools.lru_cache(maxsize=32)  # up to ~2.7 MB each (48 px per cell): a few markers' sizes and ids
def _template(cells: bytes, n: int, per_cell: int, beyond: bool) -> np.ndarray:
    """``per_cell`` px per cell, float32, over the marker and two rings of cells round it.

    ``beyond``: two channels, the white of the pattern and of a one-cell quiet zone (1 white), and
    what lies beyond that quiet zone (1 there). Otherwise one: the pattern, white all round it.
    """
    grid = np.ones((n + 4, n + 4, 2) if beyond else (n + 4, n + 4), np.float32)
    pattern = np.frombuffer(cells, dtype=np.float32).reshape(n, n)
    if beyond:
        grid[..., 0] = 0.0
        grid[1:-1, 1:-1] = (1.0, 0.0)
        grid[2:-2, 2:-2, 0] = pattern
    else:
        grid[2:-2, 2:-2] = pattern
    size = (n + 4) * per_cell
    return cv2.resize(grid, (size, size), interpolation=cv2.INTER_NEAREST)


def template(cells: np.ndarray, per_cell: int, beyond: bool) -> np.ndarray:
    """The template of a marker whose pattern is ``cells`` ((n, n), 1 white); see ``_template``."""
    cells = np.ascontiguousarray(cells, np.float32)
    return _template(cells.tobytes(), cells.shape[0], per_cell, beyond)


class _Crop:
    """One marker's pixels, maybe shrunk, and the undistorted plane coordinates of their centres."""

    def __init__(
        self,
        refiner: ModelRefiner,
        gray: np.ndarray,
        box: tuple[int, int, int, int],
        shrink: int,
        reach: float = MAX_SIGMA_PX,
        drawn: bool = True,
    ):
        x0, y0, x1, y1 = box
        self.shrink = shrink
        self.reach = reach
        """The widest blur (σ, image px) the crop's margin holds."""
        self.ring_px: np.ndarray | None = None
        """The fitted ring's outer corners (4, 2), image px (set by ``ModelRefiner.prepare``)."""
        self.subpixels = min(SUBPIXELS * shrink, MAX_SUBPIXELS)
        image = gray[y0:y1, x0:x1]
        if shrink > 1:
            # float: the averages of shrink x shrink pixels, not rounded back to 8 bits.
            image = cv2.resize(
                image.astype(np.float32),
                ((x1 - x0) // shrink, (y1 - y0) // shrink),
                interpolation=cv2.INTER_AREA,
            )
        self.image = image
        self.height, self.width = image.shape
        # Working pixel (i, j) is the average of the shrink x shrink pixels from (x0, y0) + shrink (i, j).
        self.origin = (x0 + (shrink - 1) / 2.0, y0 + (shrink - 1) / 2.0)
        # Undistorted exactly at nodes, linearly between: cv2.resize's sampling puts node k of n
        # across a width w at (k + 0.5) w / n - 0.5 in the output's pixel coordinates, so nodes
        # NODE_PX image px apart sit at k NODE_PX + (NODE_PX - 1) / 2 image px from the crop's
        # side, whatever the shrink. A crop whose sides are whole spacings from the image's origin
        # (the usual case) has its nodes on the refiner's grid, worked out once per camera.
        ws = max(2, math.ceil(self.width * shrink / NODE_PX))
        hs = max(2, math.ceil(self.height * shrink / NODE_PX))
        if x0 % NODE_PX == 0 and y0 % NODE_PX == 0 and (x1 - x0, y1 - y0) == (ws * NODE_PX, hs * NODE_PX):
            grid = refiner.node_grid(gray.shape)
            coarse = grid[y0 // NODE_PX : y0 // NODE_PX + hs, x0 // NODE_PX : x0 // NODE_PX + ws]
        else:
            xs = (np.arange(ws) + 0.5) * self.width / ws - 0.5
            ys = (np.arange(hs) + 0.5) * self.height / hs - 0.5
            nodes = np.empty((hs, ws, 2))
            nodes[..., 0], nodes[..., 1] = xs, ys[:, None]
            plane = refiner.to_plane(self.to_pixels(nodes.reshape(-1, 2)))
            coarse = plane.reshape(hs, ws, 2).astype(np.float32)
        self.plane = cv2.resize(coarse, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        # The points the model is drawn at (not needed by the template fit, which draws nothing here).
        self.fine_plane = (
            cv2.resize(
                coarse,
                (self.width * self.subpixels, self.height * self.subpixels),
                interpolation=cv2.INTER_LINEAR,
            )
            if drawn
            else None
        )

    def to_pixels(self, working: np.ndarray) -> np.ndarray:
        """Working-pixel coordinates (N, 2) to the image's pixel coordinates."""
        return working * self.shrink + np.array(self.origin)


def render(
    template: np.ndarray, per_cell: int, crop: _Crop, plane_to_grid: np.ndarray, sigma_px: float
) -> np.ndarray:
    """The marker's blurred template on ``crop``'s working pixels, for the homography
    ``plane_to_grid`` (undistorted plane → cell grid, the inverse of the marker's) and a Gaussian
    blur of ``sigma_px`` image px: (H, W, 2) for a template of two channels (see ``_template``),
    (H, W) for one."""
    # Template pixel k covers cells [k, k + 1) / per_cell of the padded grid: centres at +0.5.
    to_template = np.array(
        [[per_cell, 0, 2 * per_cell - 0.5], [0, per_cell, 2 * per_cell - 0.5], [0, 0, 1.0]]
    )
    maps = cv2.perspectiveTransform(crop.fine_plane, to_template @ plane_to_grid)
    drawn = cv2.remap(
        template,
        maps,
        None,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0.0, 1.0) if template.ndim == 3 else 1.0,
    )
    # Blurred before the pixels' areas are averaged: a Gaussian of under a pixel is poorly sampled
    # on the pixels themselves.
    blurred = cv2.GaussianBlur(drawn, (0, 0), sigma_px * crop.subpixels / crop.shrink)
    return cv2.resize(blurred, (crop.width, crop.height), interpolation=cv2.INTER_AREA)


def _crop_box(
    ring_px: np.ndarray, pad: int, shrink: int, image_shape: tuple[int, ...]
) -> tuple[int, int, int, int] | None:
    """The crop (x0, y0, x1, y1) px round the ring ``ring_px`` (4, 2) px with ``pad`` px to spare:
    its sides on the node grid (see _Crop) where the image allows, else whole working pixels of
    ``shrink`` px; None where less than 2 PAD_PX working px of it are in the image."""
    height, width = image_shape[:2]
    whole = math.lcm(NODE_PX, shrink)  # a width of whole nodes and whole working pixels
    (lo_x, lo_y), (hi_x, hi_y) = ring_px.min(axis=0), ring_px.max(axis=0)
    x0, y0 = (max(0, (math.floor(lo) - pad) // NODE_PX * NODE_PX) for lo in (lo_x, lo_y))
    x1, y1 = (
        low + math.ceil((math.ceil(hi) + pad + 1 - low) / whole) * whole
        for low, hi in ((x0, hi_x), (y0, hi_y))
    )
    if x1 > width:
        x1 = x0 + (width - x0) // shrink * shrink
    if y1 > height:
        y1 = y0 + (height - y0) // shrink * shrink
    if (x1 - x0) // shrink < 2 * PAD_PX or (y1 - y0) // shrink < 2 * PAD_PX:
        return None
    return x0, y0, x1, y1


def _draws_background(start_px: np.ndarray, n: int, shrink: int, blur_px: float) -> bool:
    """Whether what lies beyond the quiet zone blurs into the fitted pixels of a marker of ``n``
    cells with corners ``start_px`` (4, 2) px, by more than BEYOND_SHARE under a blur of
    ``blur_px`` on a crop shrunk ``shrink`` times: then its level is fitted too."""
    across_px = _across(start_px).min() / n / shrink  # narrowest cell, working px
    reach = math.sqrt(blur_px**2 / shrink**2 + 1.0 / 12.0)  # blur and pixel area, working px
    return 0.5 * math.erfc(MARGIN_CELLS * across_px / (reach * math.sqrt(2.0))) > BEYOND_SHARE


@dataclass(frozen=True)
class _Prediction:
    """The model's picture of the marker on the crop's working pixels, and its derivatives."""

    image: np.ndarray
    """(H, W, 2) float32 for a template of two channels (see ``_template``), (H, W) for one."""
    plane_to_grid: np.ndarray
    """(3, 3): the homography it was drawn for, plane → cells."""
    grad_x: np.ndarray
    grad_y: np.ndarray
    """(H W, channels): its gradient per working px."""

    @property
    def two(self) -> bool:
        """The background beyond the quiet zone is a channel of its own."""
        return self.image.ndim == 3


def _predict(
    drawn: np.ndarray, per_cell: int, crop: _Crop, entries: np.ndarray, blur_px: float
) -> _Prediction:
    """The template ``drawn`` (``per_cell`` px per cell) on ``crop`` for the homography of
    ``entries`` (its first 8 entries, cells → plane) under a blur of ``blur_px`` image px.
    Raises LinAlgError for a singular homography."""
    grid_to_plane = np.append(entries, 1.0).reshape(3, 3)
    invertible, plane_to_grid = cv2.invert(grid_to_plane)
    if not invertible:  # OpenCV's LU returns 0 for a singular matrix
        raise np.linalg.LinAlgError("singular homography")
    image = render(drawn, per_cell, crop, plane_to_grid, blur_px)
    channels = 2 if image.ndim == 3 else 1
    grad_x = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, scale=0.125).reshape(-1, channels)
    grad_y = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, scale=0.125).reshape(-1, channels)
    return _Prediction(image, plane_to_grid, grad_x, grad_y)


@dataclass(frozen=True)
class _Pixels:
    """The fitted pixels of a crop."""

    index: np.ndarray
    """(N,): their flat indices in the crop."""
    plane: np.ndarray
    """(N, 2): their centres on the plane."""
    observed: np.ndarray
    """(N,): their grey levels."""
    offset_x: np.ndarray
    offset_y: np.ndarray
    """(N,): where they are from the crop's centre, in its longer side (the levels' planes' terms)."""


def _select_pixels(crop: _Crop, first: _Prediction, n: int) -> _Pixels | None:
    """The pixels inside the quiet-zone ring of the first prediction ``first`` of a marker of
    ``n`` cells where it is not flat, and one in FLAT_SAMPLE of those where it is (for the
    levels); None where fewer than 8 per cell of its side."""
    grid = cv2.perspectiveTransform(crop.plane, first.plane_to_grid)
    lo, hi = -MARGIN_CELLS, n + MARGIN_CELLS
    inside = cv2.inRange(grid, (lo, lo), (hi, hi)).ravel() > 0
    busy = inside & (np.abs(first.grad_x[:, 0]) + np.abs(first.grad_y[:, 0]) > BUSY * crop.shrink)
    flat = np.flatnonzero(inside & ~busy)[::FLAT_SAMPLE]
    index = np.sort(np.concatenate([np.flatnonzero(busy), flat]))
    if len(index) < 8 * n:
        return None
    span = float(max(crop.width, crop.height))
    return _Pixels(
        index,
        crop.plane.reshape(-1, 2)[index].astype(np.float64),
        crop.image.ravel()[index].astype(np.float64),
        (index % crop.width - 0.5 * crop.width) / span,
        (index // crop.width - 0.5 * crop.height) / span,
    )


@dataclass(frozen=True)
class _Normal:
    """A step's normal equations, for the covariance."""

    scaled: np.ndarray
    """(P, P): scaled to unit diagonal."""
    outer: np.ndarray
    """(P, P): the scale, the outer product of the parameters' scales."""
    noise: float
    """The pixels' robust standard deviation, grey levels."""


@dataclass(frozen=True)
class _Step:
    """One Gauss-Newton step of the model fit."""

    entries: np.ndarray
    """(8,): the homography's free entries after it (cells → plane)."""
    blur_px: float
    """The blur after it, px."""
    blur_step_px: float
    """Its change of the blur (before the blur is kept within bounds), px."""
    weight: np.ndarray
    """(N,): the pixels' robust weights, for the next step."""
    levels: np.ndarray
    """(6 or 7,): black's plane and the contrast's (each at the centre, along x, along y) and,
    with two channels, the background's step from black."""
    normal: _Normal


def _fill_level_rows(rows: np.ndarray, prediction: _Prediction, pixels: _Pixels) -> None:
    """Fills ``rows`` (6 or 7, N) with how each pixel's value changes with the grey levels:
    black's plane (1, x, y), the contrast's (the same times the prediction's white channel) and,
    with two channels, the background's step from black (times its channel)."""
    channels = 2 if prediction.two else 1
    value = prediction.image.reshape(-1, channels)[pixels.index].T.astype(np.float64)
    rows[0], rows[1], rows[2] = 1.0, pixels.offset_x, pixels.offset_y
    rows[3] = value[0]
    np.multiply(pixels.offset_x, value[0], out=rows[4])
    np.multiply(pixels.offset_y, value[0], out=rows[5])
    if prediction.two:
        rows[6] = value[1]


def _robust_weights(residual: np.ndarray, weight: np.ndarray, n: int) -> tuple[float, np.ndarray] | None:
    """The noise (robust σ of the ``residual`` (N,) where ``weight`` > 0) and the pixels' new
    weights: Huber at 2 robust σ, far outliers (an occluder, a reflection) dropped. None where
    fewer than 8 per cell of a marker of ``n`` cells were in use."""
    used = np.abs(residual[weight > 0])
    if len(used) < 8 * n:
        return None
    noise = 1.4826 * float(median_rows(used)) + 1e-9
    z = np.abs(residual) / (2.0 * noise)
    return noise, np.where(z <= 1.0, 1.0, 1.0 / np.maximum(z, 1e-12)) * (z < 2.5)


def _fill_motion_rows(
    rows: np.ndarray,
    prediction: _Prediction,
    pixels: _Pixels,
    levels: np.ndarray,
    blur_px: float,
    work_per_plane: tuple[float, float],
    shrink: int,
) -> None:
    """Fills ``rows`` (9, N) with how each pixel's value changes with the homography's 8 entries
    and the blur σ, for the grey ``levels`` and the blur ``blur_px``. A pixel shows the grid point
    (u, v) = H⁻¹ x; a change of H moves that point's image by ∂x/∂H, and the pattern under the
    pixel by the opposite: -∇pred · ∂x/∂H. A Gaussian's change with σ is σ∇²."""
    two = prediction.two
    contrast = levels[3] + levels[4] * pixels.offset_x + levels[5] * pixels.offset_y
    background = levels[6] if two else 0.0  # the background's step from black
    plane_to_grid = prediction.plane_to_grid
    px, py = pixels.plane.T
    grid_point = np.ones((3, len(px)))  # each fitted pixel's point on the cell grid, (u, v, 1)
    grid_point[:2] = cv2.perspectiveTransform(pixels.plane[:, None, :], plane_to_grid)[:, 0].T
    # x = H (u, v, 1) / den with den = h3 · (u, v, 1), which is 1 / (hinv3 · (x, y, 1)).
    inv_den = plane_to_grid[2, 0] * px + plane_to_grid[2, 1] * py + plane_to_grid[2, 2]
    # The picture's gradient: each channel's times its level.
    grad_x, grad_y = prediction.grad_x[pixels.index], prediction.grad_y[pixels.index]
    slope_x, slope_y = contrast * grad_x[:, 0], contrast * grad_y[:, 0]
    if two:
        slope_x += background * grad_x[:, 1]
        slope_y += background * grad_y[:, 1]
    along_x = slope_x * (-work_per_plane[0]) * inv_den
    along_y = slope_y * (-work_per_plane[1]) * inv_den
    np.multiply(grid_point, along_x, out=rows[0:3])
    np.multiply(grid_point, along_y, out=rows[3:6])
    back = -(along_x * px + along_y * py)
    np.multiply(grid_point[:2], back, out=rows[6:8])
    channels = 2 if two else 1
    laplacian = cv2.Laplacian(prediction.image, cv2.CV_32F, ksize=1).reshape(-1, channels)[pixels.index]
    curvature = contrast * laplacian[:, 0] + (background * laplacian[:, 1] if two else 0.0)
    np.multiply(curvature, blur_px / shrink**2, out=rows[8])  # ∂/∂σ = σ∇² (image px)


def _gauss_newton_step(
    prediction: _Prediction,
    pixels: _Pixels,
    weight: np.ndarray,
    entries: np.ndarray,
    blur_px: float,
    work_per_plane: tuple[float, float],
    crop: _Crop,
    n: int,
) -> _Step | None:
    """One step from the homography's ``entries`` and the blur ``blur_px`` whose picture is
    ``prediction``: the levels (linear given the rest) solved first, with the pixels' robust
    ``weight`` from the last step, then all parameters together with the new weights.
    ``work_per_plane`` is working px per plane unit along x and y. None where the contrast is
    not positive or fewer than 8 per cell of the pixels are left."""
    observed = pixels.observed
    # Rows, one per parameter (contiguous, for speed): H's 8 entries, σ, then the levels.
    jac = np.empty((15 + (1 if prediction.two else 0), len(observed)))
    basis = jac[9:]
    _fill_level_rows(basis, prediction, pixels)
    level_rows = basis * weight
    levels = _solve(level_rows @ basis.T, level_rows @ observed)
    if levels[3] <= 0:  # no contrast, or inverted: not this marker
        return None
    residual = observed - levels @ basis
    weighed = _robust_weights(residual, weight, n)
    if weighed is None:
        return None
    noise, weight = weighed
    _fill_motion_rows(jac[:9], prediction, pixels, levels, blur_px, work_per_plane, crop.shrink)
    weighted = jac * weight
    normal = weighted @ jac.T
    # H's entries differ by orders of magnitude: solve with unit diagonal.
    norm = np.sqrt(np.diag(normal)) + 1e-300
    outer = np.outer(norm, norm)
    scaled = normal / outer
    step = _solve(scaled, (weighted @ residual) / norm) / norm
    return _Step(
        entries + step[:8],
        min(max(blur_px + float(step[8]), MIN_SIGMA_PX), crop.reach),
        float(step[8]),
        weight,
        levels,
        _Normal(scaled, outer, noise),
    )


@dataclass(frozen=True)
class _Converged:
    """Where the model fit's steps stopped."""

    grid_to_plane: np.ndarray
    """(3, 3): the homography, cells → plane."""
    plane_corners: np.ndarray
    """(4, 2): the corners on the plane."""
    blur_px: float
    reach_px: float
    """The widest blur the crop held, px."""
    normal: _Normal
    """The last step's normal equations."""
    work_per_plane: tuple[float, float]
    shrink: int
    steps: int


def _corner_covariance(converged: _Converged, n: int) -> np.ndarray:
    """(8, 8) px²: the corners' covariance from the last step's normal equations (the
    homography's 8 entries' block of their inverse, times the noise's variance)."""
    normal = converged.normal
    cov_entries = (cv2.invert(normal.scaled, flags=cv2.DECOMP_CHOLESKY)[1] / normal.outer)[
        :8, :8
    ] * normal.noise**2
    square = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    corners_per_entry = _entry_jacobian(square, converged.plane_corners, converged.grid_to_plane).reshape(
        8, 8
    )
    to_px = np.tile(converged.work_per_plane, 4) * converged.shrink
    return (corners_per_entry @ cov_entries @ corners_per_entry.T) * to_px[:, None] * to_px[None, :]


class ModelRefiner:
    """Fits decoded markers to their pixels; see the module's docstring.

    A refiner holds nothing from one marker to the next but the undistorted node grid of each
    image size (``node_grid``), which depends on the camera alone.
    """

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = camera
        self._grids: dict[tuple[int, ...], np.ndarray] = {}
        """Undistorted nodes by image size (see ``node_grid``)."""

    def node_grid(self, shape: tuple[int, ...]) -> np.ndarray:
        """Undistorted plane coordinates (rows, cols, 2), float32, of the image's points
        ``j NODE_PX + (NODE_PX - 1) / 2`` px along x and y: the nodes of aligned crops (see _Crop)."""
        if shape[:2] not in self._grids:
            height, width = shape[:2]
            xs = np.arange(math.ceil(width / NODE_PX) + 1) * NODE_PX + (NODE_PX - 1.0) / 2.0
            ys = np.arange(math.ceil(height / NODE_PX) + 1) * NODE_PX + (NODE_PX - 1.0) / 2.0
            nodes = np.empty((len(ys), len(xs), 2))
            nodes[..., 0], nodes[..., 1] = xs, ys[:, None]
            plane = self.to_plane(nodes.reshape(-1, 2)).reshape(nodes.shape)
            self._grids[shape[:2]] = plane.astype(np.float32)
        return self._grids[shape[:2]]

    def _work_per_plane(self, shrink: int) -> tuple[float, float]:
        """Working px per plane unit (the plane is x/z, y/z, or px), along x and y."""
        if self.camera is None:
            return 1.0 / shrink, 1.0 / shrink
        return self.camera.fx / shrink, self.camera.fy / shrink

    def to_plane(self, px: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) to the plane."""
        return px if self.camera is None else self.camera.undistort_to_normalized(px, 10)

    def to_pixels(self, pts: np.ndarray) -> np.ndarray:
        """Plane points (N, 2) to pixels."""
        return pts if self.camera is None else self.camera.distort_normalized(pts)

    def refine(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        cells: np.ndarray,
        start_sigma_px: float | None = None,
        blur_px: float = START_BLUR_PX,
    ) -> FitOutcome:
        """Fits one marker whose pattern is ``cells`` ((n, n), 1 white, border included) and whose
        corners are near ``corners_px`` (4, 2) px, starting from a blur σ of ``blur_px`` px (the
        last marker's estimate). A fit whose blur outgrows its crop is done again on a wider one.

        ``start_sigma_px``, the standard error of the starting corners (the edge fit's), turns
        their disagreement into a test of the model: a fit that moves a corner by more than
        AGREE_SIGMAS of them (and AGREE_PX) has met an image the model does not describe (a
        sharpened or compressed photo, a quiet zone of another white) and is not used.

        The outcome's fit is None where it is not to be trusted (the caller keeps its corners).
        Its blur is the one fitted, where the fit converged with its corners within MAX_MOVE_CELLS
        (used or not); otherwise the one the last try started from.
        """
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        cells = np.asarray(cells)
        n = cells.shape[0]
        converged, blur_px = self._converge_on_a_wide_enough_crop(gray, start, cells, blur_px)
        if converged is None:
            return FitOutcome(None, blur_px)
        try:
            with np.errstate(all="ignore"):
                corners = self.to_pixels(converged.plane_corners)
                move = float(np.abs(corners - start).max())
                most_px = max(1.0, MAX_MOVE_CELLS * float(_sides(start).min()) / n)
                if not np.isfinite(corners).all() or move > most_px:
                    return FitOutcome(None, blur_px)
                blur_px = converged.blur_px
                fit = Fit(corners, _corner_covariance(converged, n), converged.steps)
        except (np.linalg.LinAlgError, cv2.error):
            return FitOutcome(None, blur_px)
        if start_sigma_px is not None and move > AGREE_PX + AGREE_SIGMAS * start_sigma_px:
            return FitOutcome(None, blur_px)
        return FitOutcome(fit, blur_px)

    def _converge_on_a_wide_enough_crop(
        self, gray: np.ndarray, start: np.ndarray, cells: np.ndarray, blur_px: float
    ) -> tuple[_Converged | None, float]:
        """The fit's steps from the corners ``start`` (4, 2) px and the blur ``blur_px``, done again
        from a wider blur on a wider crop while the blur outgrows the crop; and the blur the last
        try started from. None where a try gives up or meets degenerate corners."""
        while True:
            try:
                with np.errstate(all="ignore"):
                    converged = self._converge(gray, start, cells, blur_px)
            except (np.linalg.LinAlgError, cv2.error):  # degenerate corners: no homography through them
                return None, blur_px
            if converged is None:
                return None, blur_px
            reach_px = converged.reach_px
            if not (converged.blur_px >= reach_px and reach_px < MAX_SIGMA_PX):
                return converged, blur_px
            blur_px = min(2.0 * reach_px, MAX_SIGMA_PX)  # blurrier than the crop holds

    def prepare(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        cells: np.ndarray,
        drawn: bool = True,
        blur_px: float = START_BLUR_PX,
    ) -> tuple[_Crop, int, np.ndarray] | None:
        """The crop round a marker, template px per cell, and the homography of ``corners_px``
        (cells → plane); None when the marker is too small or off the image. ``drawn``: the model
        is to be drawn on the crop, which then reaches as far as a blur of ``blur_px`` and
        SIGMA_HEADROOM_PX does; otherwise it holds the fitted ring."""
        n = cells.shape[0]
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        sides = _sides(start)
        side_px = float(sides.min())
        if not np.isfinite(start).all() or side_px < 2.0 * n:
            return None
        grid_to_plane = _homography(self.to_plane(start), n)
        m = MARGIN_CELLS
        ring = self.to_pixels(
            _apply(grid_to_plane, np.array([[-m, -m], [n + m, -m], [n + m, n + m], [-m, n + m]]))
        )
        if not np.isfinite(ring).all():
            return None
        cell_px = float(sides.max()) / n
        shrink = max(1, int(cell_px // (MAX_CELL_PX / 2.0))) if cell_px > MAX_CELL_PX else 1
        reach = min(blur_px + SIGMA_HEADROOM_PX, MAX_SIGMA_PX)
        pad = (min(math.ceil(3.0 * reach / shrink) + 2, PAD_PX) if drawn else 2) * shrink
        box = _crop_box(ring, pad, shrink, gray.shape)
        if box is None:
            return None
        crop = _Crop(self, gray, box, shrink, reach, drawn)
        crop.ring_px = ring
        per_cell = min(max(round(crop.subpixels * side_px / (n * shrink)), 2), 48)
        return crop, per_cell, grid_to_plane

    def _converge(
        self, gray: np.ndarray, start: np.ndarray, cells: np.ndarray, blur_px: float
    ) -> _Converged | None:
        """Gauss-Newton steps from the corners ``start`` (4, 2) px and the blur ``blur_px`` until
        they converge (or ITERATIONS); None where the fit gives up."""
        n = cells.shape[0]
        prepared = self.prepare(gray, start, cells, blur_px=blur_px)
        if prepared is None:
            return None
        crop, per_cell, grid_to_plane = prepared
        work_per_plane = self._work_per_plane(crop.shrink)
        square = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
        entries = grid_to_plane.ravel()[:8].copy()
        plane_corners = _apply(grid_to_plane, square)
        # Where the background blurs into the fitted pixels, the first step draws it as a channel
        # of its own and fits its level; later steps draw it at that level (half the work).
        drawn = template(cells, per_cell, _draws_background(start, n, crop.shrink, blur_px))
        pixels: _Pixels | None = None
        weight = np.ones(0)
        for iteration in range(ITERATIONS):
            prediction = _predict(drawn, per_cell, crop, entries, blur_px)
            if pixels is None:
                pixels = _select_pixels(crop, prediction, n)
                if pixels is None:
                    return None
                weight = np.ones(len(pixels.index))
            step = _gauss_newton_step(prediction, pixels, weight, entries, blur_px, work_per_plane, crop, n)
            if step is None:
                return None
            entries, blur_px, weight = step.entries, step.blur_px, step.weight
            if prediction.two:  # from now on one channel, the background at the level just fitted
                share = np.float32(step.levels[6] / step.levels[3])  # in white's units
                drawn = np.ascontiguousarray(drawn[..., 0] + share * drawn[..., 1])
            before, plane_corners = plane_corners, _apply(np.append(entries, 1.0).reshape(3, 3), square)
            moved = np.abs(plane_corners - before)
            moved_px = (moved * work_per_plane).max() * crop.shrink
            if iteration >= 1 and moved_px < STOP_PX and abs(step.blur_step_px) < STOP_SIGMA_PX:
                break
        return _Converged(
            np.append(entries, 1.0).reshape(3, 3),
            plane_corners,
            blur_px,
            crop.reach,
            step.normal,
            work_per_plane,
            crop.shrink,
            iteration + 1,
        )
