"""Synthetic scenes: markers moving on smooth trajectories in front of a known camera.

A scene knows its exact camera, dictionary and marker sizes, so ``--source synthetic`` needs
no calibration file and every frame carries its ground truth (``marker2cam`` per id).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y, rot_z
from posedetector.sim.effects import Effects, apply_camera, clutter_background, lighting_field, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.targets import MarkerTarget

# Faces the camera: marker z (out of the face) points back at the camera, marker y up in the image.
FACING_CAMERA = rot_x(180.0)


def default_camera(width: int = 1280, height: int = 720) -> CameraModel:
    """A webcam-like camera: ~70° horizontal field of view and mild barrel distortion."""
    f = 915.0 * width / 1280.0
    return CameraModel.from_focal(
        width, height, f, dist=(-0.12, 0.06, 0.0004, -0.0003, -0.01), name="synthetic"
    )


@dataclass(frozen=True)
class Trajectory:
    """Lissajous motion: centre (mm) + amplitude (mm) * sin(2π f t + phase); tilts in degrees."""

    centre_mm: tuple[float, float, float]
    amplitude_mm: tuple[float, float, float] = (60.0, 40.0, 80.0)
    freq_hz: tuple[float, float, float] = (0.11, 0.17, 0.07)
    phase: tuple[float, float, float] = (0.0, 1.0, 2.0)
    tilt_amplitude_deg: tuple[float, float, float] = (25.0, 25.0, 30.0)
    tilt_freq_hz: tuple[float, float, float] = (0.13, 0.09, 0.05)

    def marker2cam(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        pos = [
            c + a * math.sin(2 * math.pi * f * t + p)
            for c, a, f, p in zip(self.centre_mm, self.amplitude_mm, self.freq_hz, self.phase, strict=True)
        ]
        ax, ay, az = (
            a * math.sin(2 * math.pi * f * t + p)
            for a, f, p in zip(self.tilt_amplitude_deg, self.tilt_freq_hz, self.phase, strict=True)
        )
        r = rot_z(az) @ rot_y(ay) @ rot_x(ax) @ FACING_CAMERA
        return matrix_to_rvec(r), np.array(pos, dtype=np.float64)


@dataclass(frozen=True)
class SceneMarker:
    marker_id: int
    side_mm: float
    trajectory: Trajectory


@dataclass
class MarkerScene:
    camera: CameraModel = field(default_factory=default_camera)
    dictionary: str = "DICT_6X6_250"
    markers: list[SceneMarker] = field(default_factory=list)
    effects: Effects = field(default_factory=Effects)
    fps: float = 30.0
    seed: int = 0
    supersample: int = 3

    def __post_init__(self) -> None:
        self._targets = {
            m.marker_id: MarkerTarget(self.dictionary, m.marker_id, m.side_mm) for m in self.markers
        }
        self._renderer = Renderer(self.camera, self.supersample)
        rng = np.random.default_rng(self.seed)
        w, h = self.camera.image_size
        self._background = (
            clutter_background(w, h, rng) if self.effects.clutter else np.full((h, w), 0.55, np.float32)
        )
        self._gain = lighting_field(w, h, self.effects.lighting, rng)

    @property
    def marker_sizes_mm(self) -> dict[int, float]:
        return {m.marker_id: m.side_mm for m in self.markers}

    def truth(self, t: float) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """marker2cam (rvec rad, tvec mm) of every marker at time ``t`` s."""
        return {m.marker_id: m.trajectory.marker2cam(t) for m in self.markers}

    def render(self, index: int) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
        """Frame ``index`` as a BGR uint8 image, with its ground truth."""
        t = index / self.fps
        truth = self.truth(t)
        placements = [Placement(self._targets[i], rv, tv) for i, (rv, tv) in truth.items()]
        radiance = self._renderer.render(placements, self._background)
        rng = np.random.default_rng((self.seed, index))
        gray = to_uint8(apply_camera(radiance, self.effects, rng, self._gain))
        return np.dstack([gray, gray, gray]), truth


def default_scene(width: int = 1280, height: int = 720, fps: float = 30.0, seed: int = 0) -> MarkerScene:
    """Three markers of DICT_6X6_250 (ids 7 and 23 at 50 mm, id 42 at 80 mm) drifting 0.3-0.9 m away."""
    cam = default_camera(width, height)
    markers = [
        SceneMarker(7, 50.0, Trajectory((-130.0, 10.0, 430.0), phase=(0.0, 1.0, 2.0))),
        SceneMarker(
            23, 50.0, Trajectory((70.0, 50.0, 520.0), freq_hz=(0.08, 0.13, 0.05), phase=(2.0, 0.5, 4.0))
        ),
        SceneMarker(
            42,
            80.0,
            Trajectory(
                (230.0, -170.0, 850.0),
                amplitude_mm=(120.0, 60.0, 120.0),
                freq_hz=(0.05, 0.11, 0.04),
                phase=(4.0, 2.5, 1.0),
            ),
        ),
    ]
    return MarkerScene(cam, "DICT_6X6_250", markers, Effects(), fps, seed)
