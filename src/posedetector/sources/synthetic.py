"""The synthetic camera: a rendered scene played as a frame source, with exact hints and ground truth."""

from __future__ import annotations

from collections.abc import Iterator

from posedetector.io.settings import CameraSettings
from posedetector.sim.scene import MarkerScene, default_scene
from posedetector.sources.base import Frame, RenderedSource, SceneHints, SourceInfo
from posedetector.sources.spec import SourceSpec


class SyntheticSource(RenderedSource):
    """Plays :func:`~posedetector.sim.scene.default_scene` (or a given scene) forever.

    ``synthetic`` or ``synthetic:SEED``; ``--resolution``/``--fps`` change the mode. With
    ``realtime`` the frames are paced at the scene's fps, as a camera would deliver them.
    """

    def __init__(self, settings: CameraSettings, scene: MarkerScene | None = None) -> None:
        self.settings = settings
        seed = SourceSpec.parse(settings.source).number
        if scene is None:
            w, h = (settings.width, settings.height) if settings.width else (1280, 720)
            scene = default_scene(w, h, settings.fps or 30.0, seed)
        self.scene = scene
        self.hints = SceneHints(scene.camera, scene.dictionary, 50.0, scene.marker_sizes_mm)
        self._info = SourceInfo(
            f"synthetic camera (seed {seed})", scene.camera.width, scene.camera.height, scene.fps, None
        )

    def frames(self) -> Iterator[Frame]:
        for index, t in self._paced(self.scene.fps, bool(self.settings.realtime)):
            image, truth = self.scene.render(index)
            yield Frame(image, index, t, truth=truth)
