"""A folder of still images, played as a video."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FPS = 30.0


def natural_key(name: str) -> tuple[object, ...]:
    """Sort key where digit runs compare as numbers: ``img_2`` < ``img_10``; ties broken by the exact name."""
    parts = re.split(r"(\d+)", name.casefold())
    # re.split with a group alternates text/number, so text and int never meet at the same position.
    return (*(int(p) if i % 2 else p for i, p in enumerate(parts)), name)


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder`` (not recursive, hidden files skipped), in natural order."""
    files = [
        p
        for p in folder.iterdir()
        if p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".") and p.is_file()
    ]
    return sorted(files, key=lambda p: natural_key(p.name))


def read_image(path: Path) -> np.ndarray:
    """BGR uint8 image, or :class:`SourceError` naming the file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise SourceError(f"cannot read image {path}: {e.strerror or e}") from None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise SourceError(f"cannot decode image {path}: the file is corrupt or not a {path.suffix} image")
    return image


class ImageFolderSource(FrameSource):
    """Every image in a folder (``IMAGE_EXTENSIONS``, case-insensitive), sorted naturally by file name.

    Each frame has ``name`` = the file name and ``timestamp_s = index / fps`` (``settings.fps`` or
    30). All images must have the size of the first; a corrupt image or a different size raises
    :class:`SourceError` naming the file when iteration reaches it. ``settings.realtime`` paces
    frames at ``fps``.
    """

    def __init__(self, path: str | Path, settings: CameraSettings | None = None) -> None:
        self.path = Path(path)
        self.settings = settings or CameraSettings(source=str(path))
        self.fps = float(self.settings.fps or DEFAULT_FPS)
        self.files: list[Path] = []
        self._info: SourceInfo | None = None
        self._first: np.ndarray | None = None

    @property
    def info(self) -> SourceInfo:
        if self._info is None:
            raise RuntimeError("image folder source is not open: call open() or use it in a 'with' block")
        return self._info

    def open(self) -> SourceInfo:
        if not self.path.is_dir():
            raise SourceError(f"image folder {self.path} not found")
        files = list_images(self.path)
        if not files:
            raise SourceError(
                f"no images in folder {self.path}: accepted extensions are "
                + ", ".join(IMAGE_EXTENSIONS)
                + " (any case)"
            )
        self._first = read_image(files[0])
        self.files = files
        height, width = self._first.shape[:2]
        self._info = SourceInfo(
            description=f"image folder {self.path} ({len(files)} images)",
            width=width,
            height=height,
            fps=self.fps,
            extra={"path": str(self.path), "count": len(files)},
        )
        return self._info

    def frames(self) -> Iterator[Frame]:
        if self._info is None:
            self.open()
        info = self.info
        start = time.monotonic()
        for index, path in enumerate(self.files):
            if index == 0 and self._first is not None:
                image, self._first = self._first, None
            else:
                image = read_image(path)
            height, width = image.shape[:2]
            if (width, height) != (info.width, info.height):
                raise SourceError(
                    f"image {path} is {width}x{height} but {self.files[0].name} is "
                    f"{info.width}x{info.height}: all images in a folder must have the same size"
                )
            ts = index / self.fps
            if self.settings.realtime:
                delay = start + ts - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            yield Frame(image=image, index=index, timestamp_s=ts, name=path.name)

    def close(self) -> None:
        self._first = None
