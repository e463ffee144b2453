"""Messages the workers post to their screen (thread-safe), named for what already happened.

Every stream message carries ``stream``: the number of the stream that sent it, so a screen that
restarted its source ignores late messages from the old one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from textual.message import Message

from posedetector.sources.base import SceneHints, SourceInfo
from posedetector.sources.discovery import CameraInfo
from posedetector.tui.widgets.preview import Picture


@dataclass
class SourceOpened(Message, bubble=False):
    """The source is open and delivering; ``info`` is the mode actually obtained."""

    stream: int
    info: SourceInfo
    hints: SceneHints
    detail: str = ""
    """What the processor set up, e.g. which calibration and markers it uses."""


@dataclass
class FrameProcessed(Message, bubble=False):
    """A frame went through the screen's processor and is ready to show."""

    stream: int
    picture: Picture
    image: Any
    """The full image the picture was made from (kept only to refit the preview on resize)."""
    overlay: Any
    """The overlay drawn on the picture (likewise)."""
    payload: Any
    frame_index: int
    fps: float
    """Frames processed per second, over the last two seconds."""
    process_ms: float
    """Time the worker spent on this frame (processing and downscaling)."""
    received_s: float
    """``time.monotonic()`` when the frame arrived from the source."""

    def can_replace(self, message: Message) -> bool:
        # Only the newest frame matters: a backlog would only add latency.
        return isinstance(message, FrameProcessed) and message.stream == self.stream


@dataclass
class SourceFailed(Message, bubble=False):
    """The source could not be opened, or stopped with an error; ``error`` is for the user."""

    stream: int
    error: str
    kind: str = ""
    """The error's class name (``CalibrationFileError``, ``SourceError``...)."""


@dataclass
class SourceClosed(Message, bubble=False):
    """The source has been released (after a stop, the end of a file, or an error)."""

    stream: int
    frames: int
    """Frames the source delivered."""
    ended: bool
    """True when the source ran out of frames by itself (end of a file, a finite test source)."""


@dataclass
class CamerasListed(Message, bubble=False):
    """Camera discovery finished."""

    cameras: list[CameraInfo]


@dataclass
class TagsGenerated(Message, bubble=False):
    """Marker files were written."""

    paths: list[Path]
    folder: Path


@dataclass
class TagGenerationFailed(Message, bubble=False):
    """Writing marker files failed; ``error`` is for the user."""

    error: str


@dataclass
class SettingsSaved(Message):
    """The settings file was written (the app posts it to the current screen)."""

    path: Path
