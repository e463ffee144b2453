"""Ground-truth renderer: planar targets seen by a pinhole camera with OpenCV's distortion model.

Inverse mapping: each sample's pixel is undistorted to a normalized ray, intersected with the
target plane (a homography) and looked up in the target's texture. Each pixel averages
``supersample`` x ``supersample`` samples placed symmetrically about its centre (pixel centres at
integer coordinates, as OpenCV), so it holds the pattern's mean over its square footprint. Rays are
interpolated from the undistorted pixel centres, within 2e-3 px of direct undistortion (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import rvec_to_matrix
from posedetector.sim.targets import Target


@dataclass(frozen=True)
class Placement:
    """A target and its pose in the camera frame (``target2cam``: rvec in rad, tvec in mm)."""

    target: Target
    rvec: np.ndarray
    tvec_mm: np.ndarray


class Renderer:
    def __init__(self, camera: CameraModel, supersample: int = 4) -> None:
        if supersample < 1:
            raise ValueError("supersample must be >= 1")
        self.camera = camera
        self.ss = supersample
        self._rays: np.ndarray | None = None
        self._texture_cache: dict[tuple[int, int], object] = {}

    # -- rays ---------------------------------------------------------------------------------
    def _ray_grid(self) -> np.ndarray:
        """(H+2, W+2, 2) float64 normalized coordinates of pixel centres -1..W, -1..H."""
        if self._rays is None:
            w, h = self.camera.image_size
            uu, vv = np.meshgrid(
                np.arange(-1, w + 1, dtype=np.float64), np.arange(-1, h + 1, dtype=np.float64)
            )
            pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
            self._rays = self.camera.undistort_to_normalized(pix).reshape(h + 2, w + 2, 2)
        return self._rays

    def rays(self, u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
        """Normalized coordinates of the sub-pixel samples of pixels [u0, u1) x [v0, v1): (rows, cols, 2)."""
        grid = self._ray_grid()[v0 : v1 + 2, u0 : u1 + 2].astype(np.float32)
        ss = self.ss
        if ss == 1:
            return grid[1:-1, 1:-1]
        nh, nw = grid.shape[:2]
        # cv2.resize places destination sample j at source (j + 0.5)/ss - 0.5: exactly our sub-pixel
        # positions once the one-pixel margin is cropped away.
        up = cv2.resize(grid, (nw * ss, nh * ss), interpolation=cv2.INTER_LINEAR)
        return up[ss:-ss, ss:-ss]

    # -- rendering ----------------------------------------------------------------------------
    def bbox(self, p: Placement, margin_px: int = 2) -> tuple[int, int, int, int] | None:
        """Pixel bounding box [u0, u1) x [v0, v1) of the target's outline, clipped; None if not visible."""
        outline = p.target.outline_mm()
        # Dense outline so distortion's curved edges are inside the box.
        pts = []
        for a, b in zip(outline, np.roll(outline, -1, axis=0), strict=True):
            t = np.linspace(0, 1, 33)[:, None]
            pts.append(a * (1 - t) + b * t)
        poly = np.concatenate(pts)
        obj = np.concatenate([poly, np.zeros((len(poly), 1))], axis=1)
        r = rvec_to_matrix(p.rvec)
        z = (obj @ r.T + np.asarray(p.tvec_mm).ravel())[:, 2]
        w, h = self.camera.image_size
        if np.all(z <= 1e-6):
            return None
        if np.any(z <= 1e-6):
            return 0, 0, w, h
        img = self.camera.project(obj, p.rvec, p.tvec_mm)
        u0 = int(np.floor(img[:, 0].min())) - margin_px
        v0 = int(np.floor(img[:, 1].min())) - margin_px
        u1 = int(np.ceil(img[:, 0].max())) + margin_px + 1
        v1 = int(np.ceil(img[:, 1].max())) + margin_px + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, v0, u1, v1

    def _texels_per_mm(self, p: Placement) -> float:
        """Texture density so one texel is at most one sub-pixel sample at the target's nearest point."""
        outline = p.target.outline_mm()
        obj = np.concatenate([outline, np.zeros((len(outline), 1))], axis=1)
        z = (obj @ rvec_to_matrix(p.rvec).T + np.asarray(p.tvec_mm).ravel())[:, 2]
        zmin = max(float(z.min()), 1e-3)
        f = max(self.camera.fx, self.camera.fy)
        return self.ss * f / zmin

    def _texture(self, target: Target, texels_per_mm: float) -> tuple[np.ndarray, np.ndarray]:
        # Quantize the density to powers of two so moving targets reuse textures.
        level = int(np.round(np.log2(max(texels_per_mm * target.cell_mm, 2.0))))
        key = (id(target), level)
        tex = self._texture_cache.get(key)
        if tex is None:
            if len(self._texture_cache) > 64:
                self._texture_cache.clear()
            t = target.texture(2.0**level / target.cell_mm)
            # Texels outside the texture read as transparent; the one-texel fade gives the
            # target's own outline the same anti-aliasing as its inner edges.
            src = np.dstack([t.image, np.ones_like(t.image)])
            src = cv2.copyMakeBorder(src, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=(0, 0, 0, 0))
            shift = np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]])
            tex = (target, src, shift @ t.plane2tex)  # keep target alive so id() stays unique
            self._texture_cache[key] = tex
        return tex[1], tex[2]

    def render_coverage(
        self, p: Placement
    ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray] | None:
        """Render one target: (bbox, premultiplied value, alpha) at pixel resolution inside its bbox."""
        box = self.bbox(p)
        if box is None:
            return None
        u0, v0, u1, v1 = box
        rays = self.rays(u0, v0, u1, v1)
        src, plane2tex = self._texture(p.target, self._texels_per_mm(p))
        r = rvec_to_matrix(p.rvec)
        plane2norm = np.column_stack([r[:, 0], r[:, 1], np.asarray(p.tvec_mm, np.float64).ravel()])
        norm2tex = plane2tex @ np.linalg.inv(plane2norm)
        # float32 is ample: texture coordinates < 1e4 texels keep ~1e-3 texel precision.
        norm2tex = norm2tex.astype(np.float32)
        x, y = rays[..., 0], rays[..., 1]
        den = norm2tex[2, 0] * x + norm2tex[2, 1] * y + norm2tex[2, 2]
        # Rays that meet the plane behind the camera see nothing: the sign of 1/depth tells.
        inv_plane2norm = np.linalg.inv(plane2norm).astype(np.float32)
        wsign = inv_plane2norm[2, 0] * x + inv_plane2norm[2, 1] * y + inv_plane2norm[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            mx = (norm2tex[0, 0] * x + norm2tex[0, 1] * y + norm2tex[0, 2]) / den
            my = (norm2tex[1, 0] * x + norm2tex[1, 1] * y + norm2tex[1, 2]) / den
        bad = ~(wsign > 0) | ~np.isfinite(mx) | ~np.isfinite(my)
        mx[bad] = -1e6
        my[bad] = -1e6
        samples = cv2.remap(
            src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0)
        )
        ss = self.ss
        h, w = v1 - v0, u1 - u0
        # INTER_AREA with an integer factor is an exact box average, and far faster than numpy's mean.
        blocks = cv2.resize(samples, (w, h), interpolation=cv2.INTER_AREA) if ss > 1 else samples
        return box, blocks[..., 0], blocks[..., 1]

    def render(self, placements: list[Placement], background: np.ndarray | float = 0.5) -> np.ndarray:
        """Scene radiance as float32 (H, W) in [0, 1]: targets over ``background`` (image or grey level)."""
        w, h = self.camera.image_size
        if np.isscalar(background):
            out = np.full((h, w), float(background), np.float32)
        else:
            out = np.asarray(background, np.float32).copy()
            if out.shape != (h, w):
                raise ValueError(f"background must be {h}x{w}, got {out.shape}")
        # Painter's order: the farthest target first, so nearer ones occlude it.
        for p in sorted(placements, key=lambda q: -float(np.asarray(q.tvec_mm).ravel()[2])):
            res = self.render_coverage(p)
            if res is None:
                continue
            (u0, v0, u1, v1), premult, alpha = res
            region = out[v0:v1, u0:u1]
            region *= 1.0 - alpha
            region += premult
        return out
