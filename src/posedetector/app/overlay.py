"""Overlays for previews and screenshots: marker outlines, ids and axes."""

from __future__ import annotations

import cv2
import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.pipeline import FrameResult


def annotate(
    image: np.ndarray, result: FrameResult, camera: CameraModel, axis_fraction: float = 0.6
) -> np.ndarray:
    """A BGR copy of ``image`` with each marker's outline, id, axes (x red, y green, z blue) and distance."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    scale = max(1, round(out.shape[1] / 640))
    for m in result.markers:
        pts = m.corners_px.reshape(-1, 1, 2).astype(np.float32)
        cv2.polylines(out, [np.round(pts).astype(np.int32)], True, (0, 255, 0), scale, cv2.LINE_AA)
        cv2.circle(out, tuple(np.round(m.corners_px[0]).astype(int)), 3 * scale, (0, 0, 255), -1, cv2.LINE_AA)
        cv2.drawFrameAxes(
            out, camera.camera_matrix, camera.dist_coeffs, m.rvec, m.tvec_mm, m.side_mm * axis_fraction, scale
        )
        label = f"id {m.marker_id}  z {m.tvec_mm[2]:.0f} mm"
        org = tuple(np.round(m.corners_px.min(axis=0) - [0, 8 * scale]).astype(int))
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, (0, 0, 0), 3 * scale, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, (0, 255, 255), scale, cv2.LINE_AA)
    return out
