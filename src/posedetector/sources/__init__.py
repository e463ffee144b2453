"""Frame sources. :func:`make_source` picks one from a ``--source`` string."""

from __future__ import annotations

from pathlib import Path

from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SceneHints, SourceInfo

__all__ = ["Frame", "FrameSource", "SceneHints", "SourceInfo", "make_source"]


def make_source(settings: CameraSettings) -> FrameSource:
    """Build (not open) the source named by ``settings.source``.

    ``synthetic`` · ``synthetic-board`` (a waving calibration board) · ``picamera2[:N]`` ·
    a camera index ``0`` or ``/dev/videoN`` · a folder of images · a video file.
    """
    spec = settings.source.strip()
    if spec == "synthetic-board" or spec.startswith("synthetic-board:"):
        from posedetector.sources.synthetic_board import SyntheticBoardSource

        return SyntheticBoardSource(settings)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        from posedetector.sources.synthetic import SyntheticSource

        return SyntheticSource(settings)
    if spec == "picamera2" or spec.startswith("picamera2:"):
        from posedetector.sources.picamera import PiCameraSource

        return PiCameraSource(settings)
    if spec.isdigit() or spec.startswith("/dev/video"):
        from posedetector.sources.camera import CameraSource

        return CameraSource(settings)
    path = Path(spec).expanduser()
    if path.is_dir():
        from posedetector.sources.images import ImageFolderSource

        return ImageFolderSource(path, settings)
    if path.is_file():
        from posedetector.sources.video import VideoFileSource

        return VideoFileSource(path, settings)
    raise SourceError(
        f"source {spec!r} not found: use 'synthetic', a camera index (0), /dev/videoN, 'picamera2', "
        "a video file or a folder of images (list cameras with 'posedetector cameras')"
    )
