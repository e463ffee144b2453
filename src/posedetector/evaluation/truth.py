"""Accuracy against rendered ground truth: the frames, the error measures and the plain-OpenCV baseline.

Used by the tests and by ``posedetector bench``, so both measure the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rotation_angle_deg, rvec_to_matrix
from posedetector.markers import dictionaries
from posedetector.markers.boards import marker_object_points
from posedetector.markers.detector import OPENCV_REFINEMENTS
from posedetector.sim.effects import Effects, apply_camera, clutter_background, lighting_field, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget

# A method maps an image to [(id, rvec, tvec_mm)].
Method = Callable[[np.ndarray], list[tuple[int, np.ndarray, np.ndarray]]]


@dataclass
class TruthFrame:
    image: np.ndarray
    camera: CameraModel
    dictionary: str
    side_mm: float
    truth: dict[int, tuple[np.ndarray, np.ndarray]]
    """marker2cam (rvec, tvec mm) per id; empty for marker-free clutter frames."""
    cluttered: bool
    gain: dict[int, float] = field(default_factory=dict)
    """The uneven light's gain (1 = full) at each marker's centre."""


def random_marker_pose(
    rng: np.random.Generator,
    camera: CameraModel,
    side_mm: float,
    distance_mm: tuple[float, float],
    max_tilt_deg: float,
) -> tuple[np.ndarray, np.ndarray]:
    """A marker pose fully inside the image: distance along a random in-view ray, random tilt and spin."""
    w, h = camera.image_size
    for _ in range(200):
        d = rng.uniform(*distance_mm)
        u, v = rng.uniform(0.15 * w, 0.85 * w), rng.uniform(0.15 * h, 0.85 * h)
        ray = np.append(camera.undistort_to_normalized(np.array([[u, v]]))[0], 1.0)
        t = ray / np.linalg.norm(ray) * d
        tilt = math.radians(rng.uniform(0, max_tilt_deg))
        axis_angle = rng.uniform(0, 2 * math.pi)
        axis = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
        spin = rng.uniform(-math.pi, math.pi)
        r = rvec_to_matrix(axis * tilt) @ FACING_CAMERA @ rvec_to_matrix(np.array([0, 0, spin]))
        rvec = matrix_to_rvec(r)
        corners = camera.project(marker_object_points(side_mm * 1.5), rvec, t)
        if (
            corners[:, 0].min() > 2
            and corners[:, 1].min() > 2
            and corners[:, 0].max() < w - 3
            and corners[:, 1].max() < h - 3
        ):
            return rvec, t
    raise RuntimeError("could not place a marker in view")


def accuracy_frames(
    n: int,
    width: int = 1280,
    height: int = 720,
    seed: int = 1,
    side_mm: float = 50.0,
    distance_mm: tuple[float, float] = (250.0, 1000.0),
    max_tilt_deg: float = 60.0,
    dictionary: str = "DICT_6X6_250",
    markers_per_frame: int = 1,
    effects: Effects | None = None,
    occlude: bool = False,
) -> list[TruthFrame]:
    """Webcam-like rendered frames with known poses; every other frame has a cluttered background."""
    camera = default_camera(width, height)
    renderer = Renderer(camera, supersample=3)
    effects = effects or Effects(blur_sigma_px=0.9, noise_sigma=0.015, shot_noise=0.012, lighting=0.3)
    rng = np.random.default_rng(seed)
    num_ids = dictionaries.info(dictionary).num_ids
    frames = []
    for k in range(n):
        cluttered = k % 2 == 1
        bg = clutter_background(width, height, rng) if cluttered else np.float32(rng.uniform(0.4, 0.7))
        truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        boxes: list[np.ndarray] = []
        for marker_id in rng.choice(num_ids, size=markers_per_frame, replace=False):
            for _ in range(100):  # markers (with their quiet zones) must not overlap
                rv, tv = random_marker_pose(rng, camera, side_mm, distance_mm, max_tilt_deg)
                c = camera.project(marker_object_points(side_mm * 1.5), rv, tv)
                box = np.array([*c.min(axis=0), *c.max(axis=0)])
                if all(box[0] > b[2] or b[0] > box[2] or box[1] > b[3] or b[1] > box[3] for b in boxes):
                    break
            boxes.append(box)
            truth[int(marker_id)] = (rv, tv)
        placements = [
            Placement(MarkerTarget(dictionary, i, side_mm), rv, tv) for i, (rv, tv) in truth.items()
        ]
        radiance = renderer.render(placements, bg)
        if occlude:
            # A dark blob (a finger, a screw head) over one corner of each marker.
            for p in placements:
                corners = camera.project(p.target.corners_mm(), p.rvec, p.tvec_mm)
                side = float(np.linalg.norm(corners[1] - corners[0]))
                c = corners[int(rng.integers(0, 4))]
                cv2.circle(
                    radiance,
                    (int(round(c[0])), int(round(c[1]))),
                    max(2, int(0.08 * side)),
                    float(rng.uniform(0.1, 0.4)),
                    -1,
                    cv2.LINE_AA,
                )
        light = lighting_field(width, height, effects.lighting, rng)
        img = to_uint8(apply_camera(radiance, effects, rng, light))
        gain = {}
        for i, (rv, tv) in truth.items():
            x, y = np.clip(np.rint(camera.project(np.zeros((1, 3)), rv, tv)[0]), 0, [width - 1, height - 1])
            gain[i] = float(light[int(y), int(x)])
        frames.append(TruthFrame(img, camera, dictionary, side_mm, truth, cluttered, gain))
    return frames


def clutter_frames(n: int, width: int = 1280, height: int = 720, seed: int = 99) -> list[np.ndarray]:
    """Cluttered frames with no marker at all, for counting false detections."""
    rng = np.random.default_rng(seed)
    effects = Effects(blur_sigma_px=0.9, noise_sigma=0.015, shot_noise=0.012, lighting=0.3)
    return [
        to_uint8(
            apply_camera(
                clutter_background(width, height, rng),
                effects,
                rng,
                lighting_field(width, height, effects.lighting, rng),
            )
        )
        for _ in range(n)
    ]


def plain_opencv(camera: CameraModel, dictionary: str, side_mm: float, refine: str = "none") -> Method:
    """The baseline a user would write: ArucoDetector + solvePnP(IPPE_SQUARE) per marker."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = OPENCV_REFINEMENTS[refine]
    det = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(dictionaries.info(dictionary).constant), params
    )
    obj = marker_object_points(side_mm)

    def method(image: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        corners, ids, _ = det.detectMarkers(image)
        out = []
        if ids is not None:
            for c, i in zip(corners, ids.ravel(), strict=True):
                _, rvec, tvec = cv2.solvePnP(
                    obj, c, camera.camera_matrix, camera.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                out.append((int(i), rvec.ravel(), tvec.ravel()))
        return out

    return method


@dataclass
class AccuracyStats:
    frames: int
    expected: int
    detected: int
    false_detections: int
    median_t_mm: float
    p90_t_mm: float
    median_rot_deg: float
    flips: int
    """Detections with a rotation error over 10°."""
    median_depth_bias_mm: float
    """Median signed error along the line of sight (+ = reads too far)."""

    @property
    def detection_rate(self) -> float:
        return self.detected / self.expected if self.expected else 1.0


def evaluate(method: Method, frames: list[TruthFrame]) -> AccuracyStats:
    t_err, r_err, depth = [], [], []
    expected = detected = false = 0
    for f in frames:
        expected += len(f.truth)
        for marker_id, rvec, tvec in method(f.image):
            if marker_id not in f.truth:
                false += 1
                continue
            detected += 1
            rv, tv = f.truth[marker_id]
            t_err.append(float(np.linalg.norm(tvec - tv)))
            depth.append(float(np.dot(tvec - tv, tv / np.linalg.norm(tv))))
            r_err.append(rotation_angle_deg(rvec_to_matrix(rvec), rvec_to_matrix(rv)))
    t = np.array(t_err) if t_err else np.array([np.nan])
    r = np.array(r_err) if r_err else np.array([np.nan])
    return AccuracyStats(
        len(frames),
        expected,
        detected,
        false,
        float(np.median(t)),
        float(np.percentile(t, 90)),
        float(np.median(r)),
        int(np.sum(r > 10.0)),
        float(np.median(depth)) if depth else float("nan"),
    )
