"""The synthetic waving board as a frame source: ``synthetic-board`` or ``synthetic-board:SEED``.

Shows a chessboard or ChArUco board (:class:`~posedetector.sim.boards.WavingBoard`) in front of the
synthetic camera, so ``posedetector capture`` works on a machine without a camera; ``hints`` carry
the exact camera, and every frame's ``truth`` is a :class:`~posedetector.sim.boards.BoardTruth`.
Frames render only when their image is first read, so a consumer that skips frames (capture's
``--every``) does not pay for them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.markers.boards import BoardGeometry, ChessboardGeometry
from posedetector.sim.boards import WavingBoard
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import CharucoTarget, board_target
from posedetector.sources.base import Frame, RenderedSource, SceneHints, SourceInfo

PREFIX = "synthetic-board"


def is_board_source(spec: str) -> bool:
    s = spec.strip()
    return s == PREFIX or s.startswith(PREFIX + ":")


def parse_seed(spec: str) -> int:
    s = spec.strip()
    if s == PREFIX:
        return 0
    try:
        return int(s.split(":", 1)[1])
    except ValueError:
        raise SourceError(f"bad source {spec!r}: use '{PREFIX}' or '{PREFIX}:SEED'") from None


class _LazyFrame(Frame):
    """A :class:`Frame` whose image is rendered the first time it is read."""

    def __init__(
        self, render: Callable[[], np.ndarray], index: int, timestamp_s: float, truth: object
    ) -> None:
        self._render: Callable[[], np.ndarray] | None = render
        self._image: np.ndarray | None = None
        super().__init__(None, index, timestamp_s, None, truth)  # type: ignore[arg-type]

    @property  # type: ignore[override]
    def image(self) -> np.ndarray:
        if self._image is None and self._render is not None:
            self._image, self._render = self._render(), None
        return self._image  # type: ignore[return-value]

    @image.setter
    def image(self, value: np.ndarray | None) -> None:
        self._image = value


class SyntheticBoardSource(RenderedSource):
    """Plays a :class:`WavingBoard` forever (``target``: the board to show, default a 9x6 chessboard).

    ``--resolution`` / ``--fps`` change the mode (default 1280x720 at 30 fps); ``realtime`` paces frames.
    """

    def __init__(
        self, settings: CameraSettings, target: BoardGeometry | None = None, scene: WavingBoard | None = None
    ) -> None:
        self.settings = settings
        seed = parse_seed(settings.source)
        if scene is None:
            w, h = (settings.width, settings.height) if settings.width and settings.height else (1280, 720)
            scene = WavingBoard(
                board_target(target or ChessboardGeometry()),
                default_camera(w, h),
                fps=settings.fps or 30.0,
                seed=seed,
            )
        self.scene = scene
        t = scene.target
        charuco = isinstance(t, CharucoTarget)
        self.hints = SceneHints(
            camera_model=scene.camera,
            dictionary=t.dictionary if charuco else None,
            marker_mm=t.marker_mm if charuco else None,
        )
        kind = (
            f"ChArUco {t.squares_x}x{t.squares_y}"
            if isinstance(t, CharucoTarget)
            else f"chessboard {t.cols}x{t.rows}"
        )
        self._info = SourceInfo(
            f"synthetic waving {kind} (seed {seed})",
            scene.camera.width,
            scene.camera.height,
            scene.fps,
            None,
            {"camera_name": "synthetic"},
        )

    def frames(self) -> Iterator[Frame]:
        for index, t in self._paced(self.scene.fps, bool(self.settings.realtime)):
            yield _LazyFrame(lambda i=index: self.scene.render(i)[0], index, t, self.scene.truth(index))
