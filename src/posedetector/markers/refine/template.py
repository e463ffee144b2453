"""Marker corners by fitting the decoded marker's blurred template to its pixels, from OpenCV's corners.

The model is the model fit's (:mod:`posedetector.markers.refine.model`): the pattern through a
homography, a Gaussian blur, black and white each a plane across the marker, and the background
beyond a one-cell quiet zone. Here it is drawn once per marker instead of once per step: on the
marker's own cell grid, turned so that the blur seen from there (its shape at the marker's
centre) is an axis-aligned Gaussian. Each Gauss-Newton step looks the template (its value,
gradient and change with the blur) up at every fitted pixel's position on it and solves for the
change of the homography, the blur and the levels from the pixels themselves, unresampled
(inverse compositional: the step moves the pixels' positions on the template).

Its one approximation is the blur's shape taken at the marker's centre rather than per pixel:
exact for a marker facing the camera, off by up to a few hundredths of a pixel under steep tilts
near the camera. It gives up (a corner moved too far, no convergence, a picture the model does
not describe, a marker whose template would be finer than MAX_PER_CELL) and the caller then falls
back to the edge fit and the model fit.

Coordinates: *cells* on the marker's grid (its outer corners at (0, 0) and (n, n)); the *plane*,
undistorted (normalized with a camera, else px); *working px*, the crop's (maybe shrunk) pixels;
*samples*, the template's pixels; and *s*, the step's coordinates, ±1 across the fitted ring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers.refine.common import START_BLUR_PX, Fit, FitOutcome, median_rows
from posedetector.markers.refine.model import (
    MARGIN_CELLS,
    MAX_SIGMA_PX,
    MIN_SIGMA_PX,
    SIGMA_HEADROOM_PX,
    ModelRefiner,
    template,
)

MAX_ITERATIONS = 6
STOP_PX = 0.05
STOP_SIGMAS = 3.0
"""Converged: the last step moved no corner more than STOP_SIGMAS of the corners' standard error
(and never more than STOP_PX), nor, whatever the error, more than STOP_FLOOR_PX: the look-up's
fixed-point positions (1/32 of a template sample) leave steps of about that size."""
STOP_FLOOR_PX = 0.003
SAMPLES_PER_PX = 1.5
BLUR_SAMPLES = 1.3
"""Template samples per image px along the marker's least foreshortened direction: SAMPLES_PER_PX,
and enough for the blur (with the pixel's area) to span BLUR_SAMPLES of them, so that the
look-up's linear interpolation of a blurred edge stays accurate."""
MAX_PER_CELL = 16
"""Finer templates cost more than the model fit: such markers are left to it."""
FLAT_SAMPLE = 4
"""One in this many pixels where the template is flat is fitted, for the grey levels."""
BUSY = 0.004
"""Flat: the template changes by less than this (of the contrast) per template sample."""
MAX_MOVE_PX = 2.5
"""A fit that moves a corner further from OpenCV's has met something else (an occluder, clutter)."""
REDRAW_SIGMA_PX = 0.2
"""A fit whose blur ends this far from the one its template was drawn with is done again, up to
MAX_REDRAWS times."""
MAX_REDRAWS = 3
MAX_PIXELS = 6000
"""Most pixels fitted (large markers: evenly thinned)."""
BEYOND_SHARE = 0.01
"""The background's level is fitted where it can blur this share into the fitted ring."""
MISMATCH = 0.03
"""A fit whose median residual on the marker's edges is over this share of its contrast has met a
picture the model does not describe (a sharpened or compressed photo): not used."""


def _warp(p: np.ndarray) -> np.ndarray:
    """The homography (3, 3) of a step's 8 parameters, the identity at p = 0."""
    return np.array([[1.0 + p[0], p[1], p[2]], [p[3], 1.0 + p[4], p[5]], [p[6], p[7], 1.0]])


@dataclass(frozen=True)
class _BlurShape:
    """How the blur looks from the cell grid at the marker's centre.

    The template's axes are the grid's turned so that they are the axes of the ellipse a round
    blur becomes on the grid: a blur of variance v working px² becomes one of ``stretch[i]`` v
    cells² along axis i.
    """

    cos: float
    sin: float
    """Of the angle from the grid's axes to the template's."""
    stretch: tuple[float, float]
    """Cells² per working px² along the template's two axes."""
    work_per_plane: np.ndarray
    """(2, 2) rows: the lens's local map, working px per plane unit along the plane's x and y."""

    @property
    def finest(self) -> float:
        """Cells² per working px² along the least foreshortened axis."""
        return min(self.stretch)

    @property
    def coarsest(self) -> float:
        """Cells² per working px² along the most foreshortened axis."""
        return max(self.stretch)


def _blur_shape(refiner: ModelRefiner, grid_to_plane: np.ndarray, n: int, shrink: int) -> _BlurShape:
    """The blur's shape at the centre of a marker of ``n`` cells whose homography is ``grid_to_plane``
    (cells → plane), on a crop shrunk ``shrink`` times; ``refiner`` maps the plane to px.
    Raises LinAlgError where the homography is degenerate there."""
    centre = n / 2.0
    # Finite differences: a hundredth of a cell on the grid, a small step on the plane.
    plane_step = 1e-6 if refiner.camera is not None else 1e-3
    probes = np.array([[[centre, centre], [centre + 0.01, centre], [centre, centre + 0.01]]])
    on_plane = cv2.perspectiveTransform(probes, grid_to_plane)[0]
    stepped = np.concatenate([on_plane, on_plane[:1] + [plane_step, 0.0], on_plane[:1] + [0.0, plane_step]])
    work = refiner.to_pixels(stepped) / shrink
    work_per_cell = (work[1:3] - work[0]).T / 0.01  # columns along u and v
    work_per_plane = np.stack([work[3] - work[0], work[4] - work[0]]) / plane_step
    cell_per_work = np.linalg.inv(work_per_cell)
    metric = cell_per_work @ cell_per_work.T  # cells² per working px², on the grid's axes
    angle = 0.5 * math.atan2(2.0 * metric[0, 1], metric[0, 0] - metric[1, 1])
    cos, sin = math.cos(angle), math.sin(angle)
    along_first = cos * cos * metric[0, 0] + 2.0 * cos * sin * metric[0, 1] + sin * sin * metric[1, 1]
    along_second = metric[0, 0] + metric[1, 1] - along_first
    return _BlurShape(cos, sin, (along_first, along_second), work_per_plane)


@dataclass(frozen=True)
class _TemplateGrid:
    """Where the template's samples lie on the cell grid, and the step's coordinates s."""

    per_cell: int
    """Template samples per cell."""
    fit_half: int
    """Samples from the template's centre to the side of the square holding the fitted ring: s = ±1."""
    half: int
    """Samples from the template's centre to its side: the fitted ring and what blurs into it."""
    sample_to_grid: np.ndarray
    """(3, 3): template sample (column, row) → cells."""
    blur_var: float
    """The blur the template is drawn with, and each pixel's area: working px²."""

    @property
    def size(self) -> int:
        """The template's side, samples."""
        return 2 * self.half + 1

    @property
    def s_to_sample(self) -> np.ndarray:
        """(3, 3): the step's coordinates s → template sample."""
        return np.array([[self.fit_half, 0.0, self.half], [0.0, self.fit_half, self.half], [0.0, 0.0, 1.0]])


def _template_grid(shape: _BlurShape, n: int, shrink: int, blur_px: float) -> _TemplateGrid | None:
    """The grid of the template of a marker of ``n`` cells for a blur of ``blur_px`` image px on a
    crop shrunk ``shrink`` times; None where it would need more than MAX_PER_CELL samples per cell."""
    centre = n / 2.0
    blur_var = (blur_px / shrink) ** 2 + 1.0 / 12.0  # working px²: the blur and the pixel's area
    per_px = max(SAMPLES_PER_PX, BLUR_SAMPLES / math.sqrt(blur_var))
    per_cell = max(math.ceil(per_px / math.sqrt(shape.finest)), 4)
    if per_cell > MAX_PER_CELL:
        return None
    cells_per_sample = 1.0 / per_cell
    # Beyond the reach of a slightly wider blur than this one the background is flat, as the
    # look-up's repeated border is.
    wider_var = (min(blur_px + SIGMA_HEADROOM_PX, MAX_SIGMA_PX) / shrink) ** 2 + 1.0 / 12.0
    reach_cells = 3.0 * math.sqrt(shape.coarsest * wider_var)
    fit_half = math.ceil((centre + MARGIN_CELLS) * (abs(shape.cos) + abs(shape.sin)) / cells_per_sample)
    half = fit_half + math.ceil(reach_cells / cells_per_sample) + 1
    r00, r01 = shape.cos * cells_per_sample, -shape.sin * cells_per_sample
    r10, r11 = shape.sin * cells_per_sample, shape.cos * cells_per_sample
    sample_to_grid = np.array(
        [[r00, r01, centre - (r00 + r01) * half], [r10, r11, centre - (r10 + r11) * half], [0.0, 0.0, 1.0]]
    )
    return _TemplateGrid(per_cell, fit_half, half, sample_to_grid, blur_var)


@dataclass(frozen=True)
class _Template:
    """The look-up table of a marker's blurred template."""

    table: np.ndarray
    """(size, size, 4 or 7) float32: the pattern (white all round), its gradient along the
    samples' x and y per unit of s, its change with the blur (σ ∂/∂σ per px of σ); where
    ``beyond``, the background's share and its gradient."""
    beyond: bool
    """The background beyond the quiet zone can blur into the fitted ring: its level is fitted."""


def _draw_template(
    cells: np.ndarray, grid: _TemplateGrid, shape: _BlurShape, shrink: int, blur_px: float
) -> _Template:
    """The template of the pattern ``cells`` ((n, n), 1 white) on ``grid``, blurred by ``blur_px``
    image px (and the pixels' area) as seen from the grid at the marker's centre."""
    per_cell = grid.per_cell
    to_pattern = np.array(
        [[per_cell, 0.0, 2 * per_cell - 0.5], [0.0, per_cell, 2 * per_cell - 0.5], [0.0, 0.0, 1.0]]
    )
    pattern = template(cells, per_cell, beyond=True)  # the model fit's, two channels
    both = cv2.warpAffine(
        pattern,
        (to_pattern @ grid.sample_to_grid)[:2],
        (grid.size, grid.size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0.0, 1.0),
    )
    # Less the template's own sampling (a box of one sample).
    first, second = shape.stretch
    sigma_x = math.sqrt(max(grid.blur_var * first * per_cell**2 - 1.0 / 12.0, 1e-4))
    sigma_y = math.sqrt(max(grid.blur_var * second * per_cell**2 - 1.0 / 12.0, 1e-4))
    both = cv2.GaussianBlur(both, (0, 0), sigmaX=sigma_x, sigmaY=sigma_y)
    white = cv2.add(both[..., 0], both[..., 1])  # the pattern, white all round
    per_s = 0.125 * grid.fit_half  # 3x3 Sobel: 8 times the gradient per sample; fit_half samples per s
    to_sigma = 0.25 * per_cell**2 * blur_px / shrink**2
    channels = [
        white,
        cv2.Sobel(white, cv2.CV_32F, 1, 0, ksize=3, scale=per_s),
        cv2.Sobel(white, cv2.CV_32F, 0, 1, ksize=3, scale=per_s),
        cv2.add(
            cv2.Sobel(white, cv2.CV_32F, 2, 0, ksize=3, scale=to_sigma * first),
            cv2.Sobel(white, cv2.CV_32F, 0, 2, ksize=3, scale=to_sigma * second),
        ),
    ]
    gap_px = MARGIN_CELLS / math.sqrt(shape.coarsest)  # from the fitted ring to the background
    beyond = 0.5 * math.erfc(gap_px / math.sqrt(2.0 * grid.blur_var)) > BEYOND_SHARE
    if beyond:
        background = np.ascontiguousarray(both[..., 1])
        channels += [
            background,
            cv2.Sobel(background, cv2.CV_32F, 1, 0, ksize=3, scale=per_s),
            cv2.Sobel(background, cv2.CV_32F, 0, 1, ksize=3, scale=per_s),
        ]
    return _Template(cv2.merge(channels), beyond)


@dataclass(frozen=True)
class _Pixels:
    """The fitted pixels."""

    plane: np.ndarray
    """(N, 1, 2): their centres on the plane."""
    observed: np.ndarray
    """(N,) float32: their grey levels."""
    on_edge: np.ndarray
    """(N,) bool: where the template is not flat (the marker's edges)."""


def _select_pixels(
    crop_image: np.ndarray,
    crop_plane: np.ndarray,
    ring_work: np.ndarray,
    drawn: _Template,
    grid: _TemplateGrid,
    s_of_plane: np.ndarray,
    n: int,
) -> _Pixels | None:
    """The pixels inside the fitted ring (``ring_work`` (4, 2), working px) of the crop
    (``crop_image`` and its pixels' plane coordinates ``crop_plane`` (H, W, 2)) that are on an
    edge of the template (placed by ``s_of_plane``, plane → s), one in FLAT_SAMPLE of the others,
    and at most MAX_PIXELS in all; None where fewer than 8 per cell of the marker's side."""
    mask = np.zeros(crop_image.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(ring_work * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    inside = np.flatnonzero(mask)
    plane = crop_plane.reshape(-1, 2)[inside][:, None, :]
    look = cv2.remap(
        drawn.table, cv2.perspectiveTransform(plane, grid.s_to_sample @ s_of_plane), None, cv2.INTER_LINEAR
    )
    on_edge = np.abs(look[:, 0, 1]) + np.abs(look[:, 0, 2]) > BUSY * grid.fit_half
    keep = np.flatnonzero(on_edge | (inside % FLAT_SAMPLE == 0))
    if len(keep) > MAX_PIXELS:
        keep = keep[:: math.ceil(len(keep) / MAX_PIXELS)]
    if len(keep) < 8 * n:
        return None
    return _Pixels(plane[keep], crop_image.ravel()[inside[keep]].astype(np.float32), on_edge[keep])


def _corner_moves(corners_s: np.ndarray) -> np.ndarray:
    """(8, 8): how the corners (x0, y0, ..., x3, y3 in s; ``corners_s`` (4, 2)) move with a step's
    8 parameters at p = 0, ∂W/∂p."""
    u, v = corners_s[:, 0], corners_s[:, 1]
    ones, zeros = np.ones(4), np.zeros(4)
    return np.stack(
        [
            np.stack([u, v, ones, zeros, zeros, zeros, -u * u, -u * v], axis=1),
            np.stack([zeros, zeros, zeros, u, v, ones, -u * v, -v * v], axis=1),
        ],
        axis=1,
    ).reshape(8, 8)


@dataclass(frozen=True)
class _State:
    """What the fit has found so far."""

    s_of_plane: np.ndarray
    """(3, 3): plane → s, where the pixels sit on the template."""
    levels: np.ndarray | None = None
    """(6,) float32: the background's plane and the contrast's, each (along s1, along s2, at s = 0);
    None before the first step."""
    weight: np.ndarray | None = None
    """(N,) float32 robust weight of each pixel; None (all 1) before the first step."""
    blur_change_px: float = 0.0
    """The blur's change from the one the template was drawn with, px."""
    share: float = 0.0
    """The background's level beyond the quiet zone, in the contrast's units from white."""


@dataclass(frozen=True)
class _Step:
    """One Gauss-Newton step's normal equations and solution."""

    scaled: np.ndarray
    """(16, 16): the normal equations scaled to unit diagonal."""
    norm: np.ndarray
    """(16,): the scale of each parameter."""
    noise: float
    """The pixels' robust standard deviation, grey levels."""
    solution: np.ndarray
    """(16,): the levels' 6, the step's 8 warp parameters, the blur's change, the background's."""
    residual: np.ndarray
    """(N,) float32: observed less predicted, at the step's solution."""


def _initial_levels(level_rows: np.ndarray, observed: np.ndarray) -> np.ndarray | None:
    """The levels (6,) float32 that fit ``observed`` best with nothing else changing, from their
    rows (6, N); None where there is no contrast or it is inverted."""
    ok, levels = cv2.solve(
        (level_rows @ level_rows.T).astype(np.float64),
        (level_rows @ observed).astype(np.float64).reshape(-1, 1),
        flags=cv2.DECOMP_CHOLESKY,
    )
    if not ok or levels[5, 0] <= 0:
        return None
    return levels.ravel().astype(np.float32)


@dataclass(frozen=True)
class _LookUp:
    """The template at the fitted pixels, at the blur and background fitted so far."""

    at: np.ndarray
    """(N, 1, 2): where the pixels sit on the template, samples."""
    value: np.ndarray
    grad_s1: np.ndarray
    grad_s2: np.ndarray
    """(N,) float32: its value and gradient (per unit of s)."""
    d_blur: np.ndarray
    """(N,) float32: its change with the blur, σ ∂/∂σ per px of σ."""
    background: np.ndarray | None
    """(N,) float32: the background's share in it, where that is fitted."""


def _look_up(drawn: _Template, grid: _TemplateGrid, pixels: _Pixels, state: _State) -> _LookUp:
    """The template at the pixels where ``state`` puts them on it, corrected to first order for
    the blur's and the background's changes fitted so far."""
    at = cv2.perspectiveTransform(pixels.plane, grid.s_to_sample @ state.s_of_plane)
    table = cv2.remap(drawn.table, at, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0].T
    if state.blur_change_px or state.share:
        mix = np.eye(3, drawn.table.shape[2], dtype=np.float32)
        mix[0, 3] = state.blur_change_px
        if drawn.beyond:
            mix[0, 4] = mix[1, 5] = mix[2, 6] = state.share
        value, grad_s1, grad_s2 = mix @ table
    else:
        value, grad_s1, grad_s2 = table[0], table[1], table[2]
    return _LookUp(at, value, grad_s1, grad_s2, table[3], table[4] if drawn.beyond else None)


def _level_rows(look: _LookUp, grid: _TemplateGrid) -> np.ndarray:
    """(16, N) float32 rows of the fit's linear system, one per parameter, with the grey levels'
    six filled in: the background's plane in s (s1, s2, 1), then the contrast's (the same times
    the template's value). The rest (the step's 8, σ, the background beyond the quiet zone) are
    for ``_fill_motion_rows``."""
    rows = np.empty((16, len(look.value)), np.float32)
    basis = rows[0:3]  # (s1, s2, 1) of each pixel
    basis[2] = 1.0
    np.subtract(look.at[:, 0].T, grid.half, out=basis[0:2])
    basis[0:2] *= np.float32(1.0 / grid.fit_half)
    np.multiply(basis, look.value, out=rows[3:6])
    return rows


def _fill_motion_rows(rows: np.ndarray, look: _LookUp, levels: np.ndarray) -> None:
    """Fills ``rows`` 6-15 for the ``levels`` (6,): how each pixel's prediction changes with the
    step's 8 warp parameters (the template's gradient times the contrast and the warp's
    derivative at s), with σ, and with the background's level (0 where it is not fitted)."""
    basis = rows[0:3]
    contrast = levels[3:6] @ basis
    along_s1, along_s2 = contrast * look.grad_s1, contrast * look.grad_s2
    np.multiply(basis, along_s1, out=rows[6:9])
    np.multiply(basis, along_s2, out=rows[9:12])
    back = along_s1 * basis[0]
    back += along_s2 * basis[1]
    np.multiply(basis[0:2], -back, out=rows[12:14])
    np.multiply(contrast, look.d_blur, out=rows[14])
    if look.background is not None:
        np.multiply(contrast, look.background, out=rows[15])
    else:
        rows[15] = 0.0


def _robust_weights(residual: np.ndarray, weight: np.ndarray | None) -> tuple[float, np.ndarray]:
    """The noise (robust σ of the ``residual`` (N,) of the pixels in use under ``weight``, None:
    all) and the pixels' new weights: Huber at 2 robust σ, far outliers (an occluder, a
    reflection) dropped."""
    used = np.abs(residual if weight is None else residual[weight > 0])
    noise = 1.4826 * float(median_rows(used)) + 1e-6
    z = np.abs(residual)
    z *= np.float32(0.5 / noise)
    new_weight = np.minimum(np.float32(1.0), np.reciprocal(z))
    new_weight[z >= 2.5] = 0.0
    return noise, new_weight


def _gauss_newton_step(
    drawn: _Template, grid: _TemplateGrid, pixels: _Pixels, state: _State
) -> tuple[_State, _Step] | None:
    """One step of the fit from ``state``: the state after it and the step; None where the
    normal equations cannot be solved or the first step finds no contrast."""
    look = _look_up(drawn, grid, pixels, state)
    rows = _level_rows(look, grid)
    observed = pixels.observed
    levels = state.levels if state.levels is not None else _initial_levels(rows[:6], observed)
    if levels is None:
        return None
    _fill_motion_rows(rows, look, levels)
    weighted = rows if state.weight is None else rows * state.weight
    normal = (weighted @ rows.T).astype(np.float64)
    norm = np.sqrt(np.diag(normal)) + 1e-12
    scaled = normal / np.outer(norm, norm)
    scaled[15, 15] += 1e-9  # the background's row is empty where it is not fitted
    ok, solution = cv2.solve(scaled, ((weighted @ observed) / norm).reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        return None
    solution = solution.ravel() / norm
    solution32 = solution.astype(np.float32)
    residual = observed - solution32 @ rows
    noise, weight = _robust_weights(residual, state.weight)
    after = _State(
        # The pixels showed the template at W(s): from now on they sit at s = W H_s⁻¹ (plane).
        s_of_plane=_warp(solution[6:14]) @ state.s_of_plane,
        levels=solution32[:6],
        weight=weight,
        blur_change_px=state.blur_change_px + float(solution[14]),
        share=state.share + float(solution[15]) if drawn.beyond else state.share,
    )
    return after, _Step(scaled, norm, noise, solution, residual)


@dataclass(frozen=True)
class _Converged:
    """Where the steps stopped."""

    state: _State
    step: _Step
    """The last step."""
    warp_cov: np.ndarray
    """(8, 8): the last step's warp parameters' covariance."""
    steps: int


def _converge(
    drawn: _Template,
    grid: _TemplateGrid,
    pixels: _Pixels,
    state: _State,
    corner_moves: np.ndarray,
    px_per_s: float,
) -> _Converged | None:
    """Gauss-Newton steps from ``state`` until, after the second, one moves no corner (by
    ``corner_moves`` (8, 8), in s; ``px_per_s`` px per unit of s at most) more than STOP_SIGMAS of
    the corners' standard error and STOP_PX (or STOP_FLOOR_PX); None where a step fails or after
    MAX_ITERATIONS."""
    for steps in range(1, MAX_ITERATIONS + 1):
        stepped = _gauss_newton_step(drawn, grid, pixels, state)
        if stepped is None:
            return None
        state, step = stepped
        moved_px = float(np.abs(corner_moves @ step.solution[6:14]).max()) * px_per_s
        if not math.isfinite(moved_px):
            return None
        if steps >= 2 and moved_px < STOP_PX:
            warp_cov = _warp_covariance(step)
            corner_sd = (
                math.sqrt(float(((corner_moves @ warp_cov) * corner_moves).sum(axis=1).max())) * px_per_s
            )
            if moved_px < max(STOP_SIGMAS * corner_sd, STOP_FLOOR_PX):
                return _Converged(state, step, warp_cov, steps)
    return None


def _warp_covariance(step: _Step) -> np.ndarray:
    """(8, 8): the covariance of the step's 8 warp parameters, from its normal equations."""
    cov = cv2.invert(step.scaled, flags=cv2.DECOMP_CHOLESKY)[1][6:14, 6:14]
    cov *= step.noise**2 / np.outer(step.norm[6:14], step.norm[6:14])
    return cov


def _corner_covariance(
    corner_moves: np.ndarray,
    corners_s: np.ndarray,
    plane_of_s: np.ndarray,
    plane_corners: np.ndarray,
    work_per_plane: np.ndarray,
    shrink: int,
    warp_cov: np.ndarray,
) -> np.ndarray:
    """(8, 8) px²: the corners' covariance from the warp parameters' ``warp_cov``. Corner k is
    H_s(W⁻¹(s_k)) (``plane_of_s``: H_s, s → plane; ``plane_corners`` (4, 2) its images of
    ``corners_s``), so it moves by -(∂px/∂plane)(∂plane/∂s)(∂W/∂p) δp."""
    d_warp = corner_moves.reshape(4, 2, 8)
    u, v = corners_s[:, 0], corners_s[:, 1]
    den = plane_of_s[2, 0] * u + plane_of_s[2, 1] * v + plane_of_s[2, 2]
    dplane_ds = (
        plane_of_s[:2, :2][None] - plane_corners[:, :, None] * plane_of_s[2, :2][None, None, :]
    ) / den[:, None, None]
    px_per_p = -((work_per_plane.T * shrink)[None] @ dplane_ds @ d_warp).reshape(8, 8)
    return px_per_p @ warp_cov @ px_per_p.T


@dataclass(frozen=True)
class _Pass:
    """One fit with one template."""

    fit: Fit
    blur_px: float
    """The blur found, px."""
    blur_change_px: float
    """Its change from the blur the template was drawn with, px."""


class TemplateRefiner:
    """Fits decoded markers to their pixels from rough corners; see the module's docstring.

    ``nodes`` is the model fit whose crops (and undistorted pixel grid) it shares. A refiner holds
    nothing from one marker to the next but the camera's undistorted grid (see ``ModelRefiner``).
    """

    def __init__(self, camera: CameraModel | None, nodes: ModelRefiner | None = None) -> None:
        self.camera = camera
        self.nodes = nodes if nodes is not None else ModelRefiner(camera)

    def refine(
        self, gray: np.ndarray, corners_px: np.ndarray, cells: np.ndarray, blur_px: float = START_BLUR_PX
    ) -> FitOutcome:
        """Fits one marker whose pattern is ``cells`` ((n, n), 1 white, border included) and whose
        corners are roughly ``corners_px`` (4, 2) px (OpenCV's, moved to the border's outer
        edges), starting from a blur σ of ``blur_px`` px (the last marker's estimate).

        The template is drawn again at the blur found while that moves by more than
        REDRAW_SIGMA_PX (at most MAX_REDRAWS times). The outcome's fit is None where the fit is
        not to be trusted; its blur is that of the last template fit that was.
        """
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        cells = np.asarray(cells)
        redraws = 0
        while True:
            try:
                with np.errstate(all="ignore"):
                    fitted = self._fit(gray, start, cells, blur_px)
            except (np.linalg.LinAlgError, cv2.error):  # degenerate corners
                fitted = None
            if fitted is None:
                return FitOutcome(None, blur_px)
            blur_px = fitted.blur_px
            if abs(fitted.blur_change_px) <= REDRAW_SIGMA_PX or redraws == MAX_REDRAWS:
                return FitOutcome(fitted.fit, blur_px)
            redraws += 1

    def _fit(self, gray: np.ndarray, start: np.ndarray, cells: np.ndarray, blur_px: float) -> _Pass | None:
        """One fit of the marker from corners ``start`` (4, 2) px with the template drawn at
        ``blur_px``; None where it gives up."""
        n = cells.shape[0]
        prepared = self.nodes.prepare(gray, start, cells, drawn=False)
        if prepared is None:
            return None
        crop, _, grid_to_plane = prepared
        shrink = crop.shrink
        shape = _blur_shape(self.nodes, grid_to_plane, n, shrink)
        grid = _template_grid(shape, n, shrink, blur_px)
        if grid is None:
            return None  # a template that fine costs more than the model fit: let it do this one
        drawn = _draw_template(cells, grid, shape, shrink, blur_px)
        s_of_grid = grid.sample_to_grid @ grid.s_to_sample  # the step's coordinates s → cells
        state = _State(np.linalg.inv(grid_to_plane @ s_of_grid))
        ring_work = (crop.ring_px - crop.origin) / shrink
        pixels = _select_pixels(crop.image, crop.plane, ring_work, drawn, grid, state.s_of_plane, n)
        if pixels is None:
            return None
        square = np.array([[[0.0, 0.0]], [[n, 0.0]], [[n, n]], [[0.0, n]]])
        corners_s = cv2.perspectiveTransform(square, np.linalg.inv(s_of_grid))[:, 0]
        corner_moves = _corner_moves(corners_s)
        # Image px per unit of s, at most.
        px_per_s = grid.fit_half * (1.0 / grid.per_cell) / math.sqrt(shape.finest) * shrink
        converged = _converge(drawn, grid, pixels, state, corner_moves, px_per_s)
        if converged is None:
            return None
        state, step = converged.state, converged.step
        assert state.levels is not None
        plane_of_s = cv2.invert(state.s_of_plane)[1]
        plane_corners = cv2.perspectiveTransform(corners_s[:, None, :], plane_of_s)[:, 0]
        corners = self.nodes.to_pixels(plane_corners)
        if not np.isfinite(corners).all() or np.abs(corners - start).max() > MAX_MOVE_PX:
            return None
        # The model describes the picture: on the marker's edges its residual is about the noise.
        contrast = float(state.levels[5])
        if float(median_rows(np.abs(step.residual[pixels.on_edge]))) > MISMATCH * contrast:
            return None
        cov = _corner_covariance(
            corner_moves,
            corners_s,
            plane_of_s,
            plane_corners,
            shape.work_per_plane,
            shrink,
            converged.warp_cov,
        )
        blur = min(max(blur_px + state.blur_change_px, MIN_SIGMA_PX), MAX_SIGMA_PX)
        return _Pass(Fit(corners, cov, converged.steps), blur, state.blur_change_px)
