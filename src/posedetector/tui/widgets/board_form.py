"""The Calibrate screen's board form: chessboard or ChArUco, counted in squares, and the line checking it.

The form checks itself as it is edited and posts :class:`BoardForm.Settled` :data:`SETTLE_S` after the
last edit, when the live picture should follow it.
"""

from __future__ import annotations

from collections.abc import Callable

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.containers import Grid, Horizontal, Vertical
from textual.message import Message
from textual.timer import Timer
from textual.widgets import Button, Checkbox, Input, Select, Static

from posedetector.app.calibration_session import board_spec, corners_label
from posedetector.errors import PoseDetectorError
from posedetector.io.settings_file import BoardSettings
from posedetector.markers.dictionaries import all_dictionaries

SETTLE_S = 0.4
"""The live picture follows the board form this long after the last edit."""


class BoardForm(Vertical):
    """The board's boxes (``#board-kind``, ``#squares-x``, ... ``#board-legacy``), ``#board-check`` under
    them, and the ``#start-capture`` and ``#from-folder`` buttons (the screen handles those).

    ``current()`` is the board in the settings (a chessboard keeps its marker side); edits are checked
    and settled only while :attr:`editing`.
    """

    class Settled(Message):
        """The form was edited and then left alone for :data:`SETTLE_S`."""

    def __init__(self, current: Callable[[], BoardSettings], *, id: str | None = None) -> None:  # noqa: A002
        super().__init__(id=id)
        self.current = current
        self.editing = True
        self._timer: Timer | None = None

    def compose(self) -> ComposeResult:
        board = self.current()
        dicts = [(d.name, d.name) for d in all_dictionaries()]
        yield Static("Your board [dim](count squares)[/]", classes="label")
        with Grid(id="board-form"):
            yield Static("Type", classes="label")
            yield Select(
                [("Chessboard", "chessboard"), ("ChArUco", "charuco")],
                value=board.kind, allow_blank=False, id="board-kind", compact=True,
            )  # fmt: skip
            yield Static("Squares", classes="label")
            with Horizontal(id="squares"):
                yield Input(str(board.squares_x), type="integer", id="squares-x", compact=True)
                yield Static(" x ", id="squares-by")
                yield Input(str(board.squares_y), type="integer", id="squares-y", compact=True)
            yield Static("Square mm", classes="label")
            yield Input(f"{board.square_mm:g}", type="number", id="square-mm", compact=True)
            yield Static("Marker mm", classes="label")
            yield Input(f"{board.marker_mm:g}", type="number", id="marker-mm", compact=True)
            yield Static("Dictionary", classes="label")
            yield Select(dicts, value=board.dictionary, allow_blank=False, id="board-dict", compact=True)
            yield Static("", classes="label")
            yield Checkbox("legacy layout", board.legacy, id="board-legacy", compact=True)
        yield Static("", id="board-check")
        yield Button("Start capture (Enter)", variant="primary", id="start-capture", compact=True)
        yield Button("Calibrate from a folder", id="from-folder", compact=True)

    def on_mount(self) -> None:
        self.kind_changed()

    def read_board(self) -> BoardSettings:
        """The form as :class:`BoardSettings`; raises :class:`PoseDetectorError` saying what to fix."""
        kind = str(self.query_one("#board-kind", Select).value)

        def number(widget_id: str, what: str, whole: bool = False) -> float:
            text = self.query_one(f"#{widget_id}", Input).value.strip()
            try:
                return int(text) if whole else float(text)
            except ValueError:
                raise PoseDetectorError(f"{what}: give a {'whole ' if whole else ''}number") from None

        sx = int(number("squares-x", "Squares across", True))
        sy = int(number("squares-y", "Squares down", True))
        square = number("square-mm", "Square mm")
        marker = number("marker-mm", "Marker mm") if kind == "charuco" else self.current().marker_mm
        dictionary = str(self.query_one("#board-dict", Select).value)
        legacy = self.query_one("#board-legacy", Checkbox).value
        if kind == "chessboard" and marker >= square:
            marker = square * 0.7  # unused by chessboards, but must stay valid
        board = BoardSettings(kind, sx, sy, square, marker, dictionary, legacy)  # type: ignore[arg-type]
        board_spec(board)  # the core's own checks (sizes, markers in the dictionary)
        return board

    def check(self) -> BoardSettings | None:
        """The form's board, after showing what will be looked for on it; None after showing what to fix."""
        try:
            board = self.read_board()
        except PoseDetectorError as e:
            self.show_check(str(e), error=True)
            return None
        self.show_check(corners_label(board_spec(board)))
        return board

    def show_check(self, text: str, error: bool = False) -> None:
        """The line under the form: what will be looked for (green) or what to fix (red)."""
        self.query_one("#board-check", Static).update(Text(text, "red" if error else "green"))

    def kind_changed(self) -> None:
        """Enable the ChArUco-only boxes for a ChArUco board."""
        charuco = self.query_one("#board-kind", Select).value == "charuco"
        for wid in ("#marker-mm", "#board-dict", "#board-legacy"):
            self.query_one(wid).disabled = not charuco

    @on(Select.Changed, "#board-kind")
    def _on_kind(self) -> None:
        self.kind_changed()
        self._edited()

    @on(Input.Changed, "#board-form Input")
    @on(Select.Changed, "#board-dict")
    @on(Checkbox.Changed, "#board-legacy")
    def _edited(self) -> None:
        if not self.is_mounted or not self.editing:
            return
        self.check()
        self.forget_edits()
        self._timer = self.set_timer(SETTLE_S, lambda: self.post_message(self.Settled()))

    def forget_edits(self) -> None:
        """Forget the edits not settled yet (the screen applies the form now)."""
        if self._timer is not None:
            self._timer.stop()
            self._timer = None
