"""The operator's settings file: one validated JSON file, read at start and written on every change.

Where it is, first match wins:

=============================  ==================================================================
``--settings PATH``            the ``tui`` / ``demo`` flag
``$POSEDETECTOR_SETTINGS``     environment variable (tests point it at a temporary file)
``$XDG_CONFIG_HOME/...``       ``posedetector/settings.json`` under ``$XDG_CONFIG_HOME``, else under
                               ``~/.config``
=============================  ==================================================================

It holds the camera (:class:`~posedetector.io.settings.CameraSettings`), the markers to detect
(:class:`~posedetector.io.settings.TagSettings`), the tag generator's form, the calibration board, the
pan-tilt connection and, per camera, the calibration file to use. Calibrations themselves stay in their
own files (see :mod:`posedetector.io.calibration_files`); the settings only point at them.

A file that is not JSON, or whose values do not validate, is never overwritten: it is renamed to
``settings.json.invalid-YYYYmmdd-HHMMSS`` beside itself, the program starts with defaults and says so.
Writes are atomic (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from posedetector.errors import InputError, PoseDetectorError
from posedetector.io.files import check_output_file, read_input_file, replace_atomically
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.markers import dictionaries
from posedetector.tags import FORMATS, MAX_SIZE_PX, PAPER_MM

SETTINGS_ENV = "POSEDETECTOR_SETTINGS"
SCHEMA_VERSION = 1
BoardKind = Literal["chessboard", "charuco"]


class SettingsError(PoseDetectorError):
    """The settings file cannot be read, parsed, validated or written."""


@dataclass(frozen=True)
class GenerateSettings:
    """The "Generate tags" form, remembered between runs (dictionary and mm come from TagSettings)."""

    ids: str = "0-3"
    """Marker ids, like ``0-9,12``."""
    size_px: int = 400
    """PNG: side of the black square in px."""
    formats: tuple[str, ...] = FORMATS
    paper: str = "a4"
    out_dir: str = "tags"

    def __post_init__(self) -> None:
        if not self.ids.strip():
            raise InputError("ids must not be empty (e.g. 0-3)")
        if not 8 <= self.size_px <= MAX_SIZE_PX:
            raise InputError(f"size_px {self.size_px} is out of range (8..{MAX_SIZE_PX} px)")
        bad = sorted(set(self.formats) - set(FORMATS))
        if bad or not self.formats:
            raise InputError(
                f"formats must be a non-empty subset of {', '.join(FORMATS)}, got {self.formats}"
            )
        if self.paper not in PAPER_MM:
            raise InputError(f"paper must be one of {', '.join(PAPER_MM)}, got {self.paper!r}")
        if not self.out_dir.strip():
            raise InputError("out_dir must not be empty")


@dataclass(frozen=True)
class BoardSettings:
    """The calibration board, counted in squares (a 7 x 5 board has 6 x 4 inner corners)."""

    kind: BoardKind = "charuco"
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    """ChArUco only: side of the markers inside the white squares."""
    dictionary: str = "DICT_5X5_100"
    """ChArUco only: the markers' dictionary."""
    legacy: bool = False
    """ChArUco only: the layout of boards made with OpenCV < 4.6 (and many online generators)."""

    def __post_init__(self) -> None:
        if self.kind not in typing.get_args(BoardKind):
            raise InputError(f"board kind must be chessboard or charuco, got {self.kind!r}")
        for name in ("squares_x", "squares_y"):
            if not 3 <= getattr(self, name) <= 100:
                raise InputError(f"{name} {getattr(self, name)} is out of range (3..100 squares)")
        if not 0 < self.square_mm < 10_000:
            raise InputError(f"square_mm {self.square_mm:g} must be positive")
        if self.kind == "charuco":
            if not 0 < self.marker_mm < self.square_mm:
                raise InputError(
                    f"marker_mm {self.marker_mm:g} must be positive and below square_mm {self.square_mm:g}"
                )
            d = dictionaries.info(self.dictionary)
            object.__setattr__(self, "dictionary", d.name)
            needed = self.squares_x * self.squares_y // 2
            if needed > d.num_ids:
                raise InputError(
                    f"a {self.squares_x}x{self.squares_y} ChArUco board needs {needed} markers, "
                    f"{d.name} has {d.num_ids}"
                )


@dataclass(frozen=True)
class PanTiltSettings:
    """How to reach the pan-tilt unit and where the marker should be held (the original's X, Y, Z)."""

    port: str = "sim://maestro"
    """A serial port (``/dev/ttyACM0``) or ``sim://...`` for the simulated unit."""
    protocol: str = "maestro"
    baud: int = 9600
    target_offset_mm: tuple[float, float, float] = (0.0, 0.0, 300.0)
    """Where the marker should sit in the camera frame, mm."""

    def __post_init__(self) -> None:
        if not self.port.strip():
            raise InputError("pan-tilt port must not be empty (sim://maestro is the simulated unit)")
        if not self.protocol.strip():
            raise InputError("pan-tilt protocol must not be empty")
        if not 300 <= self.baud <= 4_000_000:
            raise InputError(f"baud {self.baud} is out of range (300..4000000)")
        if len(self.target_offset_mm) != 3:
            raise InputError("target_offset_mm needs three values: X, Y, Z")


def _default_camera() -> CameraSettings:
    # 480p keeps the synthetic camera (and a Pi) responsive; the Camera screen offers the others.
    return CameraSettings("synthetic", 640, 480, 30.0)


@dataclass(frozen=True)
class Settings:
    """Everything the operator chose, as saved in the settings file."""

    camera: CameraSettings = field(default_factory=_default_camera)
    camera_name: str = "Synthetic camera (built-in renderer)"
    """What the Camera screen listed the chosen camera as (a device index alone says little)."""
    tags: TagSettings = field(default_factory=TagSettings)
    """The markers to detect (set by "Generate tags")."""
    generate: GenerateSettings = field(default_factory=GenerateSettings)
    board: BoardSettings = field(default_factory=BoardSettings)
    pantilt: PanTiltSettings = field(default_factory=PanTiltSettings)
    calibrations: dict[str, str] = field(default_factory=dict)
    """Camera source (``/dev/video0``, ``picamera2:0``...) -> its calibration file or folder."""
    recordings_dir: str = "recordings"

    def calibration_for(self, source: str) -> str | None:
        """The calibration file saved for ``source``, if any."""
        return self.calibrations.get(source.strip())

    def with_calibration(self, source: str, path: str | os.PathLike[str]) -> Settings:
        """A copy that uses ``path`` as the calibration of ``source``."""
        cals = dict(self.calibrations)
        cals[source.strip()] = str(Path(path).expanduser().resolve())
        return dataclasses.replace(self, calibrations=cals)


# --------------------------------------------------------------------------------------------- JSON


def _field_names(cls: type) -> list[str]:
    # CameraSettings.realtime is a per-command choice, not a setting.
    return [f.name for f in dataclasses.fields(cls) if not (cls is CameraSettings and f.name == "realtime")]


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {name: _plain(getattr(value, name)) for name in _field_names(type(value))}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def settings_to_json(settings: Settings) -> dict[str, Any]:
    """The settings as plain JSON values, with a schema version."""
    return {"version": SCHEMA_VERSION, **_plain(settings)}


def _type_name(value: Any) -> str:
    return {bool: "true/false", int: "a whole number", float: "a number", str: "text"}.get(
        type(value), type(value).__name__
    )


def _convert(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` (parsed JSON) against the type ``hint`` and convert lists/keys as needed."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        others = [a for a in args if a is not type(None)]
        return _convert(value, others[0] if len(others) == 1 else Any, where)
    if origin is Literal:
        if value not in args:
            raise InputError(f"{where}: must be one of {', '.join(map(str, args))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {_type_name(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected a whole number, got {_type_name(value)} {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{where}: expected a number, got {_type_name(value)} {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected text, got {_type_name(value)} {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise InputError(f"{where}: expected a list, got {_type_name(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise InputError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin is dict:
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a mapping, got {_type_name(value)}")
        key_type, value_type = args
        out = {}
        for k, v in value.items():
            if key_type is int:
                try:
                    key: Any = int(k)
                except ValueError:
                    raise InputError(f"{where}: key {k!r} is not a whole number") from None
            else:
                key = k
            out[key] = _convert(v, value_type, _join(where, k))
        return out
    return value


def _join(where: str, key: object) -> str:
    return f"{where}.{key}" if where else str(key)


def _build(cls: Any, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"{where or 'settings'}: expected a mapping, got {_type_name(data)}")
    names = _field_names(cls)
    unknown = sorted(set(data) - set(names))
    if unknown:
        what = ", ".join(_join(where, k) for k in unknown)
        raise InputError(f"unknown setting {what} (known here: {', '.join(names)})")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _convert(v, hints[k], _join(where, k)) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except InputError as e:
        raise InputError(f"{where}: {e}" if where else str(e)) from None


def settings_from_json(data: Any) -> Settings:
    """Validate parsed JSON into :class:`Settings`; missing values take their defaults.

    Raises :class:`~posedetector.errors.InputError` naming the first bad value (``camera.fps: ...``).
    """
    if not isinstance(data, dict):
        raise InputError(f"expected a JSON object at the top, got {_type_name(data)}")
    data = dict(data)
    version = data.pop("version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise InputError(
            f"version {version!r} is not supported (this program reads version {SCHEMA_VERSION})"
        )
    return _build(Settings, data, "")


# --------------------------------------------------------------------------------------------- files


def default_settings_path(env: typing.Mapping[str, str] | None = None) -> Path:
    """``$XDG_CONFIG_HOME/posedetector/settings.json`` (``~/.config`` when unset or not absolute)."""
    env = os.environ if env is None else env
    base = env.get("XDG_CONFIG_HOME", "")
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".config"
    return root / "posedetector" / "settings.json"


def resolve_settings_path(
    flag: str | os.PathLike[str] | None = None, env: typing.Mapping[str, str] | None = None
) -> Path:
    """The settings file to use: the flag, else ``$POSEDETECTOR_SETTINGS``, else the XDG default."""
    env = os.environ if env is None else env
    if flag:
        return Path(flag).expanduser()
    if env.get(SETTINGS_ENV):
        return Path(env[SETTINGS_ENV]).expanduser()
    return default_settings_path(env)


@dataclass
class LoadedSettings:
    """What :func:`load_settings` found: the settings to use and, if the file was bad, what happened."""

    settings: Settings
    path: Path
    problem: str | None = None
    """One line for the user when the file could not be used (``None``: fine or absent)."""
    kept_aside: Path | None = None
    """Where a bad file was moved to."""
    writable: bool = True
    """False when the file exists but could not be read or moved: saving would destroy it."""
    existed: bool = False


def _aside_path(path: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    cand = path.with_name(f"{path.name}.invalid-{stamp}")
    n = 1
    while cand.exists():
        n += 1
        cand = path.with_name(f"{path.name}.invalid-{stamp}-{n}")
    return cand


def load_settings(path: str | os.PathLike[str]) -> LoadedSettings:
    """Read the settings file; a missing file gives defaults, a bad one defaults plus a message.

    A bad file (not JSON, or a value that does not validate) is renamed aside, never overwritten.
    """
    path = Path(path)
    if not path.exists():
        return LoadedSettings(Settings(), path)
    try:
        text = read_input_file(path, None).decode("utf-8")
    except (InputError, UnicodeDecodeError) as e:
        # a device, a FIFO or a huge file is refused unread: never read without end, never moved aside
        reason = e.message.rpartition(": ")[2] if isinstance(e, InputError) else "not UTF-8 text"
        return LoadedSettings(
            Settings(),
            path,
            f"cannot read the settings file {path} ({reason}): using defaults, and changes will not be saved",
            writable=False,
            existed=True,
        )
    try:
        settings = settings_from_json(json.loads(text))
    except json.JSONDecodeError as e:
        reason = f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})"
    except PoseDetectorError as e:
        reason = str(e)
    else:
        return LoadedSettings(settings, path, existed=True)
    aside = _aside_path(path)
    try:
        os.replace(path, aside)
    except OSError as e:
        return LoadedSettings(
            Settings(),
            path,
            f"settings file {path} is {reason}; using defaults. It could not be moved aside ({e.strerror}), "
            "so changes will not be saved until it is fixed or removed",
            writable=False,
            existed=True,
        )
    return LoadedSettings(
        Settings(),
        path,
        f"settings file {path} was unusable: {reason}. Started with defaults; the old file is kept "
        f"as {aside}",
        kept_aside=aside,
        existed=True,
    )


def save_settings(settings: Settings, path: str | os.PathLike[str]) -> Path:
    """Write the settings atomically (temporary file in the same folder, then ``os.replace``)."""
    path = Path(path)
    data = (json.dumps(settings_to_json(settings), indent=2, sort_keys=False) + "\n").encode("utf-8")
    try:
        check_output_file(path, None, make_parents=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        return replace_atomically(path, data, create_mode=0o644)
    except InputError as e:  # a folder, a device, a FIFO there
        raise SettingsError(f"cannot save the settings to {path}: {e.message.rpartition(': ')[2]}") from None
    except OSError as e:
        raise SettingsError(f"cannot save the settings to {path}: {e.strerror or e}") from None


class SettingsStore:
    """The settings in use and their file: every change is validated, then saved at once."""

    def __init__(self, loaded: LoadedSettings) -> None:
        self.path = loaded.path
        self.settings = loaded.settings
        self.problem = loaded.problem
        self.kept_aside = loaded.kept_aside
        self.writable = loaded.writable

    @classmethod
    def open(cls, path: str | os.PathLike[str] | None = None) -> SettingsStore:
        """Load from ``path`` (or the resolved default path)."""
        return cls(load_settings(resolve_settings_path(path)))

    def replace(self, settings: Settings) -> None:
        """Use ``settings`` and save them; raises :class:`SettingsError` if the file cannot be written."""
        self.settings = settings
        if not self.writable:
            raise SettingsError(f"not saved: the settings file {self.path} could not be read or moved aside")
        save_settings(settings, self.path)

    def update(self, **changes: Any) -> Settings:
        """Change some top-level fields (``camera=...``), save, and return the new settings."""
        self.replace(dataclasses.replace(self.settings, **changes))
        return self.settings
