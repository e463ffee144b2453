"""The camera model and the markers a live source is detected with: one resolution for the CLI and the app.

- The camera model: a calibration file, or the exact model a synthetic source knows
  (:attr:`~posedetector.sources.base.SceneHints.camera_model`). The command line takes ``--calib`` first;
  the app takes the synthetic camera's exact model first and otherwise the calibration saved for the
  camera (:meth:`~posedetector.io.settings_file.Settings.calibration_for`).
- The markers: the values given (flags) win; the source's hints fill what they leave open (the synthetic
  scene's dictionary and sizes); then the defaults (``DICT_6X6_250``, 50 mm).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from posedetector.app.status import tag_label
from posedetector.errors import CalibrationFileError, Hint
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.io.settings_file import Settings
from posedetector.sources.base import FrameSource, SceneHints, SourceInfo
from posedetector.sources.spec import is_synthetic

DEFAULT_DICTIONARY = "DICT_6X6_250"
DEFAULT_MARKER_MM = 50.0

NO_CALIBRATION_HINT = Hint(
    "give --calib FILE (make one with 'posedetector calibrate'), or try --source synthetic",
    "give --calib FILE (make one in the Calibrate screen), or try the synthetic camera",
)


def marker_settings(
    hints: SceneHints,
    dictionary: str | None = None,
    marker_mm: float | None = None,
    marker_sizes_mm: Mapping[int, float] | None = None,
) -> TagSettings:
    """The markers to look for: given values win, ``hints`` fill the rest, then the defaults.

    ``dictionary`` must already be OpenCV's canonical name. The hints' per-id sizes describe the scene's
    own markers, so they apply only while neither the dictionary nor ``marker_mm`` says otherwise; the
    given ``marker_sizes_mm`` (id -> side, mm) are added over them. Raises :class:`InputError` for
    sizes out of range or ids outside the dictionary.
    """
    name = dictionary or hints.dictionary or DEFAULT_DICTIONARY
    side_mm = marker_mm if marker_mm is not None else (hints.marker_mm or DEFAULT_MARKER_MM)
    use_hints = marker_mm is None and name == hints.dictionary
    sizes = dict(hints.marker_sizes_mm) if use_hints else {}
    sizes.update(marker_sizes_mm or {})
    return TagSettings(name, side_mm, sizes)


def file_model(path: str | os.PathLike[str], info: SourceInfo) -> CameraModel:
    """The calibration in ``path`` for ``info``'s frames (whose size is assumed when the file has none).

    Raises :class:`CalibrationFileError` (one line naming the file).
    """
    return load_calibration(path, image_size=(info.width, info.height))


def camera_model(calib: str | os.PathLike[str] | None, source: FrameSource) -> CameraModel:
    """The command line's camera model: ``calib``'s file, else the one the source knows (synthetic cameras).

    ``source`` must be open. Raises :class:`CalibrationFileError`, with a hint, when there is neither.
    """
    info = source.info
    if calib:
        return file_model(calib, info)
    if source.hints.camera_model is not None:
        return source.hints.camera_model
    raise CalibrationFileError(f"no calibration for {info.description}", hint=NO_CALIBRATION_HINT)


def camera_and_tags(
    settings: Settings, camera: CameraSettings, source: FrameSource, info: SourceInfo
) -> tuple[CameraModel, TagSettings, str]:
    """The app's camera model (at ``info``'s size) and markers for ``source``, and a line saying which.

    The synthetic camera: its exact model and its scene's markers. Any other camera: the calibration
    saved for ``camera.source`` and the markers of ``settings``. Raises :class:`CalibrationFileError`
    when there is no saved calibration or it cannot be used at this size.
    """
    hints = source.hints
    if is_synthetic(camera.source) and hints.camera_model is not None:
        model = hints.camera_model.for_image_size(info.width, info.height)
        return model, marker_settings(hints), "calibration: exact (synthetic) · markers: the scene's"
    path = settings.calibration_for(camera.source)
    if not path:
        raise CalibrationFileError(f"no calibration for {camera.source}")
    model = file_model(path, info).for_image_size(info.width, info.height)
    return model, settings.tags, f"calibration: {Path(path).name} · markers: {tag_label(settings)}"
