"""Helpers for the TUI tests: the real app, with a paced synthetic camera and sources that log open/close.

The synthetic camera is paced at a few frames per second here: ``pilot.press`` waits for the process
to go idle, and an unthrottled stream makes every key press take seconds.
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from posedetector.app.status import is_synthetic
from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import (
    LoadedSettings,
    Settings,
    SettingsStore,
    load_settings,
    save_settings,
)
from posedetector.sources import make_source
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.discovery import CameraInfo, CameraMode, synthetic_camera
from posedetector.tui.app import PoseDetectorApp

TEST_FPS = 6.0
FAKE_CAMERA = CameraInfo(
    0, "/dev/video9", "Test Webcam C999", "uvcvideo", "usb-test", [CameraMode("MJPG", 1280, 720, [30.0])]
)


class SourceLog:
    """Counts the sources the app opened and closed (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.opened = 0
        self.closed = 0
        self.requested: list[CameraSettings] = []

    def open_now(self) -> int:
        with self._lock:
            return self.opened - self.closed

    def note(self, what: str) -> None:
        with self._lock:
            setattr(self, what, getattr(self, what) + 1)


class LoggedSource(FrameSource):
    """Wraps a source: logs open/close and optionally stops after ``max_frames``."""

    def __init__(self, inner: FrameSource, log: SourceLog, max_frames: int | None) -> None:
        self.inner = inner
        self.log = log
        self.max_frames = max_frames
        self.hints = inner.hints
        self._closed = False

    def open(self) -> SourceInfo:
        info = self.inner.open()
        self.log.note("opened")
        return info

    @property
    def info(self) -> SourceInfo:
        return self.inner.info

    def frames(self) -> Iterator[Frame]:
        for n, frame in enumerate(self.inner.frames()):
            if self.max_frames is not None and n >= self.max_frames:
                return
            yield frame

    def close(self) -> None:
        self.inner.close()
        if not self._closed:
            self._closed = True
            self.log.note("closed")


def source_factory(
    log: SourceLog, max_frames: int | None = None, real_cameras: bool = False
) -> Callable[[CameraSettings], FrameSource]:
    """Synthetic sources paced at TEST_FPS; any other source fails as an unplugged camera would
    (``real_cameras``: is opened for real, so a missing device fails with the core's own error)."""

    def factory(camera: CameraSettings) -> FrameSource:
        log.requested.append(camera)
        if real_cameras and not is_synthetic(camera.source):
            return LoggedSource(make_source(camera), log, max_frames)
        if not is_synthetic(camera.source):
            raise SourceError(f"cannot open camera {camera.source}: not connected")
        paced = dataclasses.replace(camera, fps=TEST_FPS, realtime=True)
        return LoggedSource(make_source(paced), log, max_frames)

    return factory


def make_test_app(
    settings_path: Path,
    settings: Settings | None = None,
    *,
    max_frames: int | None = None,
    cameras: list[CameraInfo] | None = None,
    session_camera: CameraSettings | None = None,
    real_cameras: bool = False,
) -> tuple[PoseDetectorApp, SourceLog]:
    """The real app on a settings file in a temporary folder (``settings`` is written there first).

    ``real_cameras``: cameras are opened for real instead of failing as unplugged (see ``source_factory``).
    """
    if settings is not None:
        save_settings(settings, settings_path)
    loaded: LoadedSettings = load_settings(settings_path)
    log = SourceLog()
    cams = cameras if cameras is not None else [synthetic_camera()]
    app = PoseDetectorApp(
        SettingsStore(loaded),
        source_factory=source_factory(log, max_frames, real_cameras),
        discover=lambda: list(cams),
        session_camera=session_camera,
    )
    return app, log


async def wait_for(pilot, condition: Callable[[], object], timeout_s: float = 15.0, what: str = "") -> None:  # noqa: ANN001
    """Let the app run until ``condition()`` is true."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what or condition}")
        await asyncio.sleep(0.05)
        await pilot.pause()


def temp_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A settings file in an empty temporary working folder (tags and recordings land there too)."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "config" / "settings.json"
    monkeypatch.setenv("POSEDETECTOR_SETTINGS", str(path))
    return path


def real_camera_settings() -> Settings:
    """Settings whose camera is a (fake, unplugged) webcam without calibration."""
    return Settings(camera=CameraSettings("/dev/video9", 1280, 720, 30.0), camera_name="Test Webcam C999")


def screen_text(app: PoseDetectorApp) -> str:
    """The current screen as plain text, as the terminal would show it."""
    return "\n".join(strip.text for strip in app.screen._compositor.render_strips())


def widget_text(app: PoseDetectorApp, selector: str) -> str:
    """The text inside one widget on screen, with line breaks and runs of spaces folded to one space."""
    region = app.screen.query_one(selector).content_region
    lines = app.screen._compositor.render_strips()[region.y : region.bottom]
    return " ".join(" ".join(line.crop(region.x, region.right).text for line in lines).split())
