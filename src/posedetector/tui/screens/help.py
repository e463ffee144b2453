"""The help panel: what the current screen is for, what to do next, and the keys that work everywhere."""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Markdown, Static

GLOBAL_KEYS = """\
**Keys everywhere:** `Escape` goes back · `q` quits (`Ctrl+Q` while typing in a box) · `F1` or `?` opens
this help · `Tab` moves between controls · `Space` is the **emergency stop** whenever something can move
(the pan-tilt unit): it is reserved for that on every screen.
"""


class HelpScreen(ModalScreen[None]):
    """A panel over the current screen; any of Escape, F1, ? or Enter closes it."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape,f1,question_mark,enter", "close", "Close help"),
    ]

    def __init__(self, title: str, text: str) -> None:
        super().__init__()
        self._title = title
        self._text = text

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help-panel") as panel:
            panel.border_title = f"Help: {self._title}" if self._title else "Help"
            panel.border_subtitle = "Escape closes"
            yield Markdown(self._text or "No help for this screen yet.")
            yield Static("")
            yield Markdown(GLOBAL_KEYS)

    def action_close(self) -> None:
        self.dismiss(None)
