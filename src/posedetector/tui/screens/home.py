"""Home: the menu, each item saying what it will use or what it needs first, and the status panel."""

from __future__ import annotations

from typing import ClassVar

from rich.table import Table
from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import OptionList, Static
from textual.widgets.option_list import Option

from posedetector.app.status import calibration_status, menu_hints, mode_label, needs_calibration, tag_label
from posedetector.tui.screens.base import BaseScreen

MENU: tuple[tuple[str, str, str], ...] = (
    ("camera", "1", "Camera"),
    ("calibrate", "2", "Calibrate"),
    ("generate", "3", "Generate tags"),
    ("detect", "4", "Detect pose (eye-to-hand)"),
    ("follow", "5", "Follow pose (eye-in-hand)"),
    ("quit", "6", "Quit"),
)

HELP = """\
PoseDetector measures the position (x, y, z in mm) and orientation (roll, pitch, yaw in degrees) of
printed square markers seen by a camera.

**A first session, in order:**

1. **Camera**: pick your camera by name and check the live picture. No camera? The *synthetic camera*
   (a built-in renderer) makes every step work.
2. **Calibrate**: measure your camera's lens once (the synthetic camera needs none).
3. **Generate tags**: write markers to print, at an exact size in mm.
4. **Detect pose**: see each marker's pose live, and record it to a file.
5. **Follow pose**: drive a pan-tilt unit to keep a marker in view.

Each menu item says what it needs first. Choose with the arrow keys and Enter, or press its number.
Your choices are saved in the settings file shown on the right.
"""


class HomeScreen(BaseScreen):
    """The main menu."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back", show=False),
        *(Binding(key, f"open('{name}')", label, show=False) for name, key, label in MENU),
    ]

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="home"):
            with Vertical(id="menu-box") as box:
                box.border_title = "What do you want to do?"
                yield OptionList(id="menu")
            with Vertical(id="status-box") as box:
                box.border_title = "Your setup"
                yield Static(id="status")

    def on_mount(self) -> None:
        self.sub_title = "Home"
        self.refresh_status()
        self.query_one("#menu", OptionList).focus()
        self.hint(
            "Up/Down choose, Enter opens (or press 1-6). New here? Start with 1 Camera, then 4 Detect pose."
        )

    def on_screen_resume(self) -> None:
        self.refresh_status()

    def refresh_status(self) -> None:
        """Re-read the settings and the calibration file and redraw the menu hints and the status."""
        settings = self.pd_app.settings
        cal = calibration_status(settings)
        hints = menu_hints(settings, cal)
        warn = needs_calibration(cal)
        menu = self.query_one("#menu", OptionList)
        highlighted = menu.highlighted
        menu.clear_options()
        for name, key, label in MENU:
            # A grid keeps the wrapped hint indented under the item's name.
            prompt = Table.grid()
            prompt.add_column(width=3, no_wrap=True)
            prompt.add_column()
            prompt.add_row(Text(key, "bold"), Text(label, "bold"))
            if name in hints:
                prompt.add_row("", Text(hints[name], "yellow" if name in warn else "dim"))
            menu.add_option(Option(prompt, id=name))
        menu.highlighted = 0 if highlighted is None else highlighted

        status = Table.grid(padding=(0, 1))
        status.add_column(style="bold", no_wrap=True)
        status.add_column()
        rows = [
            ("Camera", settings.camera_name),
            ("Source", settings.camera.source),
            ("Mode", mode_label(settings.camera)),
            ("Calib.", Text(cal.summary(), "" if cal.ready else "yellow")),
            ("Markers", tag_label(settings)),
            ("Pan-tilt", f"{settings.pantilt.port} ({settings.pantilt.protocol})"),
            ("Settings", Text(str(self.pd_app.store.path), overflow="fold")),
        ]
        for label, value in rows:
            status.add_row(label, value)
        self.query_one("#status", Static).update(status)

    @on(OptionList.OptionSelected, "#menu")
    def _selected(self, event: OptionList.OptionSelected) -> None:
        if event.option.id:
            self.action_open(event.option.id)

    def action_open(self, name: str) -> None:
        if name == "quit":
            self.pd_app.action_quit()
            return
        self.pd_app.open_screen(name)

    def action_back(self) -> None:
        self.hint("This is the main menu: q quits. Choose an item with Up/Down and Enter.")
