"""Marker corners by fitting the decoded marker's blurred template to its pixels, from OpenCV's corners.

The model is that of :mod:`posedetector.markers.refine.model` (the pattern through a homography, a Gaussian
blur, black and white each a plane, the background beyond a one-cell quiet zone), but it is drawn
once per marker instead of once per step: on the marker's own cell grid, turned so the blur seen
from there (its shape at the marker's centre) is an axis-aligned Gaussian. Each step then only
looks the template (its value, gradient and change with the blur) up at every pixel's position
on it, a single ``cv2.remap``, and solves for the change of the homography, the blur and the
levels from the pixels themselves, unresampled (inverse compositional: the step moves the pixels'
positions on the template). That is half the model fit's calls per step, and it converges from
OpenCV's corners (fitted along the marker's contour, about half a pixel off) in two or three
steps, so no edge fit is needed first.

On noise-free 8-bit renders its corners are within 0.03 px of the model fit's (whose own error
there is 0.01-0.03 px), and on noisy webcam-like frames the two scatter alike. Where it gives up
(a corner moved too far, as an occluder makes OpenCV's contour do; no convergence; a picture the
model does not describe) the caller falls back to the edge fit and the model fit. What it
approximates: the blur's shape is taken at the marker's centre, not per pixel, which is exact
for a marker facing the camera and off by up to a few hundredths of a pixel under steep tilts
near the camera.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers.refine.common import median_rows
from posedetector.markers.refine.model import MARGIN_CELLS, ModelRefiner, template

MAX_ITERATIONS = 6
STOP_PX = 0.05
STOP_SIGMAS = 3.0
"""Converged: the last step moved no corner more than STOP_SIGMAS of the corners' standard error
(and never more than STOP_PX). Each step leaves about a twentieth of the error before it, so the
corners are then within about a sixth of their scatter of where more steps would take them.
Not below STOP_FLOOR_PX: the look-up's fixed-point positions (1/32 of a template sample) leave
steps of about that size on noise-free pictures."""
STOP_FLOOR_PX = 0.003
SAMPLES_PER_PX = 1.5
BLUR_SAMPLES = 1.3
"""Template samples per image px along the marker's least foreshortened direction: 1.5, and
enough for the blur (with the pixel's area) to span BLUR_SAMPLES of them, so that the look-up's
linear interpolation of a blurred edge stays accurate. On a large sharp marker (cells of 29 px
fitted on a 4x shrunk crop, at 1080p) 12 per cell gave 5x the model fit's scatter."""
MAX_PER_CELL = 16
"""Finer templates cost more than the model fit: such markers (cells over about 9 px under a
webcam's blur) are left to it."""
FLAT_SAMPLE = 4
"""One in this many pixels where the template is flat is fitted, for the grey levels."""
BUSY = 0.004
"""Flat: the template changes by less than this (of the contrast) per template sample."""
MAX_MOVE_PX = 2.5
"""OpenCV's corners are within about 1.7 px of the truth on webcam frames (half a pixel inwards
and jitter): a fit that moves a corner further has met something else (an occluder, clutter)."""
REDRAW_SIGMA_PX = 0.2
"""A fit whose blur ends this far from the one its template was drawn with is done again (up to
MAX_REDRAWS times: from the first frame's 0.8 px to a blur of 2 px takes two)."""
MAX_REDRAWS = 3
MAX_PIXELS = 6000
"""Most pixels fitted (large markers: evenly thinned)."""
BEYOND_SHARE = 0.01
"""The background's level is fitted where it can blur this share into the fitted ring."""
MISMATCH = 0.03
"""A fit whose median residual on the marker's edges is over this share of its contrast has met a
picture the model does not describe (a sharpened or compressed photo): not used. On rendered
webcam frames (noise 1.5 % of full scale) it is 0.02."""


def _warp(p: np.ndarray) -> np.ndarray:
    """The homography (3, 3) of a step's 8 parameters, the identity at p = 0."""
    return np.array([[1.0 + p[0], p[1], p[2]], [p[3], 1.0 + p[4], p[5]], [p[6], p[7], 1.0]])


class TemplateRefiner:
    """Fits decoded markers to their pixels from rough corners; see the module's docstring.

    ``nodes`` is the model fit whose crops (and undistorted pixel grid) it shares.
    """

    def __init__(self, camera: CameraModel | None, nodes: ModelRefiner | None = None) -> None:
        self.camera = camera
        self.nodes = nodes if nodes is not None else ModelRefiner(camera)
        self._sigma_px = 0.8
        """Where the next fit's blur starts: the last fit's."""
        self.steps = 0
        """Steps of the last fit (for benchmarks and tests)."""

    def refine(
        self, gray: np.ndarray, corners_px: np.ndarray, cells: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Corners (4, 2) px and their covariance (8, 8) px² for one marker whose pattern is ``cells``
        ((n, n), 1 white, border included) and whose corners are roughly ``corners_px`` (OpenCV's);
        None when the fit is not to be trusted."""
        try:
            with np.errstate(all="ignore"):
                return self._fit(gray, np.asarray(corners_px, np.float64).reshape(4, 2), np.asarray(cells))
        except (np.linalg.LinAlgError, cv2.error):  # degenerate corners
            return None

    def _fit(
        self, gray: np.ndarray, start: np.ndarray, cells: np.ndarray, redrawn: int = 0
    ) -> tuple[np.ndarray, np.ndarray] | None:
        n = cells.shape[0]
        prepared = self.nodes.prepare(gray, start, cells, drawn=False)
        if prepared is None:
            return None
        crop, _, h = prepared  # h: cell grid → undistorted plane
        shrink = crop.shrink
        # The blur's shape on the cell grid, at the marker's centre: working px → cells is a_c.
        c = n / 2.0
        e = 1e-6 if self.camera is not None else 1e-3
        pts = cv2.perspectiveTransform(np.array([[[c, c], [c + 0.01, c], [c, c + 0.01]]]), h)[0]
        q = self.nodes.to_pixels(np.concatenate([pts, pts[:1] + [e, 0.0], pts[:1] + [0.0, e]])) / shrink
        jac = (q[1:3] - q[0]).T / 0.01  # working px per cell: columns along u and v
        dist_jac = np.stack([q[3] - q[0], q[4] - q[0]]) / e  # working px per plane unit, as rows
        a_c = np.linalg.inv(jac)  # cells per working px
        mm = a_c @ a_c.T
        angle = 0.5 * math.atan2(2.0 * mm[0, 1], mm[0, 0] - mm[1, 1])
        co, si = math.cos(angle), math.sin(angle)
        lam0 = co * co * mm[0, 0] + 2.0 * co * si * mm[0, 1] + si * si * mm[1, 1]  # cells² per px², along e0
        lam1 = mm[0, 0] + mm[1, 1] - lam0
        sigma = self._sigma_px
        var = (sigma / shrink) ** 2 + 1.0 / 12.0  # working px²: the blur and the pixel's area
        # Samples per px along the grid's least foreshortened direction: enough for the blur to
        # span BLUR_SAMPLES of them, where it is narrow (large, sharp markers) more than 1.5.
        per_px = max(SAMPLES_PER_PX, BLUR_SAMPLES / math.sqrt(var))
        per_cell = max(math.ceil(per_px / math.sqrt(min(lam0, lam1))), 4)
        if per_cell > MAX_PER_CELL:
            return None  # a template that fine costs more than the model fit: let it do this one
        step = 1.0 / per_cell  # cells per template sample
        # The template's grid (turned by `angle`) covers the fitted ring and what blurs into it;
        # beyond that the background is flat, as the look-up's repeated border is.
        reach = 3.0 * math.sqrt(max(lam0, lam1) * ((min(sigma + 0.3, 2.5) / shrink) ** 2 + 1.0 / 12.0))
        k_fit = math.ceil((c + MARGIN_CELLS) * (abs(co) + abs(si)) / step)
        k = k_fit + math.ceil(reach / step) + 1
        size = 2 * k + 1
        r00, r01, r10, r11 = co * step, -si * step, si * step, co * step
        grid_of_sample = np.array(
            [[r00, r01, c - (r00 + r01) * k], [r10, r11, c - (r10 + r11) * k], [0.0, 0.0, 1.0]]
        )
        to_pattern = np.array(
            [[per_cell, 0.0, 2 * per_cell - 0.5], [0.0, per_cell, 2 * per_cell - 0.5], [0.0, 0.0, 1.0]]
        )
        pattern = template(cells, per_cell, beyond=True)  # the model fit's, two channels
        both = cv2.warpAffine(
            pattern,
            (to_pattern @ grid_of_sample)[:2],
            (size, size),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0.0, 1.0),
        )
        # Less the template's own sampling (a box of one sample).
        sx = math.sqrt(max(var * lam0 * per_cell**2 - 1.0 / 12.0, 1e-4))
        sy = math.sqrt(max(var * lam1 * per_cell**2 - 1.0 / 12.0, 1e-4))
        both = cv2.GaussianBlur(both, (0, 0), sigmaX=sx, sigmaY=sy)
        white = cv2.add(both[..., 0], both[..., 1])  # the pattern, white all round
        # Looked up per pixel: the template, its gradient per unit of s (the step's coordinates, ±1
        # across the fitted ring), its change with σ (σ times the blur's Laplacian), and where the
        # background can blur in, the background's share and its gradient.
        g = 0.125 * k_fit
        to_sigma = 0.25 * per_cell**2 * sigma / shrink**2
        channels = [
            white,
            cv2.Sobel(white, cv2.CV_32F, 1, 0, ksize=3, scale=g),
            cv2.Sobel(white, cv2.CV_32F, 0, 1, ksize=3, scale=g),
            cv2.add(
                cv2.Sobel(white, cv2.CV_32F, 2, 0, ksize=3, scale=to_sigma * lam0),
                cv2.Sobel(white, cv2.CV_32F, 0, 2, ksize=3, scale=to_sigma * lam1),
            ),
        ]
        gap_px = MARGIN_CELLS / math.sqrt(max(lam0, lam1))  # from the fitted ring to the background
        beyond = 0.5 * math.erfc(gap_px / math.sqrt(2.0 * var)) > BEYOND_SHARE
        if beyond:
            other = np.ascontiguousarray(both[..., 1])
            channels += [
                other,
                cv2.Sobel(other, cv2.CV_32F, 1, 0, ksize=3, scale=g),
                cv2.Sobel(other, cv2.CV_32F, 0, 1, ksize=3, scale=g),
            ]
        table = cv2.merge(channels)
        # The pixels: inside the ring, on an edge of the template or one in FLAT_SAMPLE.
        ring_px = (crop.ring_px - crop.origin) / shrink
        mask = np.zeros((crop.height, crop.width), np.uint8)
        cv2.fillConvexPoly(mask, np.round(ring_px * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        idx = np.flatnonzero(mask)
        plane = crop.plane.reshape(-1, 2)[idx][:, None, :]
        s_to_sample = np.array([[k_fit, 0.0, k], [0.0, k_fit, k], [0.0, 0.0, 1.0]])
        s_of_grid = grid_of_sample @ s_to_sample  # the step's coordinates s → cells
        h_s = h @ s_of_grid  # s → plane
        s_of_plane = np.linalg.inv(h_s)
        look = cv2.remap(
            table, cv2.perspectiveTransform(plane, s_to_sample @ s_of_plane), None, cv2.INTER_LINEAR
        )
        busy = np.abs(look[:, 0, 1]) + np.abs(look[:, 0, 2]) > BUSY * k_fit
        keep = np.flatnonzero(busy | (idx % FLAT_SAMPLE == 0))
        if len(keep) > MAX_PIXELS:
            keep = keep[:: math.ceil(len(keep) / MAX_PIXELS)]
        count = len(keep)
        if count < 8 * n:
            return None
        busy = busy[keep]
        plane = plane[keep]
        obs = crop.image.ravel()[idx[keep]].astype(np.float32)
        corners_s = cv2.perspectiveTransform(
            np.array([[[0.0, 0.0]], [[n, 0.0]], [[n, n]], [[0.0, n]]]), np.linalg.inv(s_of_grid)
        )[:, 0]
        px_per_s = k_fit * step / math.sqrt(min(lam0, lam1)) * shrink  # image px per unit of s, at most
        # How the corners move (in s) with the step's parameters: ∂W/∂p at each corner, (8, 8).
        a1, a2 = corners_s[:, 0], corners_s[:, 1]
        ones, zeros = np.ones(4), np.zeros(4)
        corner_moves = np.stack(
            [
                np.stack([a1, a2, ones, zeros, zeros, zeros, -a1 * a1, -a1 * a2], axis=1),
                np.stack([zeros, zeros, zeros, a1, a2, ones, -a1 * a2, -a2 * a2], axis=1),
            ],
            axis=1,
        ).reshape(8, 8)
        # Rows, one per parameter: the grey levels (background and contrast, each a plane in s:
        # s1, s2, 1), the step's 8, σ, the background beyond the quiet zone.
        rows = np.empty((16, count), np.float32)
        basis = rows[0:3]  # (s1, s2, 1) of each pixel
        basis[2] = 1.0
        weight: np.ndarray | None = None
        levels: np.ndarray | None = None
        d_sigma = share = 0.0
        noise = 0.0
        steps = 0
        cov_p = np.zeros((8, 8))  # set where the fit stops
        residual = obs
        mix = np.eye(3, table.shape[2], dtype=np.float32)
        for steps in range(1, MAX_ITERATIONS + 1):
            at = cv2.perspectiveTransform(plane, s_to_sample @ s_of_plane)
            got = cv2.remap(table, at, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0].T
            to_blur = got[3]
            if d_sigma or share:  # the template at the blur and background fitted so far
                mix[0, 3] = d_sigma
                if beyond:
                    mix[0, 4] = mix[1, 5] = mix[2, 6] = share
                value, gx, gy = mix @ got
            else:
                value, gx, gy = got[0], got[1], got[2]
            np.subtract(at[:, 0].T, k, out=basis[0:2])
            basis[0:2] *= np.float32(1.0 / k_fit)
            np.multiply(basis, value, out=rows[3:6])
            if levels is None:  # the first step starts from the levels alone
                a6 = rows[:6]
                ok, lv = cv2.solve(
                    (a6 @ a6.T).astype(np.float64),
                    (a6 @ obs).astype(np.float64).reshape(-1, 1),
                    flags=cv2.DECOMP_CHOLESKY,
                )
                if not ok or lv[5, 0] <= 0:
                    return None
                levels = lv.ravel().astype(np.float32)
            contrast = levels[3:6] @ basis
            ax, ay = contrast * gx, contrast * gy
            np.multiply(basis, ax, out=rows[6:9])
            np.multiply(basis, ay, out=rows[9:12])
            back = ax * basis[0]
            back += ay * basis[1]
            np.multiply(basis[0:2], -back, out=rows[12:14])
            np.multiply(contrast, to_blur, out=rows[14])
            if beyond:
                np.multiply(contrast, got[4], out=rows[15])
            else:
                rows[15] = 0.0
            weighted = rows if weight is None else rows * weight
            normal = (weighted @ rows.T).astype(np.float64)
            norm = np.sqrt(np.diag(normal)) + 1e-12
            scaled = normal / np.outer(norm, norm)
            scaled[15, 15] += 1e-9  # the background's row is empty where it is not fitted
            ok, sol = cv2.solve(scaled, ((weighted @ obs) / norm).reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
            if not ok:
                return None
            sol = sol.ravel() / norm
            s32 = sol.astype(np.float32)
            residual = obs - s32 @ rows
            used = np.abs(residual if weight is None else residual[weight > 0])
            noise = 1.4826 * float(median_rows(used)) + 1e-6
            # Robust weights: Huber at 2 robust σ; far outliers (an occluder, a reflection) dropped.
            z = np.abs(residual)
            z *= np.float32(0.5 / noise)
            weight = np.minimum(np.float32(1.0), np.reciprocal(z))
            weight[z >= 2.5] = 0.0
            levels = s32[:6]
            d_sigma += float(sol[14])
            if beyond:
                share += float(sol[15])
            # The pixels showed the template at W(s): from now on they sit at s = W H_s⁻¹ (plane).
            w = _warp(sol[6:14])
            s_of_plane = w @ s_of_plane
            moved = float(np.abs(corner_moves @ sol[6:14]).max()) * px_per_s
            if not math.isfinite(moved):
                return None
            if steps >= 2 and moved < STOP_PX:
                # The corners' standard error from this step's normal equations (px, the largest);
                # cov_p (the step's 8 parameters') is also what the corners' covariance comes from.
                cov_p = cv2.invert(scaled, flags=cv2.DECOMP_CHOLESKY)[1][6:14, 6:14]
                cov_p *= noise**2 / np.outer(norm[6:14], norm[6:14])
                corner_sd = (
                    math.sqrt(float(((corner_moves @ cov_p) * corner_moves).sum(axis=1).max())) * px_per_s
                )
                if moved < max(STOP_SIGMAS * corner_sd, STOP_FLOOR_PX):
                    break
        else:
            return None  # no convergence
        assert levels is not None
        h_s = cv2.invert(s_of_plane)[1]
        self.steps = steps
        sigma = min(max(sigma + d_sigma, 0.3), 2.5)
        plane_corners = cv2.perspectiveTransform(corners_s[:, None, :], h_s)[:, 0]
        corners = self.nodes.to_pixels(plane_corners)
        if not np.isfinite(corners).all() or np.abs(corners - start).max() > MAX_MOVE_PX:
            return None
        # The model describes the picture: on the marker's edges its residual is about the noise.
        # A sharpened or compressed photo leaves halos of a tenth of the contrast there.
        if float(median_rows(np.abs(residual[busy]))) > MISMATCH * float(levels[5]):  # levels[5]: contrast
            return None
        self._sigma_px = sigma
        if abs(d_sigma) > REDRAW_SIGMA_PX and redrawn < MAX_REDRAWS:
            # The template was drawn for another blur (the last marker's): its change with σ is
            # only a first-order correction, so draw it again at the blur just found.
            return self._fit(gray, start, cells, redrawn + 1)
        # cov_p: the step's parameters' covariance from the last step's normal equations (above).
        # Corner k is H_s(W⁻¹(s_k)): moves by -(∂x/∂s)(∂W/∂p) δp.
        dw = corner_moves.reshape(4, 2, 8)
        den = h_s[2, 0] * a1 + h_s[2, 1] * a2 + h_s[2, 2]
        dplane_ds = (h_s[:2, :2][None] - plane_corners[:, :, None] * h_s[2, :2][None, None, :]) / den[
            :, None, None
        ]
        jc = -((dist_jac.T * shrink)[None] @ dplane_ds @ dw).reshape(8, 8)
        return corners, jc @ cov_p @ jc.T
