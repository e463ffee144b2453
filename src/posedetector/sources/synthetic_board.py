"""The synthetic waving board as a frame source: ``synthetic-board`` or ``synthetic-board:SEED``.

Shows a chessboard or ChArUco board (:class:`~posedetector.sim.boards.WavingBoard`) in front of the
synthetic camera, so ``posedetector capture`` works on a machine without a camera; ``hints`` carry
the exact camera, and every frame's ``truth`` is a :class:`~posedetector.sim.boards.BoardTruth`.
Frames render only when their image is first read, so a consumer that skips frames (capture's
``--every``) does not pay for them. :class:`WavingBoardSource` is the synthetic camera showing a given
board, timed by another source (the Calibrate screen's live picture).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np

from posedetector.io.settings import CameraSettings
from posedetector.markers.boards import BoardGeometry, ChessboardGeometry
from posedetector.sim.boards import WavingBoard
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import CharucoTarget, board_target
from posedetector.sources.base import Frame, FrameSource, RenderedSource, SceneHints, SourceInfo
from posedetector.sources.spec import SYNTHETIC_BOARD, SourceSpec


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
        seed = SourceSpec.parse(settings.source).number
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


class WavingBoardSource(FrameSource):
    """The synthetic camera ``camera`` (``synthetic`` or ``synthetic:SEED``) showing ``target``, waved.

    The board is :class:`SyntheticBoardSource`'s (the camera's exact model at the chosen size, default
    640x480 at 30 fps). Its timing comes from ``factory``'s source for ``camera``, opened at
    :data:`CLOCK_SIZE` so that rendering it costs nothing: that source decides the frame rate and when
    the frames end, and each of its frames shows the board at its timestamp (no ``truth``).
    """

    CLOCK_SIZE = (16, 16)

    def __init__(
        self, camera: CameraSettings, target: BoardGeometry, factory: Callable[[CameraSettings], FrameSource]
    ) -> None:
        seed = SourceSpec.parse(camera.source).number  # the marker camera's seed seeds the board
        board_camera = CameraSettings(
            str(SourceSpec(SYNTHETIC_BOARD, seed=seed)),
            camera.width or 640,
            camera.height or 480,
            camera.fps or 30.0,
        )
        self.board = SyntheticBoardSource(board_camera, target)
        self.hints = self.board.hints
        w, h = self.CLOCK_SIZE
        self.clock = factory(dataclasses.replace(camera, width=w, height=h))
        self._info: SourceInfo | None = None

    def open(self) -> SourceInfo:
        clock = self.clock.open()
        try:
            board = self.board.open()
        except BaseException:
            self.clock.close()  # the camera behind the clock is opened only once; let it go
            raise
        self._info = dataclasses.replace(board, fps=clock.fps or board.fps)
        return self._info

    @property
    def info(self) -> SourceInfo:
        return self._info or self.board.info

    def frames(self) -> Iterator[Frame]:
        scene = self.board.scene
        for f in self.clock.frames():
            board_index = round(f.timestamp_s * scene.fps)
            yield _LazyFrame(lambda i=board_index: scene.render(i)[0], f.index, f.timestamp_s, None)

    def close(self) -> None:
        try:
            self.clock.close()
        finally:
            self.board.close()
