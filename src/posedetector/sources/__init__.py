"""Frame sources. :func:`make_source` picks one from a ``--source`` string (see :mod:`.spec`)."""

from __future__ import annotations

from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SceneHints, SourceInfo
from posedetector.sources.spec import SourceSpec

__all__ = ["Frame", "FrameSource", "SceneHints", "SourceInfo", "SourceSpec", "make_source"]


def make_source(settings: CameraSettings) -> FrameSource:
    """Build (not open) the source named by ``settings.source``.

    ``synthetic`` · ``synthetic-board`` (a waving calibration board) · ``picamera2[:N]`` ·
    a camera index ``0`` or ``/dev/videoN`` · a folder of images · a video file.
    Raises what :meth:`SourceSpec.parse` raises.
    """
    spec = SourceSpec.parse(settings.source)
    if spec.kind == "synthetic-board":
        from posedetector.sources.synthetic_board import SyntheticBoardSource

        return SyntheticBoardSource(settings)
    if spec.kind == "synthetic":
        from posedetector.sources.synthetic import SyntheticSource

        return SyntheticSource(settings)
    if spec.kind == "picamera2":
        from posedetector.sources.picamera import PiCameraSource

        return PiCameraSource(settings)
    if spec.kind in ("camera", "device"):
        from posedetector.sources.camera import CameraSource

        return CameraSource(settings)
    assert spec.file is not None
    if spec.kind == "images":
        from posedetector.sources.images import ImageFolderSource

        return ImageFolderSource(spec.file, settings)
    from posedetector.sources.video import VideoFileSource

    return VideoFileSource(spec.file, settings)
