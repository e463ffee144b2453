"""Calibrate: a placeholder until the calibration core (capture sessions, solve, report) lands.

To build it: subclass stays a :class:`LiveScreen`; compose a ``Preview(id="preview")`` plus the board
form (``settings.board``), call ``self.start_stream(camera)`` and return the capture session's per-frame
step from :meth:`make_processor` (it runs in the worker thread: draw the corners on the returned image,
put the coverage in the payload); override :meth:`build_source` to give the synthetic camera its
waving-board source. Save with ``self.pd_app.update_settings(calibrations=...)``.
"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from posedetector.tui.screens.base import LiveScreen

HELP = """\
**Calibrate the camera** (measure its focal length and lens distortion) so that distances are right.

This screen is being built. Until then:

- the **synthetic camera** needs no calibration: Detect pose works with it at once;
- for a real camera, **Detect pose** can load a calibration file you already have (ROS or OpenCV YAML,
  or the original system's `.npy` pair).
"""


class CalibrateScreen(LiveScreen):
    """Placeholder body; navigation, help and keys already work."""

    HELP = HELP

    def compose_body(self) -> ComposeResult:
        with Vertical(classes="placeholder"):
            yield Static(
                "[b]Calibration is coming in the next pass.[/b]\n\n"
                "Meanwhile: the synthetic camera needs no calibration, and for a real camera the "
                "Detect pose screen can load a calibration file you already have.",
                id="placeholder-text",
            )

    def on_mount(self) -> None:
        self.sub_title = "Calibrate"
        self.hint("Coming in the next pass. Escape goes back to the menu.")
