"""Sub-pixel marker corners from the four outer edges.

OpenCV's corner refinements either look at the corner itself (``SUBPIX``: an L-shaped corner
under blur pulls the estimate inwards, so distances read long) or search the whole frame
(``APRILTAG``: accurate but ~40x slower). Here each outer edge of the black border is measured
where it is cleanest — along its middle, away from the corners — at many points: the sub-pixel
position where the intensity profile across the edge crosses half-way between the black border
and the white quiet zone. A symmetric blur moves no such crossing, so there is no inward bias.
The edge points are undistorted, where the edges are straight lines, fitted with total least
squares, and the corners are the intersections of adjacent lines, distorted back to pixels.

Only pixels on short profiles across the edges are read, and all markers of a frame are
processed together so the per-call cost of numpy is paid once per frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from posedetector.camera_model import CameraModel

PROFILE_SAMPLES = 13
"""Samples across each edge (from -half to +half)."""
EDGE_SAMPLES = 64
"""Profiles along each edge, spread over its middle 76 % (the corners themselves are blurred)."""

CORNER_SIGMA_FACTOR = 2.5
"""Corner σ / (edge-fit RMS / √N): the offset error plus the direction error's lever arm."""

_UNIT_PROFILE = np.linspace(-1.0, 1.0, PROFILE_SAMPLES)
_CENTRE_DISTANCE = np.abs(np.arange(PROFILE_SAMPLES - 1) - PROFILE_SAMPLES // 2)
_T = np.concatenate([[0.0], np.linspace(0.12, 0.88, EDGE_SAMPLES)])[None, None, :, None]
_NEXT = np.array([1, 2, 3, 0])
_PREV = np.array([3, 0, 1, 2])
_OPPOSITE = np.array([2, 3, 0, 1])


def _fit_lines(pts: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares lines ``n·p = c`` (|n| = 1) through each row of ``pts`` (E, n, 2).

    Points where ``mask`` is False are ignored; one round drops outliers beyond 3 RMS.
    Returns normals (E, 2), offsets (E,), the RMS residual (E,) and the points used (E,).
    """
    w = mask.astype(np.float64)
    for _ in range(2):
        sw = np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        mean = (pts * w[..., None]).sum(axis=1) / sw
        d = pts - mean[:, None, :]
        sxx = (w * d[..., 0] ** 2).sum(axis=1)
        syy = (w * d[..., 1] ** 2).sum(axis=1)
        sxy = (w * d[..., 0] * d[..., 1]).sum(axis=1)
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of the line
        normal = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
        res = (d * normal[:, None, :]).sum(axis=2)
        rms = np.sqrt((w * res**2).sum(axis=1) / sw[:, 0])
        inlier = np.abs(res) <= 3.0 * rms[:, None] + 1e-12
        if np.all(inlier | (w == 0)):
            break
        w = w * inlier
    return normal, (normal * mean).sum(axis=1), rms, w.sum(axis=1)


def _bilinear(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Grey levels at sub-pixel positions ``pts`` (..., 2) by bilinear interpolation, edges clamped.

    A few thousand samples per frame: gathering them in numpy beats ``cv2.remap``'s set-up cost.
    """
    h, w = gray.shape
    x = np.clip(pts[..., 0], 0, w - 1.001)
    y = np.clip(pts[..., 1], 0, h - 1.001)
    x0, y0 = x.astype(np.intp), y.astype(np.intp)
    fx, fy = x - x0, y - y0
    flat = gray.ravel()
    i = y0 * w + x0
    top = flat[i] * (1 - fx) + flat[i + 1] * fx
    bottom = flat[i + w] * (1 - fx) + flat[i + w + 1] * fx
    return top * (1 - fy) + bottom * fy


def _intersect_adjacent(normal: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner k of each marker is where its line k-1 meets line k: (K, 4, 2) and a (K,) validity mask.

    ``normal`` is (K, 4, 2), ``c`` (K, 4).
    """
    n1, c1 = normal[:, _PREV], c[:, _PREV]
    det = n1[..., 0] * normal[..., 1] - n1[..., 1] * normal[..., 0]
    ok = np.all(np.abs(det) > 1e-9, axis=1)
    det = np.where(np.abs(det) > 1e-9, det, 1.0)
    x = (c1 * normal[..., 1] - n1[..., 1] * c) / det
    y = (n1[..., 0] * c - c1 * normal[..., 0]) / det
    return np.stack([x, y], axis=2), ok


class EdgeRefiner:
    """Refines OpenCV-ordered marker corners (clockwise in the image, top-left first).

    With a camera, edges are fitted in undistorted coordinates, where they are straight;
    without one, in pixels.
    """

    def __init__(
        self,
        camera: CameraModel | None,
        min_contrast: float = 20.0,
        iterations: int = 2,
        half_cells: float = 0.6,
    ) -> None:
        self.camera = camera
        self.min_contrast = min_contrast
        """Grey levels between the black border and the quiet zone below which a profile is unused."""
        self.iterations = iterations
        self.half_cells = half_cells
        """Half-length of each profile across an edge, in cells of the marker at that edge."""

    # pixel ↔ straight-line coordinates (normalized if the camera is known)
    def _undistort(self, px: np.ndarray) -> np.ndarray:
        flat = px.reshape(-1, 2)
        out = self.camera.undistort_to_normalized(flat) if self.camera is not None else flat
        return out.reshape(px.shape)

    def _distort(self, pts: np.ndarray) -> np.ndarray:
        if self.camera is None:
            return pts
        flat = pts.reshape(-1, 2)
        obj = np.concatenate([flat, np.ones((len(flat), 1))], axis=1)
        return self.camera.project(obj, np.zeros(3), np.zeros(3)).reshape(pts.shape)

    def refine(self, image: np.ndarray, corners_px: np.ndarray, cells: int) -> np.ndarray | None:
        """One marker: refined (4, 2) corners in px, or None when its edges cannot be measured."""
        out = self.refine_many(image, [corners_px], cells)[0]
        return None if out is None else out[0]

    def refine_many(
        self, image: np.ndarray, corners_px: list[np.ndarray], cells: int
    ) -> list[tuple[np.ndarray, float] | None]:
        """Refine every marker of a frame: (corners (4, 2) px, corner σ px) or None when its edges
        could not be measured. The σ is the standard error of each corner from the edge fits.

        ``cells`` is the markers' side in cells (code bits + 2 for the border): each profile
        across an edge spans ``half_cells`` of a cell either side, within the black border on
        one side and the quiet zone on the other.
        """
        if not corners_px:
            return []
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners = np.stack([np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners_px])  # (K, 4, 2)
        cell_px = np.linalg.norm(corners[:, _NEXT] - corners, axis=2).mean(axis=1) / cells  # (K,)
        valid = cell_px >= 2.0
        und = self._undistort(corners)
        for _ in range(self.iterations):
            und, ok, sigma = self._refine_once(gray, und, cells)
            valid &= ok
        scale = self.camera.fx if self.camera is not None else 1.0  # normalized → px
        refined = self._distort(und)
        # A corner that jumped means the edges were not what we thought: keep the caller's corners.
        jump = np.abs(refined - corners).max(axis=(1, 2))
        valid &= np.isfinite(jump) & (jump <= np.maximum(2.0, cell_px))
        return [(refined[k], float(sigma[k] * scale)) if valid[k] else None for k in range(len(corners))]

    def _refine_once(
        self, gray: np.ndarray, und: np.ndarray, cells: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One pass over all edges of all markers: undistorted corners (K, 4, 2) in and out.

        Also returns which markers succeeded and each one's corner uncertainty (same units as ``und``).
        """
        k_markers, n, m = len(und), EDGE_SAMPLES, PROFILE_SAMPLES
        # Samples on each edge (and the corner itself, t = 0): straight in undistorted space,
        # so curved like the edge in the image.
        edge_und = und[:, :, None, :] * (1 - _T) + und[:, _NEXT][:, :, None, :] * _T  # (K, 4, n+1, 2)
        px = self._distort(edge_und)
        corners, on_edge = px[:, :, 0], px[:, :, 1:]
        tangent = on_edge[:, :, 2:] - on_edge[:, :, :-2]
        tangent = np.concatenate([tangent[:, :, :1], tangent, tangent[:, :, -1:]], axis=2)
        tangent /= np.linalg.norm(tangent, axis=3, keepdims=True)
        normal = np.stack([tangent[..., 1], -tangent[..., 0]], axis=3)  # outwards for a clockwise polygon
        # Under perspective the border is thinner across some edges than others: size each edge's
        # profile from its distance to the opposite edge.
        mids = (corners + corners[:, _NEXT]) / 2.0
        cell_across = np.linalg.norm(mids - mids[:, _OPPOSITE], axis=2) / cells  # (K, 4)
        half = np.clip(self.half_cells * cell_across, 1.0, 12.0)
        s = _UNIT_PROFILE * half[..., None]  # (K, 4, m)
        pts = on_edge[:, :, :, None, :] + s[:, :, None, :, None] * normal[:, :, :, None, :]
        prof = _bilinear(gray, pts).reshape(k_markers, 4 * n, m)  # (K, 4n, m) grey levels
        offset, found = self._edge_offsets(prof.reshape(4 * k_markers, n, m), s.reshape(4 * k_markers, m))
        enough = (found.sum(axis=1) >= 4).reshape(k_markers, 4).all(axis=1)
        found[~np.repeat(enough, 4)] = True  # keep the algebra finite; the marker is dropped anyway
        edge_px = on_edge.reshape(4 * k_markers, n, 2) + offset[..., None] * normal.reshape(
            4 * k_markers, n, 2
        )
        normal_l, c_l, rms, count = _fit_lines(self._undistort(edge_px), found)
        new_und, ok = _intersect_adjacent(normal_l.reshape(k_markers, 4, 2), c_l.reshape(k_markers, 4))
        ok &= enough
        # A line's offset is known to rms/√N at its centroid; its direction error adds ~2.3x that at
        # the ends, where the corners are (samples spread over the middle 76 % of the edge).
        sigma = (CORNER_SIGMA_FACTOR * rms / np.sqrt(np.maximum(count, 1))).reshape(k_markers, 4).mean(axis=1)
        return np.where(ok[:, None, None], new_und, und), ok, sigma

    def _edge_offsets(self, prof: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sub-pixel position (px along the normal) of the dark-to-light step in each profile, and a mask.

        ``prof`` is (E edges, n profiles, m samples) at positions ``s`` (E, m). The step is where
        the profile crosses half-way between the edge's black and white levels. One level per edge
        (medians over all its profiles), so a white code bit or the background near a few samples
        does not move their crossings. (Measured worse on the benchmark frames: a level per
        profile, the gradient peak, and the area under the normalized profile.)
        """
        e, n, m = prof.shape
        q = max(1, m // 4)
        inner, outer = prof[:, :, :q], prof[:, :, -q:]
        level = (np.median(inner.reshape(e, -1), axis=1) + np.median(outer.reshape(e, -1), axis=1)) / 2.0
        flat = prof.reshape(e * n, m)
        row_level = np.repeat(level, n)[:, None]
        cross = (flat[:, 1:] >= row_level) & (flat[:, :-1] < row_level)  # (E n, m-1)
        i = np.where(cross, _CENTRE_DISTANCE, 10**6).argmin(axis=1)  # the crossing nearest the centre
        rows = np.arange(e * n)
        found = cross[rows, i]
        p0, p1 = flat[rows, i], flat[rows, i + 1]
        frac = (row_level[:, 0] - p0) / np.maximum(p1 - p0, 1e-6)
        step = np.repeat(s[:, 1] - s[:, 0], n)
        offset = (np.repeat(s[:, 0], n) + (i + frac) * step).reshape(e, n)
        contrast = outer.mean(axis=2) - inner.mean(axis=2) > self.min_contrast
        return offset, found.reshape(e, n) & contrast
