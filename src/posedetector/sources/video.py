"""A video file through OpenCV (FFmpeg backend)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.discovery import fourcc_to_str


class VideoFileSource(FrameSource):
    """Frames of a video file; ``settings.width/height/fps/fourcc`` are ignored (the file decides).

    Timestamps are ``index / fps`` of the file (its presentation time ``CAP_PROP_POS_MSEC`` when
    the file has no usable frame rate). With ``settings.realtime`` frames are paced at that rate.

    End of file ends iteration. When reading stops clearly before the frame count the container
    reports (more than 1 frame or 1 % short, the slack allowed for containers whose count is an
    estimate), the file is truncated or damaged and iteration raises
    ``SourceError("corrupt frame N in FILE ...")`` instead of silently ending early.
    """

    def __init__(self, path: str | Path, settings: CameraSettings | None = None) -> None:
        self.path = Path(path)
        self.settings = settings or CameraSettings(source=str(path))
        self._cap: Any = None
        self._info: SourceInfo | None = None
        self._fps: float | None = None
        self._count: int | None = None
        self._first: tuple[np.ndarray, float] | None = None

    @property
    def info(self) -> SourceInfo:
        if self._info is None:
            raise RuntimeError("video source is not open: call open() or use it in a 'with' block")
        return self._info

    def open(self) -> SourceInfo:
        if self._cap is not None:
            return self.info
        if not self.path.is_file():
            raise SourceError(f"video file {self.path} not found")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise SourceError(
                f"cannot read video {self.path}: not a video OpenCV can decode "
                "(corrupt, truncated or unsupported codec)"
            )
        fps = cap.get(cv2.CAP_PROP_FPS)
        self._fps = float(fps) if math.isfinite(fps) and 0 < fps <= 1000 else None
        count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self._count = int(count) if math.isfinite(count) and count > 0 else None
        ok, image = cap.read()
        if not ok or image is None:
            cap.release()
            raise SourceError(f"video {self.path} has no readable frames (corrupt or truncated?)")
        self._first = (image, self._timestamp(cap, 0))
        height, width = image.shape[:2]
        self._info = SourceInfo(
            description=f"video {self.path.name}",
            width=width,
            height=height,
            fps=self._fps,
            fourcc=fourcc_to_str(int(cap.get(cv2.CAP_PROP_FOURCC))) or None,
            extra={"path": str(self.path), "frame_count": self._count},
        )
        self._cap = cap
        return self._info

    def _timestamp(self, cap: Any, index: int) -> float:
        if self._fps:
            return index / self._fps
        return max(0.0, cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)

    def _ended_early(self, index: int) -> bool:
        if self._count is None:
            return False
        slack = max(1, self._count // 100)
        return index < self._count - slack

    def frames(self) -> Iterator[Frame]:
        if self._cap is None:
            self.open()
        realtime = bool(self.settings.realtime)
        start = time.monotonic()
        index = 0
        while self._cap is not None:
            if self._first is not None:
                (image, ts), self._first = self._first, None
            else:
                ok, image = self._cap.read()
                if not ok or image is None:
                    if self._ended_early(index):
                        raise SourceError(
                            f"corrupt frame {index} in {self.path}: the file reports {self._count} frames "
                            "but no more could be decoded (truncated or damaged file?)"
                        )
                    return
                ts = self._timestamp(self._cap, index)
            if realtime:
                delay = start + ts - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            yield Frame(image=image, index=index, timestamp_s=ts)
            index += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._first = None
