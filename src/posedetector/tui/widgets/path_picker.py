"""Pick a file or folder inside the terminal (no tkinter window to hunt for): a path box and a folder tree."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, DirectoryTree, Input, Static


class PlainDirectoryTree(DirectoryTree):
    """A directory tree with ASCII icons (emoji are too wide on some terminals) and no hidden files."""

    ICON_NODE_EXPANDED = "- "
    ICON_NODE = "+ "
    ICON_FILE = "  "

    def filter_paths(self, paths: Iterable[Path]) -> Iterable[Path]:
        return [p for p in paths if not p.name.startswith(".")]


class PathPicker(ModalScreen[Path | None]):
    """Returns the chosen path (file or folder), or ``None`` when cancelled; the caller validates it."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, title: str, explanation: str, start: Path | None = None, initial: str = "") -> None:
        super().__init__()
        self._title = title
        self._explanation = explanation
        self._start = (start or Path.cwd()).expanduser()
        self._initial = initial

    def compose(self) -> ComposeResult:
        with Vertical(id="picker") as box:
            box.border_title = self._title
            box.border_subtitle = "Enter uses the path · Escape cancels"
            yield Static(self._explanation, id="picker-explanation")
            yield Input(self._initial, placeholder="type a path, or pick one below", id="picker-path")
            yield PlainDirectoryTree(self._start, id="picker-tree")
            with Horizontal(id="picker-buttons"):
                yield Button("Use this path", variant="primary", id="picker-use", compact=True)
                yield Button("Cancel", id="picker-cancel", compact=True)

    def on_mount(self) -> None:
        self.query_one("#picker-path", Input).focus()

    @on(DirectoryTree.FileSelected)
    @on(DirectoryTree.DirectorySelected)
    def _picked(self, event: DirectoryTree.FileSelected | DirectoryTree.DirectorySelected) -> None:
        self.query_one("#picker-path", Input).value = str(event.path)

    @on(Input.Submitted, "#picker-path")
    @on(Button.Pressed, "#picker-use")
    def _use(self) -> None:
        text = self.query_one("#picker-path", Input).value.strip()
        self.dismiss(Path(text).expanduser() if text else None)

    @on(Button.Pressed, "#picker-cancel")
    def action_cancel(self) -> None:
        self.dismiss(None)
