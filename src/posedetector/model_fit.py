"""Marker corners by fitting the whole decoded marker to its pixels (refinement ``model``).

Once a marker is decoded its pattern is known cell by cell. Its image is then predicted by four
corners (a homography from the marker's cell grid to undistorted image coordinates), the blur of
the lens (a Gaussian of σ px, the pixel's own area included) and the grey levels of black and
white (each a plane across the marker, for uneven light). Fitting those to every pixel of the
marker and half a cell of its quiet zone, by Gauss-Newton with robust weights, is the maximum
likelihood estimate: on rendered webcam frames of small and mid-sized markers its scatter is
1.0-1.3x the Cramér-Rao bound, against 2-3.5x for edge profiles (:mod:`posedetector.refine`), so
it needs a quarter to half the frames for the same precision. Large markers are fitted on a sample
of their pixels and gain little. It costs 4-20 ms per marker in numpy (more the larger the
marker, up to 6000 pixels), so it is not the default.

A pixel's value is the chance that a Gaussian centred on it lands on white. Under perspective the
cell grid's two directions are not perpendicular in the image, so that Gaussian's coordinates
along them are correlated: a product of two one-dimensional blurs misplaces the corners of cells
by up to a seventh of a pixel when the marker is steeply tilted. Cells are integrated with the
bivariate normal distribution instead: Mehler's series for weak correlation, a table beyond.

The edge fit starts it and checks it: where the two disagree beyond the edge fit's own
uncertainty, the image is not what the model describes (a sharpened JPEG, a quiet zone of another
white), and the edge fit's corners are kept.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from posedetector.camera_model import CameraModel
from posedetector.refine import bilinear

ITERATIONS = 6
"""Most Gauss-Newton steps from the edge-fitted corners (they start within a few hundredths of a
pixel); two or three usually converge, more when the blur is far from the first guess of 1 px."""
MARGIN_CELLS = 0.5
"""Quiet zone used round the marker, in cells: beyond it the background may blur in."""
MAX_PIXELS = 6000
"""Pixels fitted per marker at most: those near a change of colour, and a sparse sample of the
rest for the grey levels; large markers are sampled more sparsely (their precision is ample)."""
FLAT_SAMPLE = 4
"""One in this many pixels far from any change of colour is kept, for the grey levels."""
WINDOW = 5
"""Most cell boundaries per direction round each pixel: 4 cells, at least 1.5 cells either side."""
AGREE_SIGMAS = 5.0
AGREE_PX = 0.1
"""The fit is used only where no corner moves more than AGREE_PX + AGREE_SIGMAS standard errors of
the starting (edge-fitted) corners from them."""
MAX_MOVE_CELLS = 0.5
"""A fit that moves a corner further than this from its start (or 1 px) is not trusted."""

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
# Abramowitz & Stegun 7.1.26: erfc to 1.5e-7, with numpy's own operations (numpy has no erf).
_AS_P = 0.3275911
_AS_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)

SERIES_RHO = 0.35
"""Up to this correlation the bivariate normal comes from its series, beyond it from the table."""
SERIES_TERMS = 7
"""Terms of the series: the first left out is below 1e-4 of the contrast at ρ = 0.35."""

_TABLE_STEP = 0.1
_TABLE_HALF = 5.0
_RHO_STEP = 0.02
_RHO_MAX = 0.98


def normal_cdf(z: np.ndarray) -> np.ndarray:
    x = np.abs(z) / _SQRT2
    t = 1.0 / (1.0 + _AS_P * x)
    half_erfc = (
        0.5
        * t
        * (_AS_A[0] + t * (_AS_A[1] + t * (_AS_A[2] + t * (_AS_A[3] + t * _AS_A[4]))))
        * np.exp(-x * x)
    )
    return np.where(z >= 0, 1.0 - half_erfc, half_erfc)


def _normal_pdf(z: np.ndarray) -> np.ndarray:
    return _INV_SQRT_2PI * np.exp(-0.5 * z * z)


def bivariate_correction(z: np.ndarray, w: np.ndarray, rho: float, nodes: int = 24) -> np.ndarray:
    """P(Z < z, W < w) - Φ(z)Φ(w) for standard normals Z, W of correlation ``rho``, by quadrature of
    (1/2π) ∫₀^asin ρ exp(-(z² - 2zw sin t + w²) / (2 cos² t)) dt."""
    a = math.asin(rho)
    x, weight = np.polynomial.legendre.leggauss(nodes)
    t = 0.5 * a * (x + 1.0)
    st, ct2 = np.sin(t), np.cos(t) ** 2
    zz, ww = z[..., None], w[..., None]
    integrand = np.exp(-(zz * zz - 2.0 * zz * ww * st + ww * ww) / (2.0 * ct2))
    return (integrand * weight).sum(axis=-1) * (0.5 * a) / (2.0 * math.pi)


@functools.cache
def _correction_table() -> np.ndarray:
    """(ρ, z, w) grid of :func:`bivariate_correction`, float32, built once (~0.3 s)."""
    axis = np.arange(-_TABLE_HALF, _TABLE_HALF + 1e-9, _TABLE_STEP)
    rhos = np.arange(-_RHO_MAX, _RHO_MAX + 1e-9, _RHO_STEP)
    z, w = np.meshgrid(axis, axis, indexing="ij")
    return np.stack([bivariate_correction(z, w, float(r)) for r in rhos]).astype(np.float32)


def _correction_slice(rho: float) -> np.ndarray:
    """The table at one correlation, linear between its rows."""
    table = _correction_table()
    pos = (min(max(rho, -_RHO_MAX), _RHO_MAX) + _RHO_MAX) / _RHO_STEP
    i = min(int(pos), len(table) - 2)
    f = pos - i
    return (1.0 - f) * table[i] + f * table[i + 1]


def _lookup(table: np.ndarray, z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (z, w) slice; the correction vanishes beyond its ±5 σ edges."""
    return bilinear(table, (w + _TABLE_HALF) / _TABLE_STEP, (z + _TABLE_HALF) / _TABLE_STEP)


def _window_value(
    coef: np.ndarray, za: np.ndarray, wb: np.ndarray, cz: np.ndarray, cw: np.ndarray, rho: float
) -> np.ndarray:
    """Σ_ab coef[a, b] P(Z < za[a], W < wb[b]) per pixel, for (N, k, k) ``coef`` and (N, k) boundaries
    ``za``, ``wb`` in blurs (``cz``, ``cw`` their Φ), Z and W of correlation ``rho``."""
    if abs(rho) > SERIES_RHO:
        f = cz[:, :, None] * cw[:, None, :] + _lookup(_correction_slice(rho), za[:, :, None], wb[:, None, :])
        return np.einsum("nab,nab->n", coef, f)
    # Mehler's (tetrachoric) series: P = Φ(z)Φ(w) + φ(z)φ(w) Σ_j ρ^(j+1)/(j+1)! He_j(z) He_j(w), each
    # term a product of one function of z and one of w, so the window sums factor.
    pz, pw = _normal_pdf(za), _normal_pdf(wb)
    a_terms, b_terms = [cz], [cw]
    hz0, hw0 = np.ones_like(za), np.ones_like(wb)
    hz1, hw1 = za, wb
    factor = 1.0
    for j in range(SERIES_TERMS):
        factor *= rho / (j + 1)
        a_terms.append(factor * pz * hz0)
        b_terms.append(pw * hw0)
        hz0, hz1 = hz1, za * hz1 - (j + 1) * hz0
        hw0, hw1 = hw1, wb * hw1 - (j + 1) * hw0
    a_stack, b_stack = np.stack(a_terms, axis=2), np.stack(b_terms, axis=2)  # (N, k, terms)
    return ((coef @ b_stack) * a_stack).sum(axis=(1, 2))


def _homography(corners: np.ndarray, n: int) -> np.ndarray:
    """(3, 3) map from cell-grid (u, v) — the marker's outer corners at (0, 0), (n, 0), (n, n),
    (0, n) in OpenCV's corner order — to the points ``corners`` (4, 2)."""
    src = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for k, ((x, y), (u, v)) in enumerate(zip(src, corners, strict=True)):
        a[2 * k] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
        a[2 * k + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
        b[2 * k], b[2 * k + 1] = u, v
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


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


def _point_motion(h: np.ndarray, uv: np.ndarray, xy: np.ndarray, n: int) -> np.ndarray:
    """(N, 2, 8): how the images ``xy`` of grid points ``uv`` move with the 4 corners (x0, y0, ...)."""
    square = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    at_corners = _entry_jacobian(square, _apply(h, square), h).reshape(8, 8)  # ∂corners/∂entries
    return _entry_jacobian(uv, xy, h) @ np.linalg.inv(at_corners)


def _informative_pixels(
    grid: np.ndarray, corners_px: np.ndarray, box: tuple[int, int, int, int], side_px: float
) -> np.ndarray | None:
    """(N, 2) pixel centres of the box to fit: those within reach of the blur of a change of
    colour of the padded cell ``grid`` (placed by the marker's corners through a pixel-space
    homography, close enough to choose pixels by), and every FLAT_SAMPLE-th of the others."""
    x0, y0, x1, y1 = box
    n = grid.shape[0] - 4
    step = max(1, math.ceil(math.sqrt((x1 - x0 + 1) * (y1 - y0 + 1) / (6.0 * MAX_PIXELS))))
    yy, xx = np.mgrid[y0 : y1 + 1 : step, x0 : x1 + 1 : step]
    px = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    uv = _apply(np.linalg.inv(_homography(corners_px, n)), px)
    reach = (3.0 * 1.5 + 1.0) * n / side_px  # cells: 3 blurs of up to 1.5 px, and a pixel
    cu = np.clip(np.floor(uv[:, 0]).astype(np.intp) + 2, 1, n + 2)  # the pixel's cell in grid
    cv = np.clip(np.floor(uv[:, 1]).astype(np.intp) + 2, 1, n + 2)
    fu, fv = uv[:, 0] - np.floor(uv[:, 0]), uv[:, 1] - np.floor(uv[:, 1])
    here = grid[cv, cu]
    # The neighbouring cell across the nearer boundary, along u and along v, and diagonally.
    su = np.where(fu < 0.5, -1, 1)
    sv = np.where(fv < 0.5, -1, 1)
    near_u = np.minimum(fu, 1.0 - fu) < reach
    near_v = np.minimum(fv, 1.0 - fv) < reach
    busy = (near_u & (grid[cv, cu + su] != here)) | (near_v & (grid[cv + sv, cu] != here))
    busy |= near_u & near_v & (grid[cv + sv, cu + su] != here)
    flat = np.flatnonzero(~busy)[::FLAT_SAMPLE]
    keep = np.concatenate([np.flatnonzero(busy), flat])
    if len(keep) > MAX_PIXELS:
        keep = keep[:: math.ceil(len(keep) / MAX_PIXELS)]
    return px[np.sort(keep)] if len(keep) else None


class ModelRefiner:
    """Fits decoded markers to their pixels; see the module's docstring."""

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = camera

    def _to_plane(self, px: np.ndarray) -> np.ndarray:
        return px if self.camera is None else self.camera.undistort_to_normalized(px, 10)

    def _to_pixels(self, pts: np.ndarray) -> np.ndarray:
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
        except np.linalg.LinAlgError:  # degenerate corners: no homography through them
            return None
        if fitted is not None and start_sigma_px is not None:
            move = float(np.abs(fitted[0] - np.asarray(corners_px, np.float64).reshape(4, 2)).max())
            if move > AGREE_PX + AGREE_SIGMAS * start_sigma_px:
                return None
        return fitted

    def _fit(
        self, gray: np.ndarray, corners_px: np.ndarray, cells: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        n = cells.shape[0]
        scale = self.camera.fx if self.camera is not None else 1.0  # px per plane unit
        aspect = self.camera.fy / self.camera.fx if self.camera is not None else 1.0
        start = np.asarray(corners_px, np.float64).reshape(4, 2)
        side_px = float(np.sqrt(((start - np.roll(start, -1, axis=0)) ** 2).sum(axis=1)).min())
        if not np.isfinite(start).all() or side_px < 2.0 * n:
            return None
        # The pattern with a white quiet-zone ring, and one more ring so windows never leave it.
        grid = np.pad(np.asarray(cells, np.float32), 2, constant_values=1.0)
        theta = self._to_plane(start).ravel()
        h = _homography(theta.reshape(4, 2), n)
        m = MARGIN_CELLS
        ring = _apply(h, np.array([[-m, -m], [n + m, -m], [n + m, n + m], [-m, n + m]]))
        ring_px = self._to_pixels(ring)
        height, width = gray.shape
        x0, y0 = np.maximum(np.floor(ring_px.min(axis=0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(ring_px.max(axis=0)).astype(int), [width - 1, height - 1])
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        px = _informative_pixels(grid, start, (x0, y0, x1, y1), side_px)
        if px is None:
            return None
        plane = self._to_plane(px)
        uv = _apply(np.linalg.inv(h), plane)
        inside = ((uv > -m) & (uv < n + m)).all(axis=1)
        px, plane = px[inside], plane[inside]
        count = len(px)
        if count < 8 * n:
            return None
        obs = gray[px[:, 1].astype(np.intp), px[:, 0].astype(np.intp)].astype(np.float64)
        centre = px.mean(axis=0)
        span = max(float(np.ptp(px, axis=0).max()), 1.0)
        gx, gy = (px[:, 0] - centre[0]) / span, (px[:, 1] - centre[1]) / span
        sigma = 1.0  # px, blur and pixel area together
        weight = np.ones(count)
        result = None
        window: tuple | None = None
        for iteration in range(ITERATIONS):
            h = _homography(theta.reshape(4, 2), n)
            hinv = np.linalg.inv(h)
            p = plane @ hinv[:, :2].T + hinv[:, 2]
            u, v, q = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], p[:, 2]
            # ∂(u, v)/∂(plane x, y): the rows of the local inverse Jacobian.
            ux, uy = (hinv[0, 0] - u * hinv[2, 0]) / q, (hinv[0, 1] - u * hinv[2, 1]) / q
            vx, vy = (hinv[1, 0] - v * hinv[2, 0]) / q, (hinv[1, 1] - v * hinv[2, 1]) / q
            # Their lengths per px of the image (plane y is px y over fy = fx aspect), and the
            # correlation of u and v under a round blur: one value per marker is close enough.
            gu = np.hypot(ux, uy / aspect) / scale
            gv = np.hypot(vx, vy / aspect) / scale
            rho = float(np.median((ux * vx + uy * vy / aspect**2) / (gu * gv * scale * scale)))
            su, sv = sigma * gu, sigma * gv  # the blur in cells along u and v
            # The window of boundaries round each pixel: enough cells that the nearest boundary
            # beyond them is 3 blurs away (up to 4 cells: small cells under heavy blur).
            k = int(np.clip(math.ceil(6.0 * max(float(su.max()), float(sv.max()))) + 2, 3, WINDOW))
            offsets = np.arange(k, dtype=np.float64)
            if window is None or window[0] != k:
                # Kept while k holds: steps move (u, v) by hundredths of a cell, well inside it.
                iu = np.clip(np.floor(u - (k - 2) / 2).astype(np.intp), -2, n + 3 - k)  # first boundary
                iv = np.clip(np.floor(v - (k - 2) / 2).astype(np.intp), -2, n + 3 - k)
                # Cells of the window (grid index = boundary index + 2 for the padding), zero outside
                # it; the value is Σ F(a, b) times the second difference of the window's cells.
                ci = iu[:, None] + 2 + np.arange(k - 1)
                cj = iv[:, None] + 2 + np.arange(k - 1)
                win = np.zeros((count, k + 1, k + 1), np.float32)
                win[:, 1:-1, 1:-1] = grid[cj[:, None, :], ci[:, :, None]]  # (N, i along u, j along v)
                coef = win[:, :-1, :-1] - win[:, 1:, :-1] - win[:, :-1, 1:] + win[:, 1:, 1:]
                window = (k, iu, iv, coef)
            _, iu, iv, coef = window
            # float32 from here to the sums: twice as fast, and far finer than the noise.
            za = ((iu[:, None] + offsets - u[:, None]) / su[:, None]).astype(np.float32)  # (N, k)
            wb = ((iv[:, None] + offsets - v[:, None]) / sv[:, None]).astype(np.float32)
            cz, cw = normal_cdf(za), normal_cdf(wb)
            value = _window_value(coef, za, wb, cz, cw, rho).astype(np.float64)  # chance of white, 0..1
            # Derivatives of the product of the two blurs: only the step's direction needs them,
            # and the exact value above sets where the steps end.
            pz, pw = _normal_pdf(za), _normal_pdf(wb)
            coef_w = (coef @ cw[:, :, None])[:, :, 0]  # Σ_b c Φ(w_b): times φ(z_a), ∂/∂z_a
            coef_z = (cz[:, None, :] @ coef)[:, 0, :]  # Σ_a c Φ(z_a)
            dvalue_du = -np.einsum("na,na->n", coef_w, pz).astype(np.float64) / su
            dvalue_dv = -np.einsum("nb,nb->n", coef_z, pw).astype(np.float64) / sv
            dvalue_ds = (
                -(np.einsum("na,na->n", coef_w, pz * za) + np.einsum("nb,nb->n", coef_z, pw * wb)) / sigma
            )
            # Grey levels: black and white each a plane across the marker.
            basis = np.stack([np.ones(count), gx, gy, value, gx * value, gy * value], axis=1)
            lw = basis * weight[:, None]
            levels = np.linalg.lstsq(lw.T @ basis, lw.T @ obs, rcond=None)[0]
            residual = obs - basis @ levels
            contrast = levels[3] + levels[4] * gx + levels[5] * gy
            if np.median(contrast) <= 0:
                return None
            # Robust weights: Huber at 2 robust σ; far outliers (an occluder, a reflection) dropped.
            if np.count_nonzero(weight) < 8 * n:
                return None
            noise = 1.4826 * float(np.median(np.abs(residual[weight > 0]))) + 1e-9
            a = np.abs(residual) / (2.0 * noise)
            weight = np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-12)) * (a < 2.5)
            # How each pixel's (u, v) moves with each corner coordinate, the pixel staying put:
            # -A dx/dθ, with A = ∂(u, v)/∂x and dx/dθ the move of the grid point the pixel shows.
            dx = _point_motion(h, np.stack([u, v], axis=1), plane, n)  # (N, 2, 8)
            du = -(ux[:, None] * dx[:, 0] + uy[:, None] * dx[:, 1])
            dv = -(vx[:, None] * dx[:, 0] + vy[:, None] * dx[:, 1])
            jac = np.empty((count, 15))
            jac[:, :8] = contrast[:, None] * (dvalue_du[:, None] * du + dvalue_dv[:, None] * dv)
            jac[:, 8] = contrast * dvalue_ds
            jac[:, 9:] = basis
            jw = jac * weight[:, None]
            normal = jw.T @ jac
            step = np.linalg.lstsq(normal, jw.T @ residual, rcond=None)[0]
            theta = theta + step[:8]
            sigma = float(np.clip(sigma + step[8], 0.3, 5.0))
            result = (normal, noise)
            if iteration == 0 and window is not None:
                # Pixels the blur turned out not to reach move nothing: keep one in FLAT_SAMPLE of
                # them (for the levels) and drop the rest from the next steps.
                slope = np.abs(dvalue_du) * gu + np.abs(dvalue_dv) * gv  # of the value, per px
                keep = (slope > 0.005) | (np.arange(count) % FLAT_SAMPLE == 0)
                if np.count_nonzero(keep) < 0.9 * count:
                    plane, obs, gx, gy, weight = plane[keep], obs[keep], gx[keep], gy[keep], weight[keep]
                    window = (window[0], window[1][keep], window[2][keep], window[3][keep])
                    count = len(obs)
            # Converged: no corner moves 3 thousandths of a pixel (a tenth of its noise on a small
            # marker), the blur a hundredth.
            if iteration >= 1 and np.abs(step[:8]).max() * scale < 3e-3 and abs(step[8]) < 0.01:
                break
        if result is None:
            return None
        corners = self._to_pixels(theta.reshape(4, 2))
        move = float(np.abs(corners - start).max())
        if not np.isfinite(corners).all() or move > max(1.0, MAX_MOVE_CELLS * side_px / n):
            return None
        normal, noise = result
        try:
            cov_plane = np.linalg.inv(normal)[:8, :8] * noise**2
        except np.linalg.LinAlgError:
            return None
        to_px = np.tile([scale, scale * aspect], 4)
        return corners, cov_plane * to_px[:, None] * to_px[None, :]
