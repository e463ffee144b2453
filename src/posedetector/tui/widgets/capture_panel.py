"""The Calibrate screen's capture pane (views kept, the last decision, coverage bars and grid) and the
board's corners drawn over the live picture."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from posedetector.app.calibration_session import ENOUGH_VIEWS, MAX_VIEWS, CaptureView, board_summary
from posedetector.calibration import MIN_VIEWS, CaptureProgress, PatternSpec
from posedetector.calibration.capture import KEPT
from posedetector.calibration.coverage import bars, grid_counts, outer_corners
from posedetector.tui.widgets.coverage import bars_text, grid_text
from posedetector.tui.widgets.preview import Overlay


def corners_overlay(view: CaptureView) -> Overlay:
    """The corners found as dots and the largest complete rectangle of them as an outline."""
    overlay = Overlay()
    det = view.detection
    if det is None:
        return overlay
    colour = (0, 255, 0)
    for x, y in det.corners_px:
        overlay.dots.append((float(x), float(y), colour))
    quad = outer_corners(det, view.spec.grid)
    if quad is not None:
        overlay.lines.append((quad, (0, 255, 0) if view.kept else (0, 200, 255), True))
    if view.kept:
        x, y = det.corners_px.min(axis=0)
        overlay.labels.append((float(x), float(y), " kept "))
    return overlay


class CapturePanel(Vertical):
    """``#board-summary``, ``#views-count``, ``#last-decision``, ``#bars`` and ``#grid``."""

    def compose(self) -> ComposeResult:
        for wid in ("board-summary", "views-count", "last-decision", "bars", "grid"):
            yield Static("", id=wid)

    def start(self, spec: PatternSpec) -> None:
        """A new capture of ``spec``: its board on top."""
        self.query_one("#board-summary", Static).update(Text(board_summary(spec), "bold"))

    def show(self, progress: CaptureProgress | None, size: tuple[int, int]) -> None:
        """The capture's state (None: nothing examined yet, the coverage of a ``size`` (w, h) image empty)."""
        n = progress.views_kept if progress is not None else 0
        count = Text()
        count.append(f"{n} view{'s' if n != 1 else ''} kept", "bold green" if n >= ENOUGH_VIEWS else "bold")
        count.append(f" of {MAX_VIEWS}", "dim")
        if n >= MIN_VIEWS:
            count.append(" · s solves", "bold")
        self.query_one("#views-count", Static).update(count)
        if progress is None:
            self.query_one("#bars", Static).update(bars_text(bars([])))
            self.query_one("#grid", Static).update(grid_text(grid_counts([], size)))
            self.query_one("#last-decision", Static).update(Text("Waiting for the board ...", "dim"))
            return
        self.query_one("#bars", Static).update(bars_text(progress.bars))
        self.query_one("#grid", Static).update(grid_text(progress.grid))
        d = progress.last
        last = Text()
        if d.outcome == KEPT:
            last.append(d.reason, "green")
        else:
            last.append("skipped: ", "yellow")
            last.append(d.reason)
        if progress.done:
            last.append(f"\n{MAX_VIEWS} views: capture done, s solves", "bold green")
        elif progress.bars_complete:
            last.append("\ncoverage complete", "green")
        self.query_one("#last-decision", Static).update(last)
