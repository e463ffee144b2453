"""The operator's app: Home and one screen per task, pushed on top of it (Escape pops back).

Build it with :func:`make_app` (tests inject a source factory and camera discovery). Keys that work on
every screen: ``q`` quits (not while typing in a box: ``Ctrl+Q`` then), ``Escape`` goes back, ``F1``/``?``
help, and ``Space`` is reserved as the emergency stop: active, with priority over every widget, whenever
a screen has registered something that moves (:meth:`PoseDetectorApp.add_stopper`), even while typing.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import signal
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

from textual import events
from textual.app import App
from textual.binding import Binding, BindingType
from textual.screen import Screen
from textual.widgets import Input

from posedetector.app.live import SourceRegistry
from posedetector.app.status import for_the_app, is_synthetic
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings, SettingsError, SettingsStore
from posedetector.sources import make_source
from posedetector.sources.base import FrameSource
from posedetector.sources.discovery import CameraInfo, list_cameras

log = logging.getLogger(__name__)

SourceFactory = Callable[[CameraSettings], FrameSource]


def paced_source(camera: CameraSettings) -> FrameSource:
    """The default source factory: the synthetic camera and files play at their frame rate, like a camera."""
    if camera.realtime is None:
        camera = dataclasses.replace(camera, realtime=True)
    return make_source(camera)


def _screen_for(name: str) -> Screen[None]:
    from posedetector.tui.screens.calibrate import CalibrateScreen
    from posedetector.tui.screens.camera import CameraScreen
    from posedetector.tui.screens.detect import DetectScreen
    from posedetector.tui.screens.follow import FollowScreen
    from posedetector.tui.screens.tags import TagsScreen

    screens: dict[str, type[Screen[None]]] = {
        "camera": CameraScreen,
        "calibrate": CalibrateScreen,
        "generate": TagsScreen,
        "detect": DetectScreen,
        "follow": FollowScreen,
    }
    return screens[name]()


class PoseDetectorApp(App[int]):
    """Camera, calibration, tags, detection and following, for an operator at a terminal."""

    CSS_PATH = Path(__file__).with_name("app.tcss")  # absolute: subclasses elsewhere find it too
    TITLE = "PoseDetector"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("q", "quit", "Quit", priority=True),
        Binding("space", "emergency_stop", "STOP", priority=True),
    ]

    def __init__(
        self,
        store: SettingsStore,
        *,
        source_factory: SourceFactory = paced_source,
        discover: Callable[[], list[CameraInfo]] = list_cameras,
        session_camera: CameraSettings | None = None,
    ) -> None:
        super().__init__()
        self.store = store
        self.settings: Settings = store.settings
        """The settings in use (the file's, except a ``session_camera`` not yet chosen by the operator)."""
        self._file_camera = (store.settings.camera, store.settings.camera_name)
        self._session_camera = session_camera
        if session_camera is not None:
            name = (
                "Synthetic camera (built-in renderer)"
                if is_synthetic(session_camera.source)
                else session_camera.source
            )
            self.settings = dataclasses.replace(self.settings, camera=session_camera, camera_name=name)
        self.source_factory = source_factory
        self.discover = discover
        self.sources = SourceRegistry()
        """Every source opened; each screen's worker releases its own (tests check ``open_count``)."""
        self._stoppers: dict[str, Callable[[], None]] = {}
        self._saved_showwarning: Any = None

    # ------------------------------------------------------------------ lifecycle

    def on_mount(self) -> None:
        from posedetector.tui.screens.home import HomeScreen

        self._saved_showwarning = warnings.showwarning
        warnings.showwarning = self._show_warning  # a warning printed to stderr would garble the screen
        try:
            loop = asyncio.get_running_loop()
            loop.add_signal_handler(signal.SIGTERM, self.action_quit)
            loop.add_signal_handler(signal.SIGHUP, self._hung_up)
        except (NotImplementedError, RuntimeError, ValueError):
            pass  # not the main thread (tests) or no signals here
        self.push_screen(HomeScreen())
        if self.store.problem:
            self.notify(self.store.problem, title="Settings", severity="warning", timeout=30)
        if self._session_camera is not None:
            self.notify("Demo: using the synthetic camera (your saved camera is unchanged).", timeout=8)

    def on_unmount(self) -> None:
        self._stop_everything()
        if self._saved_showwarning is not None:
            warnings.showwarning = self._saved_showwarning

    def _show_warning(
        self, message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any
    ) -> None:
        text = for_the_app(message)
        if threading.get_ident() == self._thread_id:
            self.notify(text, title="Warning", severity="warning", timeout=10)
        else:
            self.call_from_thread(self.notify, text, title="Warning", severity="warning", timeout=10)

    # ------------------------------------------------------------------ what screens use

    def make_source(self, camera: CameraSettings) -> FrameSource:
        """Build (not open) a source for ``camera`` (called from worker threads)."""
        return self.source_factory(camera)

    def list_cameras(self) -> list[CameraInfo]:
        """Cameras by name (called from a worker thread)."""
        return self.discover()

    def open_screen(self, name: str, replace: bool = False) -> None:
        """Show a task screen over Home (``replace``: instead of the current task screen)."""
        screen = _screen_for(name)
        if replace and len(self.screen_stack) > 2:
            self.switch_screen(screen)
        else:
            self.push_screen(screen)

    def update_settings(self, **changes: Any) -> bool:
        """Change and save settings; on failure say why and return False (the change still applies now)."""
        new = dataclasses.replace(self.settings, **changes)
        to_save = new
        if self._session_camera is not None:
            if new.camera == self._session_camera:
                to_save = dataclasses.replace(
                    new, camera=self._file_camera[0], camera_name=self._file_camera[1]
                )
            else:
                self._session_camera = None  # the operator chose a camera: it is theirs now
        self.settings = new
        try:
            self.store.replace(to_save)
        except SettingsError as e:
            self.notify(str(e), title="Settings not saved", severity="error", timeout=15)
            return False
        return True

    # ------------------------------------------------------------------ emergency stop and quitting

    def add_stopper(self, name: str, stop: Callable[[], None]) -> Callable[[], None]:
        """Register something that moves; Space (and quitting) calls ``stop``. Returns the remover."""
        self._stoppers[name] = stop
        self._moving_changed()

        def remove() -> None:
            if self._stoppers.get(name) is stop:
                del self._stoppers[name]
                self._moving_changed()

        return remove

    def _moving_changed(self) -> None:
        self.set_class(bool(self._stoppers), "-moving")  # shows the "Space: emergency stop" banner
        self.refresh_bindings()

    async def on_event(self, event: events.Event) -> None:
        # Textual gives printable keys to a focused text box before any binding, even a priority one;
        # the emergency stop must not depend on where the focus is.
        if (
            isinstance(event, events.Key)
            and event.key == "space"
            and self._stoppers
            and not event.is_forwarded
        ):
            event.stop()
            self.action_emergency_stop()
            return
        await super().on_event(event)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "emergency_stop":
            # Hidden and passed on to the focused widget when nothing can move.
            return bool(self._stoppers)
        # While typing in a box "q" is a letter; Ctrl+Q still quits.
        return not (action == "quit" and isinstance(self.focused, Input))

    def _stop_everything(self) -> list[str]:
        failed = []
        for name, stop in list(self._stoppers.items()):
            try:
                stop()
            except Exception as e:  # noqa: BLE001 - every stopper must get its turn
                log.exception("stopping %s failed", name)
                failed.append(f"{name}: {e}")
        return failed

    def action_emergency_stop(self) -> None:
        failed = self._stop_everything()
        if failed:
            self.notify("; ".join(failed), title="EMERGENCY STOP FAILED", severity="error", timeout=30)
        else:
            self.notify(", ".join(self._stoppers) + " stopped", title="Emergency stop", severity="warning")

    def action_quit(self) -> None:  # type: ignore[override]
        self._stop_everything()
        self.exit(0)

    def _hung_up(self) -> None:
        """The terminal went away (an ssh session dropped): stop what moves, release the sources, leave."""
        # Textual's orderly exit writes to the terminal, and blocks for good once it is gone (measured).
        self._stop_everything()
        self.sources.stop_all(3.0)
        os._exit(128 + signal.SIGHUP)

    def close_sources(self, timeout_s: float = 5.0) -> bool:
        """Stop every source still open (after the app has exited); True if all are closed."""
        return self.sources.stop_all(timeout_s)


def make_app(
    settings_path: str | Path | None = None,
    *,
    store: SettingsStore | None = None,
    source_factory: SourceFactory = paced_source,
    discover: Callable[[], list[CameraInfo]] = list_cameras,
    demo: bool = False,
) -> PoseDetectorApp:
    """The app with its settings file (``settings_path``, else ``$POSEDETECTOR_SETTINGS``, else XDG).

    ``demo``: start on the synthetic camera without changing the saved camera.
    """
    store = store or SettingsStore.open(settings_path)
    session = None
    if demo and not is_synthetic(store.settings.camera.source):
        session = CameraSettings("synthetic", 640, 480, 30.0)
    return PoseDetectorApp(store, source_factory=source_factory, discover=discover, session_camera=session)
