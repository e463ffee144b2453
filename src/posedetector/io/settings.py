"""Typed, validated settings shared by the CLI and (later) every TUI screen."""

from __future__ import annotations

from dataclasses import dataclass, field

from posedetector.errors import InputError
from posedetector.markers import dictionaries

RESOLUTIONS: dict[str, tuple[int, int]] = {"480p": (640, 480), "720p": (1280, 720), "1080p": (1920, 1080)}


@dataclass(frozen=True)
class CameraSettings:
    """Which frame source to open and the mode to ask it for.

    ``source`` is ``synthetic``, a camera index (``0``), a device path (``/dev/video0``),
    ``picamera2`` (or ``picamera2:N``), a video file or a folder of images.
    ``width``/``height``/``fps`` of ``None`` mean "whatever the source gives by default".
    """

    source: str = "synthetic"
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    fourcc: str | None = "MJPG"
    realtime: bool | None = None
    """Pace file and synthetic sources at their frame rate (``None``: the command decides)."""

    def __post_init__(self) -> None:
        if not str(self.source).strip():
            raise InputError(
                "empty --source: give 'synthetic', a camera index, /dev/videoN, a video or a folder"
            )
        for name in ("width", "height"):
            v = getattr(self, name)
            if v is not None and not 16 <= v <= 16384:
                raise InputError(f"--resolution: {name} {v} px is out of range (16..16384)")
        if (self.width is None) != (self.height is None):
            raise InputError("--resolution needs both a width and a height (WIDTHxHEIGHT)")
        if self.fps is not None and not 0 < self.fps <= 1000:
            raise InputError(f"--fps {self.fps:g} is out of range (0..1000]")
        if self.fourcc is not None and len(self.fourcc) != 4:
            raise InputError(f"--fourcc {self.fourcc!r} must be 4 characters, like MJPG or YUYV")

    @staticmethod
    def parse_resolution(text: str) -> tuple[int, int]:
        """``480p``/``720p``/``1080p`` or ``WIDTHxHEIGHT``."""
        t = text.strip().lower()
        if t in RESOLUTIONS:
            return RESOLUTIONS[t]
        try:
            w, h = (int(x) for x in t.split("x"))
        except ValueError:
            raise InputError(f"bad resolution {text!r}: use 480p, 720p, 1080p or WIDTHxHEIGHT") from None
        return w, h


MARKER_MM_RANGE = (0.1, 100_000.0)
"""The sides (mm) a marker may have: the smallest any camera could measure, the largest a table holds."""


def _check_side(side_mm: float, what: str) -> None:
    low, high = MARKER_MM_RANGE
    if not low <= side_mm <= high:  # also false for NaN
        raise InputError(f"{what} must be positive, in {low:g}..{high:g} mm, got {side_mm:g}")


@dataclass(frozen=True)
class TagSettings:
    """Which markers to look for: a dictionary, a default side and optional per-id sides (mm)."""

    dictionary: str = "DICT_6X6_250"
    marker_mm: float = 50.0
    marker_sizes_mm: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = dictionaries.info(self.dictionary)
        object.__setattr__(self, "dictionary", d.name)
        _check_side(self.marker_mm, "marker side (--marker-mm)")
        for marker_id, side in self.marker_sizes_mm.items():
            dictionaries.check_id(d.name, marker_id)
            _check_side(side, f"marker side of id {marker_id} (--marker-size)")

    def side_mm(self, marker_id: int) -> float:
        return self.marker_sizes_mm.get(marker_id, self.marker_mm)

    @staticmethod
    def parse_marker_size(text: str) -> tuple[int, float]:
        """Parse ``ID=MM`` (``--marker-size 7=30``)."""
        try:
            i, mm = text.split("=", 1)
            return int(i), float(mm)
        except ValueError:
            raise InputError(f"bad --marker-size {text!r}: expected ID=MM, like 7=30") from None
