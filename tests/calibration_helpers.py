"""Calibration files for tests: a plain pinhole camera written as OpenCV FileStorage."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def pinhole_calibration(path: Path, width: int, height: int, focal_px: float = 600.0) -> Path:
    """An OpenCV FileStorage file at ``path``: ``focal_px``, centred, no distortion; returns ``path``."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", width)
    fs.write("image_height", height)
    fs.write("camera_matrix", np.array([[focal_px, 0, width / 2], [0, focal_px, height / 2], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    return path
