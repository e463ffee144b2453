"""Errors a user can act on.

Every error raised for bad input derives from :class:`PoseDetectorError`; the CLI prints its
message as one line and exits non-zero, never with a traceback.

An error (or a :class:`SourceWarning`) may carry a :class:`Hint`: what to do next, worded once for
the command line and once for the app. ``str(error)`` is the message with the command-line wording
(what the CLI prints); :func:`posedetector.app.status.for_the_app` puts the app's wording instead.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Hint:
    """What to do next about an error, for the command line and for the app.

    ``cli`` names flags and commands (``--source synthetic``, ``posedetector cameras``); ``app`` names
    screens and choices, or is empty when the app's own screens already offer the way out (nothing is
    added then). ``aside``: the hint follows the message in parentheses instead of after a colon.
    """

    cli: str
    app: str
    aside: bool = False

    def attach(self, message: str, text: str) -> str:
        """``message`` followed by ``text`` (one of the two wordings), or ``message`` when it is empty."""
        if not text:
            return message
        return f"{message} ({text})" if self.aside else f"{message}: {text}"


class Hinted:
    """An exception or warning with an optional keyword-only ``hint``."""

    hint: Hint | None

    def __init__(self, *args: object, hint: Hint | None = None) -> None:
        super().__init__(*args)  # type: ignore[call-arg]
        self.hint = hint

    @property
    def message(self) -> str:
        """What went wrong, without the hint."""
        return super().__str__()

    def __str__(self) -> str:
        """The message with the hint's command-line wording."""
        return self.hint.attach(self.message, self.hint.cli) if self.hint else self.message


class PoseDetectorError(Hinted, Exception):
    """A problem the user can fix (bad flag, missing file, unplugged camera)."""

    exit_code = 2


class InputError(PoseDetectorError):
    """Bad command-line value, unknown name or id out of range."""


class CalibrationFileError(PoseDetectorError):
    """A calibration file is missing, unreadable, corrupt or inconsistent."""


class SourceError(PoseDetectorError):
    """A frame source could not be opened or stopped delivering frames."""

    exit_code = 3


class SourceWarning(Hinted, UserWarning):
    """A source works, but not as asked (another mode than the one requested)."""
