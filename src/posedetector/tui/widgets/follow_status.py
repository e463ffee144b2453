"""The Follow screen's panel: the controller's state, the angles read back, the errors, and why it stopped."""

from __future__ import annotations

import math
import time

from rich.console import Group
from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from posedetector.app.follow_session import STATE_WORDS, degrees
from posedetector.pantilt.controller import FollowState
from posedetector.pantilt.follow_loop import FollowStep

STATE_STYLES = {
    FollowState.TRACK: "bold green",
    FollowState.HOLD: "bold yellow",
    FollowState.HOME: "bold cyan",
    FollowState.IDLE: "bold",
}


class FollowStatus(Static):
    """Redrawn at most every ``PERIOD_S`` (s) unless forced: the numbers are read, not watched."""

    PERIOD_S = 0.125

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__("", id=id)
        self._at = 0.0

    def show(
        self,
        step: FollowStep | None,
        *,
        following: bool,
        message: Text | None,
        faulted: bool,
        fps: float,
        force: bool = False,
    ) -> None:
        """The last step (STOPPED once not ``following``), then ``message``; a fault's message alone."""
        now = time.monotonic()
        if not force and now - self._at < self.PERIOD_S:
            return
        self._at = now
        parts: list[Text | Table] = []
        if following and step is None:
            parts.append(Text("Connecting ...", "bold"))
        if step is not None and not faulted:  # a fault's message needs the room
            parts.append(self._step_table(step, following, fps))
        if message is not None:
            parts.append(message)
        self.update(Group(*parts))

    @staticmethod
    def _step_table(step: FollowStep, following: bool, fps: float) -> Table:
        out = step.output
        grid = Table.grid(padding=(0, 1))
        grid.add_column(style="bold", no_wrap=True, min_width=5)
        grid.add_column()
        if following:
            state = Text(out.state.value.upper(), STATE_STYLES[out.state])
            state.append(" " + STATE_WORDS[out.state].format(id=step.follow_id), "")
        else:
            state = Text.assemble(("STOPPED", "bold red"), (" (the last readings)", "dim"))
        grid.add_row("State", state)
        pan, tilt = step.pantilt_deg
        grid.add_row("Pan", degrees(pan))
        grid.add_row("Tilt", degrees(tilt))
        err = out.bearing_error_deg
        if err is None:
            grid.add_row("Error", Text("no marker", "dim"))
        else:
            total = math.hypot(*err)
            grid.add_row(
                "Error",
                Text(f"{total:.2f}° ({err[0]:+.2f}°, {err[1]:+.2f}°)", "green" if total < 1.0 else "yellow"),
            )
        d = out.distance_error_mm
        if d is not None:
            grid.add_row("Dist.", f"{d:+.1f} mm from Z")
        if following:
            grid.add_row("Speed", f"{fps:.0f} fps shown, detect {step.detect_ms:.0f} ms")
        return grid
