"""Preview overlays of poses: each marker's outline, corner 0, axes and id; the follow target's cross."""

from __future__ import annotations

import numpy as np

from posedetector.app.follow_session import FollowFrame
from posedetector.app.live import Processed
from posedetector.geometry.camera_model import CameraModel
from posedetector.pantilt.controller import ControllerConfig
from posedetector.pipeline import FrameResult
from posedetector.tui.widgets.preview import BGR, Overlay

AXIS_COLOURS: tuple[BGR, BGR, BGR] = ((0, 0, 255), (0, 255, 0), (255, 0, 0))
"""x red, y green, z blue (BGR), as :func:`posedetector.app.overlay.annotate` draws them."""


def pose_overlay(result: FrameResult, camera: CameraModel, axis_fraction: float = 0.6) -> Overlay:
    """What :func:`~posedetector.app.overlay.annotate` draws (outline, corner 0, axes, id) as an overlay."""
    overlay = Overlay()
    for m in result.markers:
        overlay.lines.append((m.corners_px, (0, 255, 0), True))
        axis = m.side_mm * axis_fraction
        ends = camera.project(
            np.array([[0, 0, 0], [axis, 0, 0], [0, axis, 0], [0, 0, axis]], float), m.rvec, m.tvec_mm
        )
        for i, colour in enumerate(AXIS_COLOURS):
            overlay.lines.append((ends[[0, i + 1]], colour, False))
        overlay.dots.append((float(m.corners_px[0, 0]), float(m.corners_px[0, 1]), (0, 0, 255)))
        x, y = m.corners_px.min(axis=0)
        overlay.labels.append((float(x), float(y), f" {m.marker_id} "))
    return overlay


def target_cross(camera: CameraModel, x: float, y: float, z: float, size_px: float = 14.0) -> list:
    """Two lines crossing where a point (x, y, z) of the camera frame (mm) shows in the image (px)."""
    u, v = camera.project(np.array([[x, y, max(z, 1.0)]]), np.zeros(3), np.zeros(3))[0]
    colour = (0, 255, 255)
    return [
        (np.array([[u - size_px, v], [u + size_px, v]]), colour, False),
        (np.array([[u, v - size_px], [u, v + size_px]]), colour, False),
    ]


class FollowDisplay:
    """Worker side: the picture of the frame the controller used, with the marker and the target drawn."""

    def __init__(self, camera: CameraModel, target: ControllerConfig) -> None:
        self.camera = camera
        self.target = target

    def __call__(self, frame: FollowFrame) -> Processed:  # type: ignore[override]
        step = frame.step
        assert step is not None
        overlay = pose_overlay(step.result, self.camera)
        t = self.target
        followed = next((m for m in step.result.markers if m.marker_id == step.follow_id), None)
        depth = float(followed.tvec_mm[2]) if followed is not None else (t.target_z_mm or 0.0)
        overlay.lines.extend(target_cross(self.camera, t.target_x_mm, t.target_y_mm, depth))
        return Processed(frame.image, step, overlay)
