"""What a ``--source`` string names: :class:`SourceSpec`, parsed in this one place.

=================  =============================  =====================================
kind               text                           parameters
=================  =============================  =====================================
synthetic          ``synthetic[:SEED]``           ``seed``
synthetic-board    ``synthetic-board[:SEED]``     ``seed``
picamera2          ``picamera2[:N]``              ``index`` (camera number, from 0)
camera             ``N`` (a camera index)         ``index``
device             ``/dev/video...``              ``path``
images             a folder                       ``path`` (as given: ``~`` not expanded)
video              a file                         ``path``
=================  =============================  =====================================

``str(spec)`` writes the source back in its plain form (``synthetic:007`` parses as, and is written
back as, ``synthetic:7``); settings stay keyed by the text the operator gave.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from posedetector.errors import Hint, InputError, SourceError

SourceKind = Literal["synthetic", "synthetic-board", "picamera2", "camera", "device", "images", "video"]

SYNTHETIC = "synthetic"
SYNTHETIC_BOARD = "synthetic-board"
PICAMERA2 = "picamera2"
DEVICE_PREFIX = "/dev/video"

_SEEDED = (SYNTHETIC, SYNTHETIC_BOARD)
_PATH_KINDS = ("device", "images", "video")

NOT_FOUND_HINT = Hint(
    "use 'synthetic', a camera index (0), /dev/videoN, 'picamera2', a video file or a folder of images "
    "(list cameras with 'posedetector cameras')",
    "use 'synthetic', a camera index (0), /dev/videoN, 'picamera2', a video file or a folder of images "
    "(the Camera screen lists them)",
)


@dataclass(frozen=True)
class SourceSpec:
    """One frame source, as named by a ``--source`` string (see the module docstring for the forms).

    ``seed`` / ``index`` of ``None``: not written in the text (seed 0, camera 0).
    """

    kind: SourceKind
    seed: int | None = None
    index: int | None = None
    path: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in get_args(SourceKind):
            raise InputError(f"unknown source kind {self.kind!r}")
        if self.seed is not None and (self.kind not in _SEEDED or self.seed < 0):
            raise InputError(f"a {self.kind} source has no seed {self.seed}")
        if self.index is not None and (self.kind not in ("picamera2", "camera") or self.index < 0):
            raise InputError(f"a {self.kind} source has no camera number {self.index}")
        if self.kind == "camera" and self.index is None:
            raise InputError("a camera index source needs its index")
        if (self.path is not None) != (self.kind in _PATH_KINDS):
            raise InputError(
                f"a {self.kind} source " + ("needs a path" if self.path is None else "has no path")
            )

    @classmethod
    def parse(cls, text: str) -> SourceSpec:
        """The source ``text`` names (surrounding blanks ignored).

        Paths are told apart by what they are on disk: a folder is ``images``, a file ``video``.
        Raises :class:`InputError` for a malformed string (``synthetic:abc``, ``picamera2:x``, empty) and
        :class:`SourceError` for a path that is neither a file nor a folder; both one line.
        """
        s = text.strip()
        if not s:
            raise InputError(
                "empty --source: give 'synthetic', a camera index, /dev/videoN, a video or a folder"
            )
        name, colon, arg = s.partition(":")
        if name in _SEEDED:
            if not colon:
                return cls(name)  # type: ignore[arg-type]
            if not _whole(arg):
                raise InputError(
                    f"bad source {s!r}: use '{name}' or '{name}:SEED' (SEED a whole number from 0)"
                )
            return cls(name, seed=int(arg))  # type: ignore[arg-type]
        if name == PICAMERA2:
            if not colon:
                return cls("picamera2")
            if not _whole(arg):
                raise InputError(
                    f"bad source {s!r}: use picamera2 or picamera2:N (N = camera number, from 0)"
                )
            return cls("picamera2", index=int(arg))
        if _whole(s):
            return cls("camera", index=int(s))
        if s.startswith(DEVICE_PREFIX):
            return cls("device", path=s)
        where = _expanded(s)
        if where.is_dir():
            return cls("images", path=s)
        if where.is_file():
            return cls("video", path=s)
        raise SourceError(f"source {s!r} not found", hint=NOT_FOUND_HINT)

    def __str__(self) -> str:
        if self.kind in _SEEDED or self.kind == "picamera2":
            number = self.seed if self.kind in _SEEDED else self.index
            return self.kind if number is None else f"{self.kind}:{number}"
        if self.kind == "camera":
            return str(self.index)
        assert self.path is not None
        return self.path

    @property
    def number(self) -> int:
        """The seed of a synthetic source, the camera number of a camera or Pi camera (0 when not given)."""
        return (self.seed if self.kind in _SEEDED else self.index) or 0

    @property
    def file(self) -> Path | None:
        """The folder or video file, ``~`` expanded (``None`` for other kinds)."""
        return _expanded(self.path) if self.kind in ("images", "video") and self.path else None


def _expanded(path: str) -> Path:
    """``path`` with ``~`` expanded; raises :class:`SourceError` for a ``~user`` that does not exist."""
    try:
        return Path(path).expanduser()
    except RuntimeError:  # pathlib's "Could not determine home directory"
        raise SourceError(f"source {path!r} not found: no such user's home", hint=NOT_FOUND_HINT) from None


def _whole(text: str) -> bool:
    """``text`` is a whole number from 0 in ASCII digits (``str.isdigit`` also takes ``²``)."""
    return text.isascii() and text.isdigit()


def is_synthetic(text: str) -> bool:
    """``text`` names the synthetic marker camera: ``synthetic`` or ``synthetic:…`` (not ``synthetic-board``).

    Reads the name only, never the disk, so it cannot fail (it runs on every screen); a malformed
    seed is for :meth:`SourceSpec.parse` to refuse, with the synthetic camera's own message.
    """
    return text.strip().partition(":")[0] == SYNTHETIC
