"""Marker corners by fitting the whole decoded marker to its pixels (refinement ``model``).

Once a marker is decoded its pattern is known cell by cell. Its image is then predicted by four
corners (a homography from the marker's cell grid to undistorted image coordinates), the blur of
the lens (a Gaussian of σ px) and the grey levels of black and white (each a plane across the
marker, for uneven light) and, where it blurs into the fitted pixels, of what lies beyond a
one-cell quiet zone. Fitting those to the marker's pixels and half a cell of its quiet zone,
by Gauss-Newton with robust weights, is the maximum-likelihood estimate: on rendered webcam frames
its scatter is 1.0-1.6x the Cramér-Rao bound, against 1.9-3.8x for edge profiles
(:mod:`posedetector.markers.refine.edges`), so it needs a quarter to half the frames for the same precision.

The prediction is drawn by OpenCV, in the image: the pattern, one template pixel per drawn point,
is remapped through the homography (and the lens distortion) onto a crop round the marker at 2x2
points per pixel, blurred there and averaged over each pixel's area. That is exact for a Gaussian
blur whatever the perspective (under a steep tilt the grid's directions are far from
perpendicular in the image, which a product of two one-dimensional blurs gets wrong), and runs at
C speed. A step moves the pattern under the pixels, so the Jacobian is the prediction's gradient
times each pixel's motion; a Gaussian's change with its σ is σ times the Laplacian of the blurred
image. Markers with cells over 12 px are fitted on the image shrunk by an integer factor (their
pixels' areas averaged), so the cost stops growing with the marker's size: such markers are
measured to hundredths of a millimetre either way. After the edge fit it costs 2-5 ms per marker
at 480p on one core, mostly the fixed cost of each step's calls.

The ``model`` refinement first tries the cheaper template fit (:mod:`posedetector.markers.refine.template`,
the same model drawn once per marker) from OpenCV's corners; this fit is for the markers where
that gives up. The edge fit starts it and checks it: where the two disagree beyond the edge fit's
own uncertainty, the image is not what the model describes (a sharpened JPEG, a quiet zone of
another white), and the edge fit's corners are kept.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers.refine.common import NEXT, OPPOSITE

ITERATIONS = 6
"""Most Gauss-Newton steps from the edge-fitted corners (they start within a few hundredths of a
pixel); two or three usually converge."""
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
"""The crop reaches as far as a blur this much wider than the last fit's (and at most PAD_PX):
fewer pixels to draw. A fit whose blur would grow further is drawn again on a wider crop."""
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


class ModelRefiner:
    """Fits decoded markers to their pixels; see the module's docstring."""

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = camera
        self._sigma_px = 0.8
        """Where the next fit's blur starts: the last fit's (a camera's blur changes slowly), so
        fewer steps are spent finding it."""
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

    def to_plane(self, px: np.ndarray) -> np.ndarray:
        return px if self.camera is None else self.camera.undistort_to_normalized(px, 10)

    def to_pixels(self, pts: np.ndarray) -> np.ndarray:
        return pts if self.camera is None else self.camera.distort_normalized(pts)

    def refine(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        cells: np.ndarray,
        start_sigma_px: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Corners (4, 2) px and their covariance (8, 8) px² for one marker whose pattern is
        ``cells`` ((n, n), 1 white, border included) and whose corners are near ``corners_px``;
        None when the fit cannot be trusted (the caller keeps its corners).

        ``start_sigma_px``, the standard error of the starting corners (the edge fit's), turns
        their disagreement into a test of the model: a fit that moves a corner by more than
        AGREE_SIGMAS of them (and AGREE_PX) has met an image the model does not describe (a
        sharpened or compressed photo, a quiet zone of another white) and is not used.
        """
        try:
            with np.errstate(all="ignore"):
                fitted = self._fit(gray, corners_px, np.asarray(cells))
        except (np.linalg.LinAlgError, cv2.error):  # degenerate corners: no homography through them
            return None
        if fitted is not None and start_sigma_px is not None:
            move = float(np.abs(fitted[0] - np.asarray(corners_px, np.float64).reshape(4, 2)).max())
            if move > AGREE_PX + AGREE_SIGMAS * start_sigma_px:
                return None
        return fitted

    def prepare(
        self, gray: np.ndarray, corners_px: np.ndarray, cells: np.ndarray, drawn: bool = True
    ) -> tuple[_Crop, int, np.ndarray] | None:
        """The crop round a marker, template px per cell, and the homography of ``corners_px``; None
        when the marker is too small or off the image. ``drawn``: the model is to be drawn on the
        crop, which then reaches as far as the blur does; otherwise it holds the fitted ring."""
        n = cells.shape[0]
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        sides = _sides(start)
        side_px = float(sides.min())
        if not np.isfinite(start).all() or side_px < 2.0 * n:
            return None
        h = _homography(self.to_plane(start), n)
        m = MARGIN_CELLS
        ring = self.to_pixels(_apply(h, np.array([[-m, -m], [n + m, -m], [n + m, n + m], [-m, n + m]])))
        if not np.isfinite(ring).all():
            return None
        cell_px = float(sides.max()) / n
        shrink = max(1, int(cell_px // (MAX_CELL_PX / 2.0))) if cell_px > MAX_CELL_PX else 1
        height, width = gray.shape
        reach = min(self._sigma_px + SIGMA_HEADROOM_PX, MAX_SIGMA_PX)
        pad = (min(math.ceil(3.0 * reach / shrink) + 2, PAD_PX) if drawn else 2) * shrink
        # Sides on the node grid (see _Crop) where the image allows, else whole working pixels.
        whole = math.lcm(NODE_PX, shrink)  # a width of whole nodes and whole working pixels
        (lo_x, lo_y), (hi_x, hi_y) = ring.min(axis=0), ring.max(axis=0)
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
        crop = _Crop(self, gray, (x0, y0, x1, y1), shrink, reach, drawn)
        crop.ring_px = ring
        per_cell = min(max(round(crop.subpixels * side_px / (n * shrink)), 2), 48)
        return crop, per_cell, h

    def _fit(
        self, gray: np.ndarray, corners_px: np.ndarray, cells: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        n = cells.shape[0]
        prepared = self.prepare(gray, corners_px, cells)
        if prepared is None:
            return None
        crop, per_cell, h = prepared
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        # A working px per plane unit (the plane is x/z, y/z), along x and y.
        fx = (self.camera.fx if self.camera is not None else 1.0) / crop.shrink
        fy = (self.camera.fy if self.camera is not None else 1.0) / crop.shrink
        square = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
        theta = h.ravel()[:8].copy()
        plane_corners = _apply(h, square)
        sigma = self._sigma_px  # px: the blur beyond the pixel's own area
        # What lies beyond the quiet zone (the background) blurs into the fitted pixels where cells
        # are narrow: then the first step draws it as a channel of its own and fits its level, and
        # later steps draw the template with that level in it (one channel is half the work).
        across_px = _across(start).min() / n / crop.shrink  # narrowest cell, working px
        reach = math.sqrt(sigma**2 / crop.shrink**2 + 1.0 / 12.0)  # blur and pixel area, working px
        beyond = 0.5 * math.erfc(MARGIN_CELLS * across_px / (reach * math.sqrt(2.0))) > BEYOND_SHARE
        drawn = template(cells, per_cell, beyond)
        result = None
        sel: np.ndarray | None = None
        for iteration in range(ITERATIONS):
            h = np.append(theta, 1.0).reshape(3, 3)
            invertible, hinv = cv2.invert(h)
            if not invertible:  # OpenCV's LU returns 0 for a singular matrix
                raise np.linalg.LinAlgError("singular homography")
            pred = render(drawn, per_cell, crop, hinv, sigma)
            two = pred.ndim == 3
            channels = 2 if two else 1
            grad_x = cv2.Sobel(pred, cv2.CV_32F, 1, 0, ksize=3, scale=0.125).reshape(-1, channels)
            grad_y = cv2.Sobel(pred, cv2.CV_32F, 0, 1, ksize=3, scale=0.125).reshape(-1, channels)
            if sel is None:
                # The fitted pixels: inside the quiet-zone ring and not flat (those for the levels
                # only, one in FLAT_SAMPLE), chosen once on the first prediction.
                uv = cv2.perspectiveTransform(crop.plane, hinv)
                lo, hi = -MARGIN_CELLS, n + MARGIN_CELLS
                inside = cv2.inRange(uv, (lo, lo), (hi, hi)).ravel() > 0
                busy = inside & (np.abs(grad_x[:, 0]) + np.abs(grad_y[:, 0]) > BUSY * crop.shrink)
                flat = np.flatnonzero(inside & ~busy)[::FLAT_SAMPLE]
                sel = np.sort(np.concatenate([np.flatnonzero(busy), flat]))
                count = len(sel)
                if count < 8 * n:
                    return None
                plane_sel = crop.plane.reshape(-1, 2)[sel].astype(np.float64)
                px, py = plane_sel.T
                obs = crop.image.ravel()[sel].astype(np.float64)
                span = float(max(crop.width, crop.height))
                gx = (sel % crop.width - 0.5 * crop.width) / span
                gy = (sel // crop.width - 0.5 * crop.height) / span
                # Rows, one per parameter (contiguous, for speed): H's 8 entries, σ, then the levels.
                jac = np.empty((15 + channels - 1, count))
                basis = jac[9:]
                basis[0], basis[1], basis[2] = 1.0, gx, gy
                weight = np.ones(count)
                uv1 = np.ones((3, count))  # each fitted pixel's point on the cell grid, (u, v, 1)
            value = pred.reshape(-1, channels)[sel].T.astype(np.float64)
            # Grey levels: black and white each a plane across the marker, the background one level
            # (linear given the rest).
            basis[3] = value[0]
            np.multiply(gx, value[0], out=basis[4])
            np.multiply(gy, value[0], out=basis[5])
            if two:
                basis[6] = value[1]
            lw = basis * weight
            levels = _solve(lw @ basis.T, lw @ obs)
            if levels[3] <= 0:  # no contrast, or inverted: not this marker
                return None
            residual = obs - levels @ basis
            contrast = levels[3] + levels[4] * gx + levels[5] * gy
            other = levels[6] if two else 0.0  # the background's step from black
            # Robust weights: Huber at 2 robust σ; far outliers (an occluder, a reflection) dropped.
            used = np.abs(residual[weight > 0])
            if len(used) < 8 * n:
                return None
            noise = 1.4826 * float(np.partition(used, len(used) // 2)[len(used) // 2]) + 1e-9
            a = np.abs(residual) / (2.0 * noise)
            weight = np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-12)) * (a < 2.5)
            # A pixel shows the grid point (u, v) = H⁻¹ x; a change of H moves that point's image by
            # ∂x/∂H, and the pattern under the pixel by the opposite: -∇pred · ∂x/∂H.
            uv1[:2] = cv2.perspectiveTransform(plane_sel[:, None, :], hinv)[:, 0].T
            # x = H (u, v, 1) / den with den = h3 · (u, v, 1), which is 1 / (hinv3 · (x, y, 1)).
            inv_den = hinv[2, 0] * px + hinv[2, 1] * py + hinv[2, 2]
            # The picture's gradient: each channel's times its level.
            slope_x, slope_y = contrast * grad_x[sel, 0], contrast * grad_y[sel, 0]
            if two:
                slope_x += other * grad_x[sel, 1]
                slope_y += other * grad_y[sel, 1]
            along_x = slope_x * (-fx) * inv_den
            along_y = slope_y * (-fy) * inv_den
            np.multiply(uv1, along_x, out=jac[0:3])
            np.multiply(uv1, along_y, out=jac[3:6])
            back = -(along_x * px + along_y * py)
            np.multiply(uv1[:2], back, out=jac[6:8])
            lap = cv2.Laplacian(pred, cv2.CV_32F, ksize=1).reshape(-1, channels)[sel]
            curvature = contrast * lap[:, 0] + (other * lap[:, 1] if two else 0.0)
            np.multiply(curvature, sigma / crop.shrink**2, out=jac[8])  # ∂/∂σ = σ∇² (image px)
            weighted = jac * weight
            normal = weighted @ jac.T
            # H's entries differ by orders of magnitude: solve with unit diagonal.
            norm = np.sqrt(np.diag(normal)) + 1e-300
            outer = np.outer(norm, norm)
            scaled = normal / outer
            step = _solve(scaled, (weighted @ residual) / norm) / norm
            theta = theta + step[:8]
            sigma = min(max(sigma + float(step[8]), 0.3), crop.reach)
            result = (scaled, outer, noise)
            if two:  # from now on one channel, the background at the level just fitted, in white's units
                share = np.float32(levels[6] / levels[3])
                drawn = np.ascontiguousarray(drawn[..., 0] + share * drawn[..., 1])
                jac = np.ascontiguousarray(jac[:15])
                basis = jac[9:]
            # Converged: no corner moves 3 thousandths of a pixel, the blur a hundredth.
            before, plane_corners = plane_corners, _apply(np.append(theta, 1.0).reshape(3, 3), square)
            moved = np.abs(plane_corners - before)
            if iteration >= 1 and (moved * [fx, fy]).max() * crop.shrink < 3e-3 and abs(step[8]) < 0.01:
                break
        if result is None:
            return None
        if sigma >= crop.reach and crop.reach < MAX_SIGMA_PX:  # blurrier than the crop holds
            self._sigma_px = min(2.0 * crop.reach, MAX_SIGMA_PX)
            return self._fit(gray, corners_px, cells)
        h = np.append(theta, 1.0).reshape(3, 3)
        corners = self.to_pixels(plane_corners)
        side_px = float(_sides(start).min())
        move = float(np.abs(corners - start).max())
        if not np.isfinite(corners).all() or move > max(1.0, MAX_MOVE_CELLS * side_px / n):
            return None
        scaled, outer, noise = result
        self._sigma_px = sigma
        cov_entries = (cv2.invert(scaled, flags=cv2.DECOMP_CHOLESKY)[1] / outer)[:8, :8] * noise**2
        jc = _entry_jacobian(square, plane_corners, h).reshape(8, 8)  # ∂corners/∂entries
        to_px = np.tile([fx, fy], 4) * crop.shrink
        return corners, (jc @ cov_entries @ jc.T) * to_px[:, None] * to_px[None, :]
