"""One interface for every frame source: cameras, files, folders, the Pi camera and the synthetic camera."""

from __future__ import annotations

import abc
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posedetector.geometry.camera_model import CameraModel


@dataclass
class Frame:
    """One image from a source.

    ``image`` is BGR uint8 (H, W, 3) or gray (H, W); ``timestamp_s`` is seconds since the source
    started (capture time for cameras, presentation time for files); ``name`` is the file name
    for image-folder sources; ``truth`` carries ground truth for synthetic frames.
    """

    image: np.ndarray
    index: int
    timestamp_s: float
    name: str | None = None
    truth: Any = None


@dataclass
class SourceInfo:
    """What a source actually delivers (not what was asked for)."""

    description: str
    width: int
    height: int
    fps: float | None = None
    fourcc: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SceneHints:
    """What a source knows about what it shows: the synthetic camera knows everything."""

    camera_model: CameraModel | None = None
    dictionary: str | None = None
    marker_mm: float | None = None
    marker_sizes_mm: dict[int, float] = field(default_factory=dict)


class FrameSource(abc.ABC):
    """A source of frames; use as a context manager so the device is always released.

    ``open()`` raises :class:`~posedetector.errors.SourceError` with a clear message when the
    source cannot be opened; iteration raises it when a source fails mid-run (camera unplugged,
    corrupt video frame) and simply ends at the end of a file or folder.
    """

    hints: SceneHints = SceneHints()

    @abc.abstractmethod
    def open(self) -> SourceInfo: ...

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @property
    @abc.abstractmethod
    def info(self) -> SourceInfo: ...

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()


class RenderedSource(FrameSource):
    """Base of the synthetic sources: nothing to open or release; frames paced at their fps if asked."""

    _info: SourceInfo
    _open: bool = False

    def open(self) -> SourceInfo:
        self._open = True
        return self._info

    @property
    def info(self) -> SourceInfo:
        return self._info

    def close(self) -> None:
        self._open = False

    def _paced(self, fps: float, realtime: bool) -> Iterator[tuple[int, float]]:
        """(index, t s) of frames 0, 1, … while open; with ``realtime``, each when it is due."""
        if not self._open:
            self.open()
        start = time.monotonic()
        index = 0
        while self._open:
            t = index / fps
            if realtime:
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            yield index, t
            index += 1
