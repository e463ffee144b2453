"""A V4L2 (USB / built-in) camera through OpenCV."""

from __future__ import annotations

import errno
import math
import os
import sys
import time
import warnings
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np

from posedetector.errors import Hint, InputError, SourceError, SourceWarning
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.discovery import fourcc_to_str
from posedetector.sources.spec import SourceSpec

_LINUX = sys.platform.startswith("linux")
_LIST_CLI = "list cameras with 'posedetector cameras' (or try --source synthetic)"
_GROUP_HINT = "add yourself to the 'video' group (sudo usermod -aG video $USER, then log out and back in)"
LIST_HINT = Hint(_LIST_CLI, "")
"""The way out of a missing camera; the app's Camera screen is that list, so it adds nothing."""
BUSY_HINT = Hint(
    f"is it used by another program? If not, check permissions ({_GROUP_HINT}) or {_LIST_CLI}",
    f"is it used by another program? If not, check permissions ({_GROUP_HINT}) or choose another camera",
)
NO_FRAME_HINT = Hint(
    f"is it used by another program? Otherwise try another mode (--fourcc YUYV, a smaller --resolution) or "
    f"{_LIST_CLI}",
    "is it used by another program? Otherwise try another mode (a lower resolution) or choose another camera",
)
MODES_HINT = Hint(
    "see the modes with 'posedetector cameras'", "its modes are in the Camera screen's list", aside=True
)


def _open_capture(target: int | str, api: int) -> Any:
    """The one place that touches OpenCV's capture API (tests replace it with a fake camera)."""
    return cv2.VideoCapture(target, api)


def _preflight(device: str) -> None:
    """Turn missing / forbidden / busy device nodes into clear errors before OpenCV hides the cause."""
    try:
        fd = os.open(device, os.O_RDWR | os.O_NONBLOCK)
    except OSError as e:
        if e.errno in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            raise SourceError(f"camera {device} not found", hint=LIST_HINT) from None
        if e.errno in (errno.EACCES, errno.EPERM):
            raise SourceError(f"permission denied opening camera {device}: {_GROUP_HINT}") from None
        if e.errno == errno.EBUSY:
            raise SourceError(f"camera {device} is busy: is it used by another program?") from None
        raise SourceError(f"cannot open camera {device}: {e.strerror or e}") from None
    os.close(fd)


class CameraSource(FrameSource):
    """Camera ``N`` or ``/dev/videoN`` via ``cv2.CAP_V4L2`` (``CAP_ANY`` on other systems).

    The mode actually obtained is read back into :attr:`info` (with a warning when it differs from
    the request). Timestamps are seconds since :meth:`open`: the driver's buffer timestamp when it
    is on the monotonic clock (UVC cameras), else ``time.monotonic()`` right after the read.
    """

    READ_RETRIES = 3
    RETRY_DELAY_S = 0.05

    def __init__(self, settings: CameraSettings) -> None:
        self.settings = settings
        spec = SourceSpec.parse(settings.source)
        if spec.kind not in ("camera", "device"):
            raise InputError(f"not a camera: {spec} (use a camera index or /dev/videoN)")
        self._target: int | str = spec.path if spec.path is not None else spec.number
        self.device = spec.path or (f"/dev/video{spec.number}" if _LINUX else str(spec))
        self._cap: Any = None
        self._info: SourceInfo | None = None
        self._first: np.ndarray | None = None
        self._first_ts = 0.0
        self._t0 = 0.0

    @property
    def info(self) -> SourceInfo:
        if self._info is None:
            raise RuntimeError("camera source is not open: call open() or use it in a 'with' block")
        return self._info

    def open(self) -> SourceInfo:
        if self._cap is not None:
            return self.info
        if _LINUX:
            _preflight(self.device)
        cap = _open_capture(self._target, cv2.CAP_V4L2 if _LINUX else cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"could not open camera {self.device}", hint=BUSY_HINT)
        try:
            self._info = self._configure(cap)
        except BaseException:
            cap.release()
            raise
        self._cap = cap
        return self._info

    def _configure(self, cap: Any) -> SourceInfo:
        s = self.settings
        if s.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*s.fourcc))
        if s.width is not None and s.height is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, s.fps)
        self._t0 = time.monotonic()
        ok, image = cap.read()
        if not ok or image is None:
            raise SourceError(f"camera {self.device} opened but delivered no frame", hint=NO_FRAME_HINT)
        self._first, self._first_ts = image, self._timestamp(cap)
        height, width = image.shape[:2]
        fps = cap.get(cv2.CAP_PROP_FPS)
        fps_got = float(fps) if math.isfinite(fps) and fps > 0 else None
        fourcc_got = fourcc_to_str(int(cap.get(cv2.CAP_PROP_FOURCC))) or None
        self._warn_if_different(width, height, fps_got, fourcc_got)
        return SourceInfo(
            description=f"camera {self.device}",
            width=width,
            height=height,
            fps=fps_got,
            fourcc=fourcc_got,
            extra={"device": self.device, "backend": getattr(cap, "getBackendName", lambda: "")()},
        )

    def _warn_if_different(self, width: int, height: int, fps: float | None, fourcc: str | None) -> None:
        s = self.settings
        diffs = []
        if s.width is not None and (width, height) != (s.width, s.height):
            diffs.append(f"size {s.width}x{s.height} -> {width}x{height}")
        if s.fps is not None and (fps is None or abs(fps - s.fps) > 0.5):
            diffs.append(f"fps {s.fps:g} -> {'unknown' if fps is None else f'{fps:g}'}")
        if s.fourcc and fourcc and fourcc.upper() != s.fourcc.upper():
            diffs.append(f"format {s.fourcc} -> {fourcc}")
        if diffs:
            message = f"camera {self.device} does not support the requested mode: " + ", ".join(diffs)
            warnings.warn(SourceWarning(message, hint=MODES_HINT), stacklevel=3)

    def _timestamp(self, cap: Any) -> float:
        now = time.monotonic()
        pos = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        # V4L2 reports the kernel buffer time; trust it only when it is on our (monotonic) clock.
        t = pos if math.isfinite(pos) and 0.0 <= now - pos < 2.0 else now
        return max(0.0, t - self._t0)

    def frames(self) -> Iterator[Frame]:
        if self._cap is None:
            self.open()
        index = 0
        if self._first is not None:
            image, self._first = self._first, None
            yield Frame(image=image, index=index, timestamp_s=self._first_ts)
            index += 1
        while self._cap is not None:
            cap = self._cap
            for attempt in range(self.READ_RETRIES):
                ok, image = cap.read()
                if ok and image is not None:
                    break
                if attempt + 1 < self.READ_RETRIES:
                    time.sleep(self.RETRY_DELAY_S)
            else:
                raise SourceError(f"camera {self.device} stopped delivering frames (unplugged?)")
            yield Frame(image=image, index=index, timestamp_s=self._timestamp(cap))
            index += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._first = None
