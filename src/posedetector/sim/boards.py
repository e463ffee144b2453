"""A calibration board waved in front of the synthetic camera, as a person does when calibrating.

The board holds still at a random pose, then moves smoothly (eased position, slerped rotation) to
the next: poses cover the whole image including its corners, tilt up to ``max_tilt_deg`` and spin a
little in the board plane; some are partly out of view, and a hand may cover part of a ChArUco
board. Frames get the camera's blur and noise, plus motion blur while the board moves.

Every frame is a function of its index and the seed alone, so any frame renders on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rvec_to_matrix
from posedetector.sim.effects import Effects, apply_camera, clutter_background, lighting_field, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import BoardTarget, CharucoTarget, ChessboardTarget


@dataclass(frozen=True)
class BoardTruth:
    """Where the board really is in a frame: ``board2cam`` (rvec rad, tvec mm) at ``time_s``."""

    rvec: np.ndarray
    tvec_mm: np.ndarray
    time_s: float
    moving: bool
    hand: bool


@dataclass(frozen=True)
class _Key:
    centre_cam_mm: np.ndarray
    """Board centre in the camera frame."""
    rotation: np.ndarray
    hand: tuple[float, float, float, float] | None
    """Hand over the board: (x mm, y mm, radius mm, grey level) in the board frame, or None."""


@dataclass
class WavingBoard:
    """A board waved in front of ``camera``: hold ``hold_s``, move ``move_s``, repeat.

    ``image_fill`` is the range of the board's width as a fraction of the image width;
    ``partial_fraction`` the share of poses allowed to leave the image in part (the rest keep the whole
    board in view); ``hand_fraction`` the share of ChArUco poses with a hand over the board.
    ``exposure_s`` sets the motion blur.
    """

    target: BoardTarget = field(default_factory=ChessboardTarget)
    camera: CameraModel = field(default_factory=default_camera)
    effects: Effects = field(default_factory=Effects)
    fps: float = 30.0
    seed: int = 0
    supersample: int = 2
    max_tilt_deg: float = 50.0
    max_spin_deg: float = 30.0
    max_sight_deg: float = 60.0
    edge_fraction: float = 0.5
    image_fill: tuple[float, float] = (0.4, 0.8)
    hold_s: float = 0.7
    move_s: float = 1.3
    partial_fraction: float | None = None
    hand_fraction: float | None = None
    exposure_s: float = 1 / 60

    def __post_init__(self) -> None:
        charuco = isinstance(self.target, CharucoTarget)
        if self.partial_fraction is None:
            self.partial_fraction = 0.3 if charuco else 0.1
        if self.hand_fraction is None:
            self.hand_fraction = 0.35 if charuco else 0.0
        w, h = self.camera.image_size
        rng = np.random.default_rng((self.seed, 7))
        self._renderer = Renderer(self.camera, self.supersample)
        self._background = (
            clutter_background(w, h, rng) if self.effects.clutter else np.full((h, w), 0.55, np.float32)
        )
        self._gain = lighting_field(w, h, self.effects.lighting, rng)
        corners = self.target.corners_mm()
        self._centre_board = np.append((corners.min(axis=0) + corners.max(axis=0))[:2] / 2, 0.0)
        outline = self.target.outline_mm()
        self._width_mm = float(np.ptp(outline[:, 0]))
        if isinstance(self.target, ChessboardTarget):
            # What must be in view for a detection: the squares plus a thin white border, not the whole
            # printed margin, so that boards can reach the image corners as a person would hold them.
            m = 1.3 * self.target.square_mm
            x1, y1 = corners.max(axis=0)[:2]
            outline = np.array([[-m, -m], [x1 + m, -m], [x1 + m, y1 + m], [-m, y1 + m]])
        self._outline = np.column_stack([outline, np.zeros(len(outline))])
        self._keys: dict[int, _Key] = {}

    @property
    def period_s(self) -> float:
        return self.hold_s + self.move_s

    # -- poses ---------------------------------------------------------------------------------
    def key_pose(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """board2cam (rvec, tvec mm) of the ``k``-th still pose."""
        key = self._key(k)
        return matrix_to_rvec(key.rotation), self._tvec(key.centre_cam_mm, key.rotation)

    def key_hand(self, k: int) -> tuple[float, float, float, float] | None:
        """The hand over the board at the ``k``-th still pose: (x mm, y mm, radius mm, grey), or None."""
        return self._key(k).hand

    def render_key(self, k: int, effects: Effects | None = None, noise_key: int | None = None) -> np.ndarray:
        """The ``k``-th still pose (with its hand) as BGR uint8, as a still photo of the waved board."""
        rvec, tvec = self.key_pose(k)
        return self.render_pose(
            rvec, tvec, k if noise_key is None else noise_key, self.key_hand(k), None, effects
        )

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """board2cam (rvec, tvec mm) at time ``t`` s and whether the board is moving."""
        k = math.floor(t / self.period_s)
        s = t - k * self.period_s
        a = self._key(k)
        if s <= self.hold_s:
            return matrix_to_rvec(a.rotation), self._tvec(a.centre_cam_mm, a.rotation), False
        b = self._key(k + 1)
        u = (s - self.hold_s) / self.move_s
        e = u * u * (3 - 2 * u)  # smoothstep: starts and stops gently, like an arm
        centre = (1 - e) * a.centre_cam_mm + e * b.centre_cam_mm
        rel = matrix_to_rvec(a.rotation.T @ b.rotation)
        r = a.rotation @ rvec_to_matrix(e * rel)
        return matrix_to_rvec(r), self._tvec(centre, r), True

    def _tvec(self, centre_cam: np.ndarray, r: np.ndarray) -> np.ndarray:
        return centre_cam - r @ self._centre_board

    def _key(self, k: int) -> _Key:
        key = self._keys.get(k)
        if key is None:
            if len(self._keys) > 64:
                self._keys.clear()
            key = self._keys[k] = self._make_key(k)
        return key

    def _make_key(self, k: int) -> _Key:
        rng = np.random.default_rng((self.seed, 1000 + k))
        w, h = self.camera.image_size
        partial_ok = rng.uniform() < float(self.partial_fraction or 0)
        for _ in range(100):
            # Some poses aim at an image corner, where calibrations are weakest.
            lo_fill, hi_fill = self.image_fill
            if rng.uniform() < self.edge_fraction:
                u = rng.choice([rng.uniform(0.0, 0.25), rng.uniform(0.75, 1.0)]) * w
                v = rng.choice([rng.uniform(0.0, 0.25), rng.uniform(0.75, 1.0)]) * h
                hi_fill = (lo_fill + hi_fill) / 2  # smaller boards get closer to the corners
            else:
                u, v = rng.uniform(0.0, 1.0) * w, rng.uniform(0.0, 1.0) * h
            fill = rng.uniform(lo_fill, hi_fill)
            dist = self.camera.fx * self._width_mm / (fill * w)
            tilt = math.radians(self.max_tilt_deg) * math.sqrt(rng.uniform())
            phi = rng.uniform(0, 2 * math.pi)
            spin = math.radians(rng.uniform(-self.max_spin_deg, self.max_spin_deg))
            tilt_r = rvec_to_matrix(np.array([math.cos(phi), math.sin(phi), 0.0]) * tilt)
            tilt_r = tilt_r @ rvec_to_matrix(np.array([0.0, 0.0, spin]))
            # Slide the board into view (a person keeps it in the picture, up against the edges).
            for _ in range(25):
                centre = self._centre_at(u, v, dist)
                r = tilt_r
                tvec = self._tvec(centre, r)
                if np.any((self._outline @ r.T + tvec)[:, 2] < 50.0):
                    break
                # Nobody holds a board edge-on to the line of sight: detections there are unreliable.
                sight = float(
                    np.degrees(np.arccos(np.clip(r[:, 2] @ (centre / np.linalg.norm(centre)), -1, 1)))
                )
                if sight > self.max_sight_deg:
                    break
                img = self.camera.project(self._outline, matrix_to_rvec(r), tvec)
                lo, hi = img.min(axis=0), img.max(axis=0)
                if partial_ok:
                    inside = (img[:, 0] >= 1) & (img[:, 0] <= w - 2) & (img[:, 1] >= 1) & (img[:, 1] <= h - 2)
                    if inside.sum() >= 2:
                        return self._with_hand(rng, centre, r)
                    break
                if np.all(lo >= 1) and hi[0] <= w - 2 and hi[1] <= h - 2:
                    return self._with_hand(rng, centre, r)
                if hi[0] - lo[0] > w - 4 or hi[1] - lo[1] > h - 4:
                    dist *= 1.15
                    continue
                # Damped: the near side of a tilted board moves further in the image than its centre.
                u += 0.6 * (max(0.0, 3 - lo[0]) - max(0.0, hi[0] - (w - 4)))
                v += 0.6 * (max(0.0, 3 - lo[1]) - max(0.0, hi[1] - (h - 4)))
        raise RuntimeError("could not place the board in view: is it much larger than the field of view?")

    def _centre_at(self, u: float, v: float, dist: float) -> np.ndarray:
        ray = np.append(self.camera.undistort_to_normalized(np.array([[u, v]]))[0], 1.0)
        return ray / np.linalg.norm(ray) * dist

    def _with_hand(self, rng: np.random.Generator, centre: np.ndarray, r: np.ndarray) -> _Key:
        hand = None
        if isinstance(self.target, CharucoTarget) and rng.uniform() < float(self.hand_fraction or 0):
            outline = self.target.outline_mm()
            x0, y0 = outline.min(axis=0)
            x1, y1 = outline.max(axis=0)
            side = rng.integers(0, 4)
            along = rng.uniform(0.2, 0.8)
            x, y = [
                (x0 + along * (x1 - x0), y0),
                (x1, y0 + along * (y1 - y0)),
                (x0 + along * (x1 - x0), y1),
                (x0, y0 + along * (y1 - y0)),
            ][side]
            radius = float(rng.uniform(0.15, 0.3) * (x1 - x0))
            hand = (float(x), float(y), radius, float(rng.uniform(0.3, 0.6)))
        return _Key(centre, r, hand)

    # -- frames --------------------------------------------------------------------------------
    def truth(self, index: int) -> BoardTruth:
        t = index / self.fps
        rvec, tvec, moving = self.pose(t)
        k = math.floor(t / self.period_s)
        hand = self._key(k).hand is not None and not moving
        return BoardTruth(rvec, tvec, t, moving, hand)

    def render(self, index: int) -> tuple[np.ndarray, BoardTruth]:
        """Frame ``index`` as BGR uint8 with its truth."""
        truth = self.truth(index)
        hand = self._key(math.floor(truth.time_s / self.period_s)).hand if truth.hand else None
        image = self.render_pose(truth.rvec, truth.tvec_mm, index, hand, self._blur_vector(truth.time_s))
        return image, truth

    def render_pose(
        self,
        rvec: np.ndarray,
        tvec_mm: np.ndarray,
        noise_key: int = 0,
        hand: tuple[float, float, float, float] | None = None,
        motion_px: np.ndarray | None = None,
        effects: Effects | None = None,
    ) -> np.ndarray:
        """The board at one pose as BGR uint8; ``motion_px`` is the blur streak (dx, dy) in px."""
        radiance = self._renderer.render([Placement(self.target, rvec, tvec_mm)], self._background)
        if hand is not None:
            radiance = self._draw_hand(radiance, rvec, tvec_mm, hand)
        if motion_px is not None and float(np.hypot(*motion_px)) > 0.5:
            radiance = _motion_blur(radiance, motion_px)
        rng = np.random.default_rng((self.seed, 2, noise_key))
        gray = to_uint8(apply_camera(radiance, effects or self.effects, rng, self._gain))
        return np.dstack([gray, gray, gray])

    def _blur_vector(self, t: float) -> np.ndarray:
        """Image motion of the board centre during the exposure, px."""
        r0, t0, _ = self.pose(t - self.exposure_s / 2)
        r1, t1, _ = self.pose(t + self.exposure_s / 2)
        c = self._centre_board[None, :]
        p0 = self.camera.project(c, r0, t0)[0]
        p1 = self.camera.project(c, r1, t1)[0]
        return p1 - p0

    def _draw_hand(
        self,
        radiance: np.ndarray,
        rvec: np.ndarray,
        tvec: np.ndarray,
        hand: tuple[float, float, float, float],
    ) -> np.ndarray:
        x, y, radius, grey = hand
        ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        ring = np.column_stack([x + radius * np.cos(ang), y + 1.4 * radius * np.sin(ang), np.zeros_like(ang)])
        img = self.camera.project(ring, rvec, tvec)
        ss = 4  # anti-aliased polygon drawn at 4x, shifted coordinates
        mask = np.zeros(radiance.shape, np.uint8)
        cv2.fillPoly(mask, [np.round(img * ss).astype(np.int32)], 255, cv2.LINE_AA, shift=2)
        alpha = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), 1.5)
        return radiance * (1 - alpha) + grey * alpha


def _motion_blur(img: np.ndarray, motion_px: np.ndarray) -> np.ndarray:
    """Average of the image along the streak ``motion_px`` (a box kernel along a line)."""
    length = float(np.hypot(*motion_px))
    r = int(math.ceil(length / 2)) + 1
    kernel = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    half = np.asarray(motion_px) / 2
    p0 = np.round((np.array([r, r]) - half) * 16).astype(int)
    p1 = np.round((np.array([r, r]) + half) * 16).astype(int)
    cv2.line(kernel, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 1.0, 1, cv2.LINE_AA, shift=4)
    kernel /= kernel.sum()
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REPLICATE)
