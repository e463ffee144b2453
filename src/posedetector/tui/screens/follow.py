"""Follow pose (eye-in-hand): a placeholder until the pan-tilt core lands.

To build it: a :class:`LiveScreen` like Detect (its :class:`~posedetector.tui.screens.detect.DetectProcessor`
shows the pattern), with the pan-tilt commands in their own worker and queue so a slow UART never stalls
capture. Register the unit's stop with ``remove = self.pd_app.add_stopper("pan-tilt", unit.stop)`` once
connected (Space, the emergency stop, then works and shows in the footer on every screen) and call
``remove()`` after stopping the unit in ``on_unmount``.
"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from posedetector.tui.screens.base import LiveScreen

HELP = """\
**Follow a marker with a pan-tilt unit** (the camera moves with the unit: eye-in-hand).

This screen is being built. It will ask for the target offset X / Y / Z, the pan-tilt connection (a
serial port, or the simulated unit), show the servo angles and the tracking state, and keep the
**emergency stop (Space)** available at all times.
"""


class FollowScreen(LiveScreen):
    """Placeholder body; navigation, help and keys already work."""

    HELP = HELP

    def compose_body(self) -> ComposeResult:
        with Vertical(classes="placeholder"):
            yield Static(
                "[b]Following a marker is coming in the next pass.[/b]\n\n"
                "It will drive a pan-tilt unit (or the simulated one) to keep a marker in view, with an "
                "emergency stop on Space.",
                id="placeholder-text",
            )

    def on_mount(self) -> None:
        self.sub_title = "Follow pose (eye-in-hand)"
        self.hint("Coming in the next pass. Escape goes back to the menu.")
