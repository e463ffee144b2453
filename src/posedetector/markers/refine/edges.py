"""Sub-pixel marker corners from the four outer edges.

OpenCV's corner refinements either look at the corner itself (``SUBPIX``: an L-shaped corner
under blur pulls the estimate inwards, so distances read long) or search the whole frame
(``APRILTAG``: accurate but ~40x slower). Here each outer edge of the black border is measured
where it is cleanest — along its middle, away from the corners — at many points: the sub-pixel
position where the intensity profile across the edge crosses half-way between the black border
and the white quiet zone. A symmetric blur moves no such crossing, so there is no inward bias.
The edge points are mapped to undistorted coordinates, where the edges are straight lines,
fitted with total least squares, and the corners are the intersections of adjacent lines,
distorted back to pixels.

Small markers need one more step. With cells of 2-4 px, blur mixes a little of the next cells
(a code bit inside, the background outside) into the levels of the border and the quiet zone,
which moves the half-way level, and so the edge, by up to a tenth of a pixel: several mm at 1 m.
So each level is read in the middle of its cell, the next cells' levels too, and the mixing,
whose amount follows from the blur measured on the edge itself, is undone. The border's and the
quiet zone's levels are then each a plane across the marker, from every profile of its four
edges: one edge's own profiles give it a noisy level, and one level per edge cannot follow light
that changes along it.

Only pixels on short profiles across the edges are read, and all markers of a frame are
processed together in one pass, so the per-call cost of numpy is paid once per frame.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.markers.refine.common import (
    CONTOUR_INSET_PX,
    NEXT,
    OPPOSITE,
    PREV,
    expand,
    median_rows,
    perp,
    unit,
)

PROFILE_SAMPLES = 21
"""Samples across each edge, from -half to +half."""
EDGE_SAMPLES = 25
"""Fewest profiles along each edge, spread over its middle 76 % (the corners themselves are blurred)."""
MAX_EDGE_SAMPLES = 49
"""Most profiles along each edge: long edges get one per PROFILE_SPACING_PX, up to this many."""
PROFILE_SPACING_PX = 2.0
MAX_HALF_PX = 8.0
"""Longest reach of a profile either side of an edge, px."""
MAX_SHARE = 0.2
"""Most of a neighbouring cell's level that the unmixing will take out of a cell's (cells about as
narrow as the blur is wide). Undoing the mixing amplifies noise by up to 1 / (1 - 3.41 share), and
without bound as the share nears 0.29."""
NOISE_CORRELATION_PX = 1.0
"""Profiles closer than this along an edge share pixels (bilinear interpolation): their noise is
not independent, so an edge counts at most one independent profile per this many px."""

SAME_LEVEL_SIGMAS = 3.0
SAME_LEVEL_SHARE = 0.02
"""An edge whose own level is further than this many standard errors (and this share of the
contrast) from its marker's plane of levels keeps, with the other edges of that marker, its own."""

_UNIT_PROFILE = np.linspace(-1.0, 1.0, PROFILE_SAMPLES)
_SEGMENTS = np.arange(PROFILE_SAMPLES - 1)
_HALF_CELLS = np.array([-3.0, -1.0, 1.0, 3.0])
"""Middles of the code bit, border, quiet zone and background cells round an edge, in half cells."""
_BILINEAR_VARIANCE = 1.0 / 6.0
"""px²: bilinear interpolation between pixels blurs the levels read between pixels by this much (on
average over phases) beyond the blur the edge's slope shows."""
_SQRT_2PI = math.sqrt(2.0 * math.pi)
_SPAN = 0.76  # of each edge's length, covered by its profiles


@functools.cache
def _edge_fractions(n: int) -> np.ndarray:
    """Where the corner (0) and the n profiles lie along an edge, as fractions of it: (1, 1, n+1, 1)."""
    return np.concatenate([[0.0], np.linspace(0.12, 0.88, n)])[None, None, :, None]


# Blur that mixes a share s of each neighbouring cell into the middle of a cell turns the levels x
# of four adjacent cells into the levels read there, r = (I - s L) x, with L the Laplacian of the
# path graph (the end cells' far neighbours taken as like themselves). L's eigenvectors do not
# depend on s, so undoing the mixing is two small matrix products: x = V diag(1 / (1 - s λ)) Vᵀ r.
_EIGVAL, _EIGVEC = np.linalg.eigh(
    np.array([[1.0, -1.0, 0.0, 0.0], [-1.0, 2.0, -1.0, 0.0], [0.0, -1.0, 2.0, -1.0], [0.0, 0.0, -1.0, 1.0]])
)


def _unmix(read: np.ndarray, share: np.ndarray) -> np.ndarray:
    """True levels (E, 4, k) of four adjacent cells from those ``read`` (E, 4, k) in their middles,
    when blur mixes ``share`` (E,) of each neighbouring cell into a cell's middle."""
    scale = 1.0 / (1.0 - share[:, None, None] * _EIGVAL[None, :, None])
    return _EIGVEC @ (scale * (_EIGVEC.T @ read))


def _level_planes(
    levels: np.ndarray, used: np.ndarray, where: np.ndarray, edge_mid: np.ndarray, independent: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each marker's grey levels as planes across it, and the variance of each edge's level.

    ``levels`` (C, E, n) holds C levels (the border's, the quiet zone's) read on the n profiles of
    each of E = 4 K edges (four per marker, in order); ``used`` (E, n) marks the profiles to use.
    ``where`` (E, n, 2) is each profile's offset from its marker's centre and ``edge_mid`` (E, 2)
    each edge's middle's, in a unit of length near the marker's half-size; ``independent`` (E,)
    counts each edge's profiles whose noise is independent.

    Returns the planes' levels at each profile (C, E, n) and the variance (C, E) of each edge's
    mean level. A plane's level at the marker's centre is the mean of its four edges' medians; its
    slopes are least squares, from the used levels within 3 robust standard deviations of that. A
    marker with an edge whose own median is off the plane beyond both their errors (see
    SAME_LEVEL_SIGMAS) keeps, on each edge, that edge's own median instead.
    """
    c, e, n = levels.shape
    markers = e // 4
    h = levels.reshape(c, markers, 4 * n)
    d = where.reshape(markers, 4 * n, 2)
    edge_median = median_rows(levels).reshape(c, markers, 4)
    centre = edge_median.sum(axis=2, keepdims=True) * 0.25  # (C, markers, 1)
    dev = np.where(used.reshape(markers, 4 * n), np.abs(h - centre), np.inf)
    inlier = (dev <= 3.0 * 1.4826 * median_rows(dev)[..., None]).astype(np.float64)  # unused: inf
    # Least squares slopes; the 2x2 normal equations in closed form (numpy's batched solvers cost
    # more than the whole fit).
    weighted = inlier[..., None] * d  # (C, markers, 4n, 2)
    normal = weighted.transpose(0, 1, 3, 2) @ d  # (C, markers, 2, 2)
    rhs = (((h - centre) * inlier)[..., None, :] @ d)[..., 0, :]  # (C, markers, 2)
    sxx, sxy, syy = normal[..., 0, 0], normal[..., 0, 1], normal[..., 1, 1]
    det = np.maximum(sxx * syy - sxy * sxy, 1e-12)
    slope = np.empty_like(rhs)
    slope[..., 0] = (syy * rhs[..., 0] - sxy * rhs[..., 1]) / det
    slope[..., 1] = (sxx * rhs[..., 1] - sxy * rhs[..., 0]) / det
    plane = centre + (d @ slope[..., None])[..., 0]  # (C, markers, 4n)
    count = np.maximum(inlier.sum(axis=2), 1.0)
    var_res = (((h - plane) * inlier) ** 2).sum(axis=2) / np.maximum(count - 3.0, 1.0)
    # An edge's mean level: the centre's error (a median's, π/2 times a mean's variance, over
    # every profile), plus the slopes' at the edge's middle; nearby profiles' shared noise makes it
    # n / independent times larger.
    mx, my = edge_mid.reshape(1, markers, 4, 2).transpose(3, 0, 1, 2)
    at_mid = (syy[..., None] * mx**2 - 2 * sxy[..., None] * mx * my + sxx[..., None] * my**2) / det[..., None]
    spread = (math.pi / 2.0) / count[..., None] + at_mid  # (C, markers, 4)
    shared = (n / independent).reshape(1, markers, 4)
    var = var_res[..., None] * spread * shared
    # Where an edge's own median is further from the plane than both their errors allow, the levels
    # are not one plane: under strong blur on small cells each edge's unmixed levels hold what its
    # own code bits and background mixed in, and only its own level matches its profiles.
    plane_mid = centre + (edge_mid.reshape(markers, 4, 2) @ slope[..., None])[..., 0]  # (C, markers, 4)
    own_var = var_res[..., None] * ((math.pi / 2.0) / n) * shared
    contrast = np.abs(centre[-1] - centre[0])[None]  # (1, markers, 1): quiet zone against border
    allowed = np.maximum(SAME_LEVEL_SIGMAS * np.sqrt(own_var + var), SAME_LEVEL_SHARE * contrast)
    apart = np.abs(edge_median - plane_mid) > allowed
    if apart.any():
        own = apart.any(axis=(0, 2))[None, :, None]  # (1, markers, 1)
        plane = np.where(own, np.repeat(edge_median, n, axis=2), plane)
        var = np.where(own, own_var, var)
    return plane.reshape(c, e, n), var.reshape(c, e)


def _cubic(pm: np.ndarray, p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Coefficients (a1, a2, a3) of the cubic p0 + a1 u + a2 u² + a3 u³ through samples at u = -1, 0, 1, 2."""
    a1 = -pm / 3 - p0 / 2 + p1 - p2 / 6
    a2 = pm / 2 - p0 + p1 / 2
    a3 = (p0 - p1) / 2 + (p2 - pm) / 6
    return a1, a2, a3


def _fit_lines(pts: np.ndarray, mask: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, ...]:
    """Total-least-squares lines ``n·p = c`` (|n| = 1) through each row of ``pts`` (E, n, 2).

    Points where ``mask`` is False are ignored; up to ``rounds - 1`` times, points beyond 3 robust
    standard deviations are dropped and the line refitted.
    Returns normals (E, 2), offsets (E,), the RMS residual (E,), the points used (E,), their
    centroids (E, 2) and their spread along the line, Σ t² (E,), t measured from the centroid.
    """
    # Points as complex numbers: the centred points' sum of squares has the line's direction as its
    # (doubled) angle, a handful of numpy calls instead of a 2x2 eigenproblem.
    p = pts[..., 0] + 1j * pts[..., 1]
    w = mask.astype(np.float64)
    rows = np.arange(len(p))
    for round_ in range(rounds):
        sw = np.maximum(w.sum(axis=1), 1e-12)
        mean = (w * p).sum(axis=1) / sw
        d = p - mean[:, None]
        m2 = (w * d * d).sum(axis=1)
        direction = np.sqrt(m2 / np.maximum(np.abs(m2), 1e-300))  # unit vector along the line
        res = (d * direction.conj()[:, None]).imag  # signed distances from the line
        rms = np.sqrt((w * res**2).sum(axis=1) / sw)
        if round_ == rounds - 1:
            break
        # Outliers (a blob over the edge, a crossing on the background) inflate the RMS, so they
        # are judged against the median absolute residual of the points in use.
        used = w > 0
        ranked = np.sort(np.where(used, np.abs(res), np.inf), axis=1)
        scale = 1.4826 * ranked[rows, np.maximum(used.sum(axis=1) - 1, 0) // 2]
        inlier = np.abs(res) <= 3.0 * scale[:, None] + 1e-12
        if (inlier | ~used).all():
            break
        w = w * inlier
    normal = np.empty((len(p), 2))
    normal[:, 0], normal[:, 1] = -direction.imag, direction.real
    centroid = np.empty((len(p), 2))
    centroid[:, 0], centroid[:, 1] = mean.real, mean.imag
    spread = (w * (d * direction.conj()[:, None]).real ** 2).sum(axis=1)
    return normal, (mean * direction.conj()).imag, rms, w.sum(axis=1), centroid, spread


def _corner_covariance(
    corners: np.ndarray,
    normal: np.ndarray,
    centroid: np.ndarray,
    var_offset: np.ndarray,
    var_angle: np.ndarray,
) -> np.ndarray:
    """(K, 8, 8) covariance of the corners (x0, y0, ..., x3, y3) from their lines' uncertainties.

    Line k (normal ``normal[:, k]``, through ``centroid[:, k]``) shifts by an offset δo and turns
    by δθ about its centroid, independently (variances (K, 4) ``var_offset``, ``var_angle``); at
    a point t along it from the centroid it moves δo + t δθ along its normal. Corner k, where
    lines k-1 and k meet, moves by M⁻¹ (their two movements there), M the 2x2 of their normals.
    """
    k_markers = len(corners)
    prev_n = normal[:, PREV]
    det = prev_n[..., 0] * normal[..., 1] - prev_n[..., 1] * normal[..., 0]  # (K, 4)
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)[..., None]
    # M⁻¹'s columns: how corner k moves per unit movement of line k-1 (u), and of line k (v).
    u, v = perp(normal) / det, -perp(prev_n) / det  # (K, 4, 2)
    direction = -perp(normal)  # along each line (any consistent sign)
    t_prev = ((corners - centroid[:, PREV]) * direction[:, PREV]).sum(axis=2)  # corner k on line k-1
    t_this = ((corners - centroid) * direction).sum(axis=2)  # corner k on line k
    own_prev = var_offset[:, PREV] + t_prev**2 * var_angle[:, PREV]
    own_this = var_offset + t_this**2 * var_angle
    shared = var_offset + t_this * t_prev[:, NEXT] * var_angle  # line k, seen from corners k and k+1
    diag = u[..., :, None] * u[..., None, :] * own_prev[..., None, None]
    diag += v[..., :, None] * v[..., None, :] * own_this[..., None, None]
    off = v[..., :, None] * u[:, NEXT, None, :] * shared[..., None, None]  # (K, 4, 2, 2): corners k, k+1
    cov = np.zeros((k_markers, 8, 8))
    for k in range(4):
        a, b = 2 * k, 2 * ((k + 1) % 4)
        cov[:, a : a + 2, a : a + 2] = diag[:, k]
        cov[:, a : a + 2, b : b + 2] = off[:, k]
        cov[:, b : b + 2, a : a + 2] = off[:, k].transpose(0, 2, 1)
    return cov


def bilinear(gray: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Values of the 2-D array ``gray`` at sub-pixel positions (x = column, y = row) by bilinear
    interpolation, edges clamped.

    A few thousand samples per frame: gathering them in numpy beats ``cv2.remap``'s set-up cost.
    """
    h, w = gray.shape
    x = np.minimum(np.maximum(x, 0.0), w - 1.001)
    y = np.minimum(np.maximum(y, 0.0), h - 1.001)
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
    n1, c1 = normal[:, PREV], c[:, PREV]
    det = n1[..., 0] * normal[..., 1] - n1[..., 1] * normal[..., 0]
    good = np.abs(det) > 1e-9
    det = np.where(good, det, 1.0)
    out = np.empty(normal.shape)
    out[..., 0] = (c1 * normal[..., 1] - n1[..., 1] * c) / det
    out[..., 1] = (n1[..., 0] * c - c1 * normal[..., 0]) / det
    return out, good.all(axis=1)


class EdgeRefiner:
    """Refines OpenCV-ordered marker corners (clockwise in the image, top-left first).

    With a camera, edges are fitted in undistorted coordinates, where they are straight;
    without one, in pixels.
    """

    def __init__(self, camera: CameraModel | None, min_contrast: float = 20.0) -> None:
        self.camera = camera
        self._xy_scale = np.tile([1.0, camera.fy / camera.fx if camera is not None else 1.0], 4)[None, :]
        self.min_contrast = min_contrast
        """Grey levels between the black border and the quiet zone below which a profile is unused."""

    # pixel ↔ straight-line coordinates (normalized if the camera is known)
    def _undistort(self, px: np.ndarray) -> np.ndarray:
        if self.camera is None:
            return px
        # 10 fixed-point steps: converged to < 1e-6 px for lens distortion of webcam size.
        return self.camera.undistort_to_normalized(px.reshape(-1, 2), 10).reshape(px.shape)

    def _distort(self, pts: np.ndarray) -> np.ndarray:
        return pts if self.camera is None else self.camera.distort_normalized(pts)

    def refine(self, image: np.ndarray, corners_px: np.ndarray, cells: int) -> np.ndarray | None:
        """One marker: refined (4, 2) corners in px, or None when its edges cannot be measured."""
        out = self.refine_many(image, [corners_px], cells)[0]
        return None if out is None else out[0]

    def refine_many(
        self, image: np.ndarray, corners_px: list[np.ndarray], cells: int
    ) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Refine every marker of a frame: (corners (4, 2) px, their covariance (8, 8) px²) or None
        when its edges could not be measured. The covariance (of x0, y0, ..., x3, y3) follows from
        the scatter of the edge points about their lines.

        ``cells`` is the markers' side in cells (code bits + 2 for the border); the quiet zone
        round each marker should be at least a cell wide.
        """
        if not corners_px:
            return []
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners = np.stack([np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners_px])  # (K, 4, 2)
        side = np.sqrt(((corners[:, NEXT] - corners) ** 2).sum(axis=2))  # (K, 4) px
        cell_px = side.mean(axis=1) / cells
        # Cells under 2 px cannot be measured; a degenerate quadrilateral not at all.
        usable = np.flatnonzero(np.isfinite(side).all(axis=1) & (side.min(axis=1) >= 2.0) & (cell_px >= 2.0))
        out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(corners)
        if not len(usable):
            return out
        corners, cell_px = corners[usable], cell_px[usable]
        longest_px = float(side[usable].max())
        expanded = self._undistort(expand(corners, CONTOUR_INSET_PX))
        und, ok, cov = self._refine_once(gray, expanded, cells, longest_px)
        refined = self._distort(und)
        # A corner that jumped means the edges were not what we thought: keep the caller's corners.
        jump = np.abs(refined - corners).max(axis=(1, 2))
        valid = ok & np.isfinite(jump) & (jump <= np.maximum(2.0, cell_px))
        for j, k in enumerate(usable):
            if valid[j]:
                out[k] = (refined[j], cov[j])
        return out

    def _refine_once(
        self, gray: np.ndarray, und: np.ndarray, cells: int, longest_px: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All edges of all markers: undistorted corners (K, 4, 2) in and out; ``longest_px`` is the
        longest of their edges in the image.

        Also returns which markers succeeded and their corners' covariance (K, 8, 8), px².
        """
        k_markers, m = len(und), PROFILE_SAMPLES
        e = 4 * k_markers
        # All edges of a frame share one count of profiles (one array): enough for the longest.
        n = int(np.clip(round(_SPAN * longest_px / PROFILE_SPACING_PX), EDGE_SAMPLES, MAX_EDGE_SAMPLES))
        t = _edge_fractions(n)
        # Samples on each edge (and the corner itself, t = 0): straight in undistorted space, so
        # curved like the edge in the image. With each, a point a small step out along the straight
        # edge's normal: the profile's direction, and how far a pixel along it goes in straight-line
        # coordinates, so the measured edge points need no (iterative) undistortion.
        edge_und = und[:, :, None, :] * (1 - t) + und[:, NEXT][:, :, None, :] * t  # (K, 4, n+1, 2)
        normal_und = unit(perp(und[:, NEXT] - und))[:, :, None, :]  # (K, 4, 1, 2)
        eps = 1.0 / self.camera.fx if self.camera is not None else 1.0
        px = self._distort(np.concatenate([edge_und, edge_und[:, :, 1:] + eps * normal_und], axis=2))
        corners, on_edge, stepped = px[:, :, 0], px[:, :, 1 : n + 1], px[:, :, n + 1 :]
        # Profiles run along the image of the straight edge's normal: within a degree or two of the
        # curved edge's own normal, and the same direction the step to ``stepped`` measured.
        step_px = stepped - on_edge
        px_per_und = np.sqrt((step_px * step_px).sum(axis=3)) / eps  # (K, 4, n)
        normal = step_px / (eps * px_per_und[..., None])  # (K, 4, n, 2) unit, outwards
        # Under perspective the border is thinner across some edges than others: each edge's cell
        # width is its distance to the opposite edge over the cells between them.
        mids = (corners + corners[:, NEXT]) / 2.0
        across = np.abs(((mids[:, OPPOSITE] - mids) * normal[:, :, n // 2]).sum(axis=2))
        cell = across / cells  # (K, 4) px
        # Long enough to reach the middle of the next cell on both sides, wherever the edge is.
        half = np.minimum(np.maximum(1.5 * cell + 1.0, 2.0), MAX_HALF_PX)
        s = _UNIT_PROFILE * half[..., None]  # (K, 4, m) px
        s_ = s[:, :, None, :]
        prof = bilinear(  # grey levels, (4K, n, m)
            gray,
            on_edge[..., 0, None] + s_ * normal[..., 0, None],
            on_edge[..., 1, None] + s_ * normal[..., 1, None],
        ).reshape(e, n, m)
        # At most one profile per NOISE_CORRELATION_PX of edge is independent.
        length_px = (_SPAN * np.sqrt(((corners[:, NEXT] - corners) ** 2).sum(axis=2))).reshape(e)
        independent = np.maximum(np.minimum(n, length_px / NOISE_CORRELATION_PX), 2.0)
        # Where each profile, and each edge's middle, is from its marker's centre (for the levels).
        half_size = 0.5 * longest_px
        centre = corners.mean(axis=1)[:, None, :]
        where = ((on_edge - centre[:, :, None, :]) / half_size).reshape(e, n, 2)
        edge_mid = ((mids - centre) / half_size).reshape(e, 2)
        offset, found, shift_var_px = self._edge_offsets(
            prof, s.reshape(e, m), cell.reshape(e), independent, where, edge_mid
        )
        enough = (found.sum(axis=1) >= 4).reshape(k_markers, 4).all(axis=1)
        found[~np.repeat(enough, 4)] = True  # keep the algebra finite; the marker is dropped anyway
        edge_pts = edge_und[:, :, 1:] + (offset.reshape(k_markers, 4, n) / px_per_und)[..., None] * normal_und
        normal_l, c_l, rms, count, centroid, spread = _fit_lines(edge_pts.reshape(e, n, 2), found)
        normal_l, c_l = normal_l.reshape(k_markers, 4, 2), c_l.reshape(k_markers, 4)
        new_und, ok = _intersect_adjacent(normal_l, c_l)
        ok &= enough
        new_und = np.where(ok[:, None, None], new_und, und)
        # Each line is uncertain in its offset at the centroid (scatter of its points, and the error
        # of the level they were found at) and in its direction.
        independent = np.maximum(np.minimum(count, independent), 2.0)
        und_per_px = 1.0 / px_per_und.mean(axis=2).reshape(e)
        var_offset = rms**2 / independent + shift_var_px * und_per_px**2
        var_angle = rms**2 / np.maximum(spread * independent / np.maximum(count, 1), 1e-300)
        cov = _corner_covariance(
            new_und,
            normal_l,
            centroid.reshape(k_markers, 4, 2),
            var_offset.reshape(k_markers, 4),
            var_angle.reshape(k_markers, 4),
        )
        # To px² with the local scale of the image round each marker (the distortion's included).
        to_px = self._xy_scale * px_per_und.mean(axis=(1, 2))[:, None]  # (K, 8)
        cov = cov * to_px[:, :, None] * to_px[:, None, :]
        return new_und, ok, cov

    def _edge_offsets(
        self,
        prof: np.ndarray,
        s: np.ndarray,
        cell: np.ndarray,
        independent: np.ndarray,
        where: np.ndarray,
        edge_mid: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (px along the normal) of the dark-to-light step in each profile, a mask, and the
        variance (E,) px² of a shift common to an edge's positions (from the error of its level).

        ``prof`` is (E edges, n profiles, m samples) at positions ``s`` (E, m) px; ``cell`` (E,) is
        the width of a cell across each edge in px; ``independent`` (E,) how many of its profiles
        have independent noise; ``where`` (E, n, 2) and ``edge_mid`` (E, 2) where the profiles and
        the edges' middles are in the image. The step is where the profile crosses half-way
        between the black border's level and the quiet zone's, freed of what blur mixes in from the
        neighbouring cells; each level is a plane across the marker (``_level_planes``).
        """
        e, n, m = prof.shape
        rows = np.arange(e * n)
        table = prof.reshape(e * n, m)
        flat = table.reshape(-1)
        base = rows * m  # start of each profile in ``flat``
        s0, h = np.repeat(s[:, 0], n), np.repeat(s[:, 1] - s[:, 0], n)  # (E n,) px
        half_cell = np.repeat(0.5 * cell, n)

        def at(pos: np.ndarray) -> np.ndarray:
            """Profile values at positions ``pos`` (k, E n) px, linear between samples."""
            idx = np.minimum(np.maximum((pos - s0) / h, 0.0), m - 1.000001)
            i0 = idx.astype(np.intp)
            i = base + i0
            v0 = flat[i]
            return v0 + (flat[i + 1] - v0) * (idx - i0)

        def crossing(level: np.ndarray, near: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            """The rising crossing of ``level`` (E n,) in the segment nearest segment ``near``: which
            segment (E n,), whether there is one, and where in it (0..1, linearly)."""
            above = table >= level[:, None]
            cross = above[:, 1:] & ~above[:, :-1]  # (E n, m - 1)
            j = np.where(cross, np.abs(_SEGMENTS - near[:, None]), m).argmin(axis=1)
            i = base + j
            p0, p1 = flat[i], flat[i + 1]
            return j, cross[rows, j], (level - p0) / np.maximum(p1 - p0, 1e-6)

        # First the crossing nearest the expected edge, of the level half-way between those read
        # half a cell either side of it.
        border_and_quiet = at(_HALF_CELLS[1:3, None] * half_cell).reshape(2, e, n)
        level = np.repeat(median_rows(border_and_quiet).sum(axis=0), n) / 2
        seg, found, u = crossing(level, np.full(e * n, (m - 2) / 2))  # the middle: the expected edge
        pos = np.where(found, s0 + (seg + u) * h, 0.0)
        i = base + seg
        slope = (flat[i + 1] - flat[i]) / h  # grey/px
        # Then the levels of the four cells, read in their middles either side of that crossing.
        read = at(pos + _HALF_CELLS[:, None] * half_cell).reshape(4, e, n).transpose(1, 0, 2)  # (E, 4, n)
        typical = median_rows(read)[..., None]  # (E, 4, 1)
        f = found.reshape(e, n)
        steepest = (slope.reshape(e, n) * f).sum(axis=1) / np.maximum(f.sum(axis=1), 1)  # grey/px
        share = np.zeros(e)
        for _ in range(3):
            # Each level, read in the middle of its cell, holds ``share`` of each neighbouring cell's
            # level: undo that, then take the blur σ that sets the share from the steepest slope,
            # contrast / (σ √(2π)), and the share from the σ (the middle is half a cell from an edge).
            clean = _unmix(typical, share)
            contrast = clean[:, 2, 0] - clean[:, 1, 0]
            blur = np.maximum(contrast / (np.maximum(steepest, 1e-6) * _SQRT_2PI), 0.1)
            z = cell / (2.0 * math.sqrt(2.0) * np.sqrt(blur**2 + _BILINEAR_VARIANCE))
            share = np.minimum([0.5 * math.erfc(v) for v in z.tolist()], MAX_SHARE)
        clean = _unmix(read, share)[:, 1:3]  # (E, 2, n): border, quiet zone
        black_white, var = _level_planes(clean.transpose(1, 0, 2), f, where, edge_mid, independent)
        level = black_white.sum(axis=0).reshape(e * n) / 2.0
        shift_var_px = (var.sum(axis=0) / 4.0) / np.maximum(steepest, 1e-6) ** 2  # (E,)
        seg, ok, u = crossing(level, seg.astype(np.float64))
        found &= ok
        # On the cubic through the four samples round the crossing: a straight line between two
        # samples of a blurred step misplaces it by up to a hundredth of a pixel, the same on every
        # profile of an edge (they share their phase). One Newton step from the straight line.
        i = base + seg
        pm, p0 = flat[np.maximum(i - 1, base)], flat[i]
        p1, p2 = flat[i + 1], flat[np.minimum(i + 2, base + m - 1)]
        a1, a2, a3 = _cubic(pm, p0, p1, p2)
        slope_u = a1 + u * (2 * a2 + 3 * a3 * u)
        u = u - (p0 + u * (a1 + u * (a2 + a3 * u)) - level) / np.where(slope_u > 1e-6, slope_u, np.inf)
        u = np.minimum(np.maximum(u, 0.0), 1.0)
        contrast = read[:, 2] - read[:, 1]
        pos = (s0 + (seg + u) * h).reshape(e, n)
        return pos, found.reshape(e, n) & (contrast > self.min_contrast), shift_var_px
