"""The camera model and markers a live screen detects with: the synthetic camera's own, or the saved ones."""

from __future__ import annotations

from pathlib import Path

from posedetector.app.status import is_synthetic, tag_label
from posedetector.errors import CalibrationFileError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.io.settings_file import Settings
from posedetector.sources.base import FrameSource, SourceInfo


def camera_and_tags(
    settings: Settings, camera: CameraSettings, source: FrameSource, info: SourceInfo
) -> tuple[CameraModel, TagSettings, str]:
    """The camera model and markers for ``source``, and a line saying which; raises without a calibration."""
    hints = source.hints
    if is_synthetic(camera.source) and hints.camera_model is not None:
        tags = TagSettings(
            hints.dictionary or "DICT_6X6_250", hints.marker_mm or 50.0, dict(hints.marker_sizes_mm)
        )
        model = hints.camera_model.for_image_size(info.width, info.height)
        return model, tags, "calibration: exact (synthetic) · markers: the scene's"
    path = settings.calibration_for(camera.source)
    if not path:
        raise CalibrationFileError(f"no calibration for {camera.source}")
    model = load_calibration(path, (info.width, info.height)).for_image_size(info.width, info.height)
    return model, settings.tags, f"calibration: {Path(path).name} · markers: {tag_label(settings)}"
