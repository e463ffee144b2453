"""Camera: cameras listed by name, a live picture of the chosen one, its mode, and the choice saved."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import OptionList, RadioButton, RadioSet, Select, Static
from textual.widgets.option_list import Option

from posedetector.app.status import is_synthetic, mode_label
from posedetector.io.settings import RESOLUTIONS, CameraSettings
from posedetector.sources.discovery import CameraInfo, summarize_modes, synthetic_camera
from posedetector.tui.messages import CamerasListed, FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import LiveScreen
from posedetector.tui.widgets.preview import Preview

RESOLUTION_NAMES = tuple(RESOLUTIONS)  # 480p, 720p, 1080p
FPS_CHOICES: tuple[tuple[str, float], ...] = (
    ("camera default", 0.0), ("5 fps", 5.0), ("10 fps", 10.0), ("15 fps", 15.0),
    ("24 fps", 24.0), ("30 fps", 30.0), ("60 fps", 60.0),
)  # fmt: skip

HELP = """\
**Choose the camera the other screens use.**

- The list shows every camera found, by name, with its device and the modes it offers. The
  **synthetic camera** is always there: a built-in renderer of markers, for working without a camera.
- Press **Enter** on a camera to see its live picture. Once the picture opens, that camera and mode are
  **saved** as yours: Escape goes back to the menu.
- **Resolution** and **frame rate** are what you ask for; the line under them shows what the camera
  actually delivers (cameras may pick the nearest mode they have).
- `r` looks for cameras again (after plugging one in). `p` pauses the picture.

A camera marked *cannot open* usually needs permission: add yourself to the `video` group and log in again.
"""


def camera_label(cam: CameraInfo, in_use: bool = False) -> Text:
    """Two lines: the name, then the device, modes and any note."""
    text = Text(cam.name, "bold")
    if in_use:
        text.append("  (in use)", "green")
    modes = summarize_modes(cam.modes, per_format=2) or (
        "any size and frame rate" if cam.device == "synthetic" else ""
    )
    detail = " · ".join(x for x in (cam.device, modes) if x)
    text.append(f"\n  {detail}", "dim")
    if cam.note and cam.device != "synthetic":
        text.append(f"\n  {cam.note}", "yellow")
    return text


class CameraScreen(LiveScreen):
    """Pick a camera and a mode while watching its live picture."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [Binding("r", "rescan", "Rescan")]

    def __init__(self) -> None:
        super().__init__()
        self.cameras: list[CameraInfo] = []
        self.current: CameraSettings = CameraSettings()
        self.current_name = ""
        self._status: tuple[str, bool] = ("", False)
        self._found = "Looking for cameras ..."

    def compose_body(self) -> ComposeResult:
        saved = self.pd_app.settings.camera
        with Horizontal(id="camera-screen"):
            with Vertical(id="camera-side", classes="side"):
                yield Static("Cameras [dim](Enter opens)[/]", classes="label")
                yield OptionList(Option("Looking for cameras ...", disabled=True), id="cameras")
                yield Static("Resolution", classes="label")
                with RadioSet(id="resolution", compact=True):
                    for name in RESOLUTION_NAMES:
                        w, h = RESOLUTIONS[name]
                        yield RadioButton(name, value=(saved.width, saved.height) == (w, h), compact=True)
                yield Static("Frame rate", classes="label")
                fps_values = [v for _, v in FPS_CHOICES]
                yield Select(
                    FPS_CHOICES, value=saved.fps if saved.fps in fps_values else 0.0, allow_blank=False,
                    id="fps", compact=True,
                )  # fmt: skip
                yield Static("", id="obtained")
            yield Preview("Choose a camera", id="preview")

    def on_mount(self) -> None:
        self.sub_title = "Camera"
        self.preview.border_title = "Live picture"
        settings = self.pd_app.settings
        self.current, self.current_name = settings.camera, settings.camera_name
        self._discover()
        self._set_status(f"Opening your camera ({self.current_name}) ...")
        self.start_stream(self.current)

    def _set_status(self, text: str, error: bool = False) -> None:
        self._status = (text, error)
        self._refresh_hint()

    def _refresh_hint(self) -> None:
        # One line from two sources (discovery and the stream), whichever order they finish in.
        text, error = self._status
        self.hint(f"{text} {self._found}".strip(), error)

    # ------------------------------------------------------------------ discovery

    @work(thread=True, exclusive=True, group="discover", exit_on_error=False, description="Listing cameras")
    def _discover(self) -> None:
        try:
            cameras = self.pd_app.list_cameras()
        except Exception:  # noqa: BLE001 - discovery must never keep the synthetic camera away
            cameras = [synthetic_camera()]
        if not any(c.device == "synthetic" for c in cameras):
            cameras.append(synthetic_camera())
        self.post_message(CamerasListed(cameras))

    def on_cameras_listed(self, message: CamerasListed) -> None:
        self.cameras = message.cameras
        self._fill_list()
        menu = self.query_one("#cameras", OptionList)
        menu.highlighted = next(
            (i for i, c in enumerate(self.cameras) if c.device == self.current.source),
            next(i for i, c in enumerate(self.cameras) if c.device == "synthetic"),
        )
        menu.focus()
        real = sum(1 for c in self.cameras if c.device != "synthetic")
        if real:
            self._found = f"{real} camera{'s' if real != 1 else ''} found: Up/Down and Enter shows another."
        else:
            self._found = "No other camera found (r looks again after plugging one in)."
        self._refresh_hint()

    def _fill_list(self) -> None:
        in_use = self.current.source if self.source_info is not None else None
        menu = self.query_one("#cameras", OptionList)
        highlighted = menu.highlighted
        menu.clear_options()
        for i, cam in enumerate(self.cameras):
            menu.add_option(Option(camera_label(cam, cam.device == in_use), id=str(i)))
        if highlighted is not None and self.cameras:
            menu.highlighted = min(highlighted, len(self.cameras) - 1)

    def action_rescan(self) -> None:
        self._found = "Looking for cameras ..."
        self._refresh_hint()
        self._discover()

    # ------------------------------------------------------------------ choosing

    def chosen_mode(self) -> tuple[int | None, int | None, float | None]:
        radio = self.query_one("#resolution", RadioSet)
        index = radio.pressed_index
        w, h = RESOLUTIONS[RESOLUTION_NAMES[index]] if index >= 0 else (None, None)
        fps = self.query_one("#fps", Select).value
        return w, h, (float(fps) if isinstance(fps, float | int) and fps > 0 else None)

    def open_camera(self, source: str, name: str) -> None:
        w, h, fps = self.chosen_mode()
        self.current = dataclasses.replace(
            self.pd_app.settings.camera, source=source, width=w, height=h, fps=fps
        )
        self.current_name = name
        self.query_one("#obtained", Static).update("")
        self._set_status(f"Opening {name} ...")
        self.start_stream(self.current)

    @on(OptionList.OptionSelected, "#cameras")
    def _camera_selected(self, event: OptionList.OptionSelected) -> None:
        if event.option.id is None:
            return
        cam = self.cameras[int(event.option.id)]
        self.open_camera(cam.device, cam.name)

    @on(RadioSet.Changed, "#resolution")
    @on(Select.Changed, "#fps")
    def _mode_changed(self) -> None:
        if (
            self.is_mounted
            and (self.current.width, self.current.height, self.current.fps) != self.chosen_mode()
        ):
            self.open_camera(self.current.source, self.current_name)

    # ------------------------------------------------------------------ stream hooks

    def stream_opened(self, message: SourceOpened) -> None:
        info = message.info
        fps = f" @ {info.fps:g} fps" if info.fps else ""
        fourcc = f" {info.fourcc}" if info.fourcc else ""
        asked = mode_label(self.current)
        self.query_one("#obtained", Static).update(
            Text.assemble(
                ("Obtained ", "bold"),
                f"{info.width}x{info.height}{fps}{fourcc}",
                ("\nasked ", "dim"),
                (asked, "dim"),
            )
        )
        settings = self.pd_app.settings
        changed = (settings.camera, settings.camera_name) != (self.current, self.current_name)
        if changed and not self.pd_app.update_settings(camera=self.current, camera_name=self.current_name):
            return
        if self.cameras:
            self._fill_list()
        extra = "" if is_synthetic(self.current.source) else " Next: calibrate it (menu item 2)."
        what = "Saved as your camera" if changed else "Your camera"
        self._set_status(f"{what}: {self.current_name}. Escape: back to the menu.{extra}")

    def frame_shown(self, message: FrameProcessed) -> None:
        self.preview.border_subtitle = f"{self.display_fps.rate():.0f} fps" if not self.paused else "paused"

    def stream_failed(self, message: SourceFailed) -> None:
        self.query_one("#obtained", Static).update(Text("Could not open it", "red"))
        if self.cameras:
            self._fill_list()
        self._set_status(f"{message.error}. Choose another camera (the synthetic one always works).", True)

    def stream_closed(self, message: SourceClosed) -> None:
        if message.ended:
            self.preview.border_subtitle = f"ended after {message.frames} frames"
