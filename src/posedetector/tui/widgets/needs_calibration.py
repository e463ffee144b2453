"""What a live screen offers when its camera has no calibration: the synthetic camera, a file, Calibrate."""

from __future__ import annotations

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.containers import Grid, Vertical
from textual.widgets import Button, Static


class NeedsCalibration(Vertical):
    """The refusal panel: ``#{prefix}needs-text`` says why, ``#{prefix}needs-options`` has the choices.

    The buttons call the screen's :class:`~posedetector.tui.screens.base.CalibrationChoices` methods.
    ``synthetic_note`` says what the synthetic camera lets one try.
    """

    def __init__(self, prefix: str, synthetic_note: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.prefix = prefix
        self.synthetic_note = synthetic_note

    def compose(self) -> ComposeResult:
        p = self.prefix
        yield Static("", id=f"{p}needs-text", classes="needs-text")
        with Grid(id=f"{p}needs-options", classes="needs-options"):
            yield Button("Use the synthetic camera", id=f"{p}use-synthetic", variant="primary", compact=True)
            yield Static(self.synthetic_note)
            yield Button("Load a calibration file", id=f"{p}load-calibration", compact=True)
            yield Static(
                "One you already have: ROS or OpenCV YAML/XML/JSON, or the original's folder with "
                "calibration_matrix.npy and distortion_coefficients.npy."
            )
            yield Button("Calibrate this camera", id=f"{p}go-calibrate", compact=True)
            yield Static("Go to the Calibrate screen (menu item 2).")

    def show(self, text: Text) -> None:
        """Say why (``text``) and focus the synthetic camera's button."""
        self.query_one(f"#{self.prefix}needs-text", Static).update(text)
        self.query_one(f"#{self.prefix}use-synthetic", Button).focus()

    @on(Button.Pressed)
    def _chosen(self, event: Button.Pressed) -> None:
        choice = (event.button.id or "")[len(self.prefix) :]
        action = {
            "use-synthetic": "use_synthetic_camera",
            "load-calibration": "pick_calibration_file",
            "go-calibrate": "go_calibrate",
        }.get(choice)
        if action is not None:
            event.stop()
            getattr(self.screen, action)()
