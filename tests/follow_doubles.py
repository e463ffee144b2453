"""Test doubles for the follow loop (not shipped: production ``sim`` imports neither pipeline nor pose).

:class:`GeometricPipeline` is an honest fast path for long closed-loop runs: it projects the true corners
through the same camera model, adds corner noise and solves the pose with the same solver, skipping only
the pixels and the detector.
"""

from __future__ import annotations

import time

import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import rvec_to_matrix
from posedetector.markers.boards import marker_object_points
from posedetector.pantilt.sim.scene import MountTruth
from posedetector.pipeline import FrameResult
from posedetector.pose.single import MarkerPose, solve_marker_pose
from posedetector.sources.base import Frame


class GeometricPipeline:
    """Poses from projected true corners plus noise, through the real solver: no pixels, no detector.

    A marker counts as seen when all four corners fall inside the image with a margin and its
    side spans at least ``min_side_px``; corners get Gaussian noise of ``noise_px``.
    """

    def __init__(
        self,
        camera: CameraModel,
        dictionary: str,
        side_mm: float,
        noise_px: float = 0.05,
        margin_px: float = 3.0,
        min_side_px: float = 12.0,
        seed: int = 0,
    ) -> None:
        self.camera = camera
        self.dictionary = dictionary
        self.side_mm = side_mm
        self.noise_px = noise_px
        self.margin_px = margin_px
        self.min_side_px = min_side_px
        self._rng = np.random.default_rng(seed)

    def process(self, frame: Frame) -> FrameResult:
        t0 = time.perf_counter()
        truth: MountTruth = frame.truth
        poses = []
        obj = marker_object_points(self.side_mm)
        w, h = self.camera.image_size
        for marker_id, (rvec, tvec) in sorted(truth.markers.items()):
            r = rvec_to_matrix(rvec)
            if np.any((obj @ r.T + tvec)[:, 2] <= 1.0):
                continue
            px = self.camera.project(obj, rvec, tvec)
            m = self.margin_px
            if (
                np.any(px[:, 0] < m)
                or np.any(px[:, 0] > w - 1 - m)
                or np.any(px[:, 1] < m)
                or np.any(px[:, 1] > h - 1 - m)
            ):
                continue
            if np.min(np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1)) < self.min_side_px:
                continue
            px = px + self._rng.normal(0.0, self.noise_px, px.shape)
            rv, tv, err = solve_marker_pose(px, self.side_mm, self.camera)
            poses.append(MarkerPose(marker_id, self.dictionary, self.side_mm, px, rv, tv, err))
        return FrameResult(frame, poses, (time.perf_counter() - t0) * 1000.0)
