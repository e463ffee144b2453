"""A Raspberry Pi CSI camera through Picamera2 (libcamera)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np

from posedetector.errors import Hint, InputError, SourceError
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.spec import SourceSpec

NOT_INSTALLED = (
    "Picamera2 is not installed: on Raspberry Pi OS run 'sudo apt install python3-picamera2' and create "
    "the virtualenv with --system-site-packages (make VENV_FLAGS=--system-site-packages ...)"
)
NO_PI_CAMERA_HINT = Hint(
    "check the ribbon cable and that 'rpicam-hello --list-cameras' lists it (or try --source synthetic)",
    "check the ribbon cable and that 'rpicam-hello --list-cameras' lists it (or choose the synthetic camera)",
)
DEFAULT_SIZE = (1280, 720)
# "RGB888" in libcamera terms is B,G,R byte order in memory: exactly OpenCV's BGR.
PIXEL_FORMAT = "RGB888"


class PiCameraSource(FrameSource):
    """Camera ``N`` of ``Picamera2.global_camera_info()`` in a video configuration, BGR frames.

    Picamera2 is imported only in :meth:`open`. Size defaults to 1280x720; ``settings.fps`` sets
    ``FrameDurationLimits``. Timestamps come from the ``SensorTimestamp`` metadata (ns) relative to
    the first frame, falling back to ``time.monotonic()`` when it is missing.
    """

    def __init__(self, settings: CameraSettings) -> None:
        self.settings = settings
        spec = SourceSpec.parse(settings.source)
        if spec.kind != "picamera2":
            raise InputError(f"not a Pi camera: {spec} (use picamera2 or picamera2:N)")
        self.number = spec.number
        """The camera's number in ``Picamera2.global_camera_info()`` (``picamera2:N``, default 0)."""
        self._cam: Any = None
        self._info: SourceInfo | None = None
        self._first: tuple[np.ndarray, float] | None = None
        self._t0_ns: int | None = None
        self._t0 = 0.0

    @property
    def info(self) -> SourceInfo:
        if self._info is None:
            raise RuntimeError("Pi camera source is not open: call open() or use it in a 'with' block")
        return self._info

    def open(self) -> SourceInfo:
        if self._cam is not None:
            return self.info
        try:
            from picamera2 import Picamera2  # type: ignore[import-not-found]
        except ImportError:
            raise SourceError(NOT_INSTALLED) from None
        cameras = Picamera2.global_camera_info()
        if not cameras:
            raise SourceError("no Raspberry Pi camera detected", hint=NO_PI_CAMERA_HINT)
        if self.number >= len(cameras):
            numbers = "picamera2:0" + (f"..picamera2:{len(cameras) - 1}" if len(cameras) > 1 else "")
            raise SourceError(
                f"no Pi camera {self.number}: {len(cameras)} found",
                hint=Hint(
                    f"use {numbers}; list them with 'posedetector cameras'",
                    f"use {numbers}; the Camera screen lists them",
                    aside=True,
                ),
            )
        try:
            cam = Picamera2(self.number)
        except Exception as e:  # noqa: BLE001 - libcamera raises RuntimeError/IndexError/...
            raise SourceError(
                f"cannot open Pi camera {self.number}: {e} (is it used by another program, such as rpicam-*?)"
            ) from None
        try:
            self._info = self._start(cam)
        except BaseException:
            cam.close()
            raise
        self._cam = cam
        return self._info

    def _start(self, cam: Any) -> SourceInfo:
        s = self.settings
        size = (s.width, s.height) if s.width is not None and s.height is not None else DEFAULT_SIZE
        controls: dict[str, Any] = {}
        if s.fps is not None:
            frame_us = round(1e6 / s.fps)
            controls["FrameDurationLimits"] = (frame_us, frame_us)
        try:
            config = cam.create_video_configuration(
                main={"size": size, "format": PIXEL_FORMAT}, controls=controls
            )
            cam.configure(config)
            cam.start()
        except Exception as e:  # noqa: BLE001
            raise SourceError(
                f"cannot configure Pi camera {self.number} for {size[0]}x{size[1]}: {e}"
            ) from None
        self._t0 = time.monotonic()
        image, metadata = self._capture(cam)
        self._first = (image, self._timestamp(metadata))
        height, width = image.shape[:2]
        duration_us = metadata.get("FrameDuration")
        fps = round(1e6 / duration_us, 3) if duration_us else None
        diffs = []
        if (width, height) != tuple(size):
            diffs.append(f"size {size[0]}x{size[1]} -> {width}x{height}")
        if s.fps is not None and fps is not None and abs(fps - s.fps) > 0.5:
            diffs.append(f"fps {s.fps:g} -> {fps:g}")
        if diffs:
            msg = f"Pi camera {self.number} adjusted the requested mode: " + ", ".join(diffs)
            warnings.warn(msg, stacklevel=3)
        model = _model(cam)
        return SourceInfo(
            description=f"Pi camera {self.number} ({model})",
            width=width,
            height=height,
            fps=fps,
            fourcc=None,
            extra={"format": PIXEL_FORMAT, "model": model},
        )

    def _capture(self, cam: Any) -> tuple[np.ndarray, dict[str, Any]]:
        try:
            request = cam.capture_request()
        except Exception as e:  # noqa: BLE001
            raise SourceError(f"Pi camera {self.number} stopped delivering frames: {e}") from None
        try:
            image = request.make_array("main")
            metadata = dict(request.get_metadata())
        finally:
            request.release()
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[:, :, :3]
        return np.ascontiguousarray(image), metadata

    def _timestamp(self, metadata: dict[str, Any]) -> float:
        ns = metadata.get("SensorTimestamp")
        if isinstance(ns, int) and ns > 0:
            if self._t0_ns is None:
                self._t0_ns = ns
            return (ns - self._t0_ns) / 1e9
        return time.monotonic() - self._t0

    def frames(self) -> Iterator[Frame]:
        if self._cam is None:
            self.open()
        index = 0
        while self._cam is not None:
            if self._first is not None:
                (image, ts), self._first = self._first, None
            else:
                image, metadata = self._capture(self._cam)
                ts = self._timestamp(metadata)
            yield Frame(image=image, index=index, timestamp_s=ts)
            index += 1

    def close(self) -> None:
        cam, self._cam = self._cam, None
        self._first = None
        if cam is not None:
            try:
                cam.stop()
            finally:
                cam.close()


def _model(cam: Any) -> str:
    """Sensor model name (e.g. ``imx708``) of an open camera, or ``unknown``."""
    props = getattr(cam, "camera_properties", None) or {}
    return str(props.get("Model", "unknown"))
