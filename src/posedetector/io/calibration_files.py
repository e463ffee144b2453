"""Camera calibration files: the one place that knows their formats.

Read side (``load_calibration``), told apart by content, not extension (as OpenCV's parser does):

- **ROS camera_info YAML** as ROS ``camera_calibration`` writes it: ``image_width``, ``image_height``,
  ``camera_name``, ``camera_matrix`` / ``distortion_coefficients`` / ``rectification_matrix`` /
  ``projection_matrix`` as ``{rows, cols, data}`` maps, and ``distortion_model`` (``plumb_bob``, 5
  coefficients, or ``rational_polynomial``, 8; ``equidistant`` (fisheye) is rejected).
- **OpenCV FileStorage** YAML, XML or JSON: ``camera_matrix`` and ``distortion_coefficients`` (aliases
  ``cameraMatrix``, ``distCoeffs``, ``dist_coeffs``) as ``!!opencv-matrix`` nodes or plain lists; the
  image size from ``image_width``/``image_height`` or ``image_size``/``imageSize`` ([w, h]).
- **The original system's npy pair** ``calibration_matrix.npy`` + ``distortion_coefficients.npy``, given
  as their folder or either file. :func:`save_npy_pair` adds ``calibration_pair.sha256`` (the two files'
  SHA-256, as ``sha256sum`` writes it); where it exists the reader takes only the pair it names, so a
  write cut short (a kill between the two renames) reads as the old pair or the new one, never a mix.
  A folder without it (as the original system writes) reads as before.

Image size: a :class:`CameraModel` has the size it was calibrated at. A size in the file wins over the
``image_size`` argument; a file without one (the npy pair, some OpenCV files) needs ``image_size``, else
:class:`CalibrationFileError`. :meth:`CameraModel.for_image_size` rescales a model.

Keys not consumed are kept in ``CameraModel.extra`` (matrices as ndarrays), plus
``extra["source_format"]``: one of :data:`FORMATS`.

Write side (``save_calibration``, ``save_npy_pair``): every file reads back exactly with
``load_calibration``; writes are atomic and keep a replaced file as a dated backup.

Every problem raises :class:`CalibrationFileError` with one line naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from posedetector.errors import CalibrationFileError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.files import (
    MAX_INPUT_BYTES,
    check_output_file,
    read_input_file,
    replace_atomically,
    special_kind,
)

# Format names, stored in CameraModel.extra["source_format"] (and SavedFile.format).
ROS_YAML = "ros-yaml"
OPENCV_YAML = "opencv-yaml"
OPENCV_XML = "opencv-xml"
OPENCV_JSON = "opencv-json"
NPY_PAIR = "npy-pair"
FORMATS = (ROS_YAML, OPENCV_YAML, OPENCV_XML, OPENCV_JSON, NPY_PAIR)

# Key names shared by the readers and the writers.
CAMERA_MATRIX_KEYS = ("camera_matrix", "cameraMatrix")
DIST_KEYS = ("distortion_coefficients", "distCoeffs", "dist_coeffs")
IMAGE_SIZE_KEYS = ("image_size", "imageSize")
WIDTH_KEY, HEIGHT_KEY = "image_width", "image_height"
NAME_KEY, DIST_MODEL_KEY = "camera_name", "distortion_model"
NPY_MATRIX_FILE = "calibration_matrix.npy"
NPY_DIST_FILE = "distortion_coefficients.npy"
NPY_FILES = (NPY_MATRIX_FILE, NPY_DIST_FILE)
NPY_MANIFEST = "calibration_pair.sha256"

# ROS distortion_model -> the number of coefficients it has.
ROS_DIST_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}
ROS_FISHEYE_MODELS = ("equidistant",)

MAX_FILE_BYTES = MAX_INPUT_BYTES
_NUMERIC = (cv2.FileNode_INT, cv2.FileNode_REAL)
_NODE_KINDS = {
    cv2.FileNode_NONE: "nothing",
    cv2.FileNode_INT: "an integer",
    cv2.FileNode_REAL: "a number",
    cv2.FileNode_STRING: "a string",
    cv2.FileNode_SEQ: "a list",
    cv2.FileNode_MAP: "a mapping",
}

Size = tuple[int, int]


class _Fail(Exception):
    """A problem in the file; load_calibration prefixes the path and raises CalibrationFileError."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# --------------------------------------------------------------------------------------------- readers


def load_calibration(path: str | os.PathLike[str], image_size: Size | None = None) -> CameraModel:
    """Load a calibration file (ROS YAML, OpenCV YAML/XML/JSON, or the npy pair's folder or one of its files).

    ``image_size`` (width, height) is used only when the file records no size; see the module docstring.
    Raises :class:`CalibrationFileError` (one line naming the file) for anything wrong.
    """
    p = Path(path).expanduser()
    where = str(p)
    try:
        return _load(p, where, image_size)
    except CalibrationFileError as e:
        msg = _one_line(str(e))
        raise CalibrationFileError(msg if p.name in msg else f"{where}: {msg}") from e
    except _Fail as e:
        raise CalibrationFileError(f"{where}: {_one_line(str(e))}") from e
    except (cv2.error, ValueError, TypeError, OSError, EOFError) as e:
        raise CalibrationFileError(f"{where}: cannot read calibration: {_one_line(str(e))}") from e


def _load(p: Path, where: str, image_size: Size | None) -> CameraModel:
    if p.is_dir():
        return _read_npy_pair(p, where, image_size)
    if not p.exists():
        raise _Fail("no such file or folder")
    if p.suffix.lower() == ".npy":
        if p.name not in (NPY_MATRIX_FILE, NPY_DIST_FILE):
            raise _Fail(f"unknown .npy file: expected {NPY_MATRIX_FILE} or {NPY_DIST_FILE} (or their folder)")
        return _read_npy_pair(p.parent, where, image_size)
    return _read_filestorage(p, where, image_size)


def _read_npy_pair(folder: Path, where: str, image_size: Size | None) -> CameraModel:
    """The original system's calibration_matrix.npy + distortion_coefficients.npy (no image size stored)."""
    pair = _pair_bytes(folder)
    missing = [name for name, data in pair.items() if data is None]
    if missing:
        raise _Fail(
            f"no calibration here: missing {' and '.join(missing)} (expected the pair "
            f"{NPY_MATRIX_FILE} + {NPY_DIST_FILE}, or a ROS/OpenCV calibration file)"
        )
    k = _load_npy(NPY_MATRIX_FILE, pair[NPY_MATRIX_FILE])
    d = _load_npy(NPY_DIST_FILE, pair[NPY_DIST_FILE])
    if k.size != 9:
        raise _Fail(f"{NPY_MATRIX_FILE} must hold a 3x3 matrix, got shape {k.shape}")
    if d.ndim > 1 and min(d.shape) != 1:
        raise _Fail(f"{NPY_DIST_FILE} must hold a vector, got shape {d.shape}")
    if image_size is None:
        raise _Fail(
            f"{NPY_MATRIX_FILE} + {NPY_DIST_FILE} do not record the image size they were "
            "calibrated at; the frame size must be given (image_size=(width, height))"
        )
    return _model(k, d, image_size, folder.name or "camera", where, {"source_format": NPY_PAIR})


def _staged_path(path: Path) -> Path:
    """Where :func:`save_npy_pair` puts a new file of the pair before the manifest commits it."""
    return path.with_name(f".{path.name}.new")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read_if_there(path: Path) -> bytes | None:
    if not path.exists():
        return None
    return read_input_file(path, None, MAX_FILE_BYTES, error=CalibrationFileError)


def _read_manifest(folder: Path) -> dict[str, str] | None:
    """The SHA-256 per file of the pair, from ``calibration_pair.sha256``; None when there is none."""
    data = _read_if_there(folder / NPY_MANIFEST)
    if data is None:
        return None
    sums: dict[str, str] = {}
    for line in data.decode("utf-8", "replace").splitlines():
        m = re.fullmatch(r"([0-9a-f]{64}) [ *](\S+)", line.strip())
        if m and m.group(2) in NPY_FILES:
            sums[m.group(2)] = m.group(1)
    if set(sums) != set(NPY_FILES):
        raise _Fail(f"{NPY_MANIFEST} does not list the SHA-256 of {NPY_MATRIX_FILE} and {NPY_DIST_FILE}")
    return sums


def _not_older(staged: Path, live: Path) -> bool:
    """``staged`` is at least as new as ``live`` (or ``live`` is gone): a file written over the pair
    after an interrupted write of ours (the original system saving its own) wins over our staged copy."""
    try:
        return staged.stat().st_mtime_ns >= live.stat().st_mtime_ns
    except FileNotFoundError:
        return True


def _pair_bytes(folder: Path) -> dict[str, bytes | None]:
    """The pair's bytes (None: missing). With a manifest, each file is the one with the listed checksum:
    the file itself, or its staged copy when a write was cut short after the manifest committed it."""
    sums = _read_manifest(folder)
    pair = {name: _read_if_there(folder / name) for name in NPY_FILES}
    if sums is None:
        return pair
    stale = []
    for name in NPY_FILES:
        data = pair[name]
        if data is not None and _sha256(data) == sums[name]:
            continue
        staged = _read_if_there(_staged_path(folder / name))
        fresh = _not_older(_staged_path(folder / name), folder / name)
        if staged is not None and _sha256(staged) == sums[name] and fresh:
            pair[name] = staged
        else:
            stale.append(name)
    if len(stale) == 1:
        (other,) = set(NPY_FILES) - set(stale)
        raise _Fail(
            f"{stale[0]} is not the one written with {other} (its SHA-256 differs from {NPY_MANIFEST}): "
            "one file of the pair was replaced on its own; calibrate again or restore it from its backup"
        )
    # Both differ: another program (the original system) wrote a whole new pair over ours.
    return pair


def _load_npy(name: str, data: bytes) -> np.ndarray:
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise _Fail(f"{name} is not a valid .npy array ({_one_line(str(e))})") from e
    if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
        raise _Fail(f"{name} does not hold a numeric array")
    return arr.astype(np.float64)


def _read_filestorage(p: Path, where: str, image_size: Size | None) -> CameraModel:
    """ROS camera_info YAML or OpenCV FileStorage YAML/XML/JSON, parsed by cv2.FileStorage."""
    raw = read_input_file(p, "calibration file", MAX_FILE_BYTES, error=CalibrationFileError)
    if raw.startswith(b"\x93NUMPY"):
        raise _Fail(f"is NumPy data: name the pair {NPY_MATRIX_FILE} + {NPY_DIST_FILE} or pass their folder")
    try:
        text = raw.decode("utf-8").lstrip("\ufeff")
    except UnicodeDecodeError:
        text = None
    if text is None or "\x00" in text:
        raise _Fail("not a calibration file (binary data, expected ROS/OpenCV YAML, XML or JSON text)")
    if not text.strip():
        raise _Fail("file is empty")
    head = text.lstrip()[:1]
    syntax = OPENCV_XML if head == "<" else OPENCV_JSON if head == "{" else OPENCV_YAML
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except Exception as e:  # cv2 raises cv2.error, or SystemError wrapping it
        raise _Fail(f"cannot parse as {syntax.split('-')[1].upper()}: {_cv_reason(e)}") from e
    try:
        if not fs.isOpened():
            raise _Fail(f"cannot parse as {syntax.split('-')[1].upper()}")
        return _model_from_root(fs.root(), p, where, syntax, image_size)
    finally:
        fs.release()


def _cv_reason(e: BaseException) -> str:
    """The useful tail of an OpenCV parse error ('Missing , between the elements')."""
    err = e.__cause__ if isinstance(e.__cause__, cv2.error) else e
    text = _one_line(str(err))
    m = re.search(r"Parsing error\) \w+ in function '(?:[^']*?\(\d+\): )?(.*)'", text)
    return m.group(1) if m else re.sub(r"^OpenCV\([^)]*\) \S+ error: ", "", text)


def _model_from_root(
    root: cv2.FileNode, p: Path, where: str, syntax: str, image_size: Size | None
) -> CameraModel:
    if not root.isMap():
        raise _Fail(f"expected a mapping of calibration keys at the top level, got {_kind(root)}")
    keys = list(root.keys())
    kkey = _first_key(keys, CAMERA_MATRIX_KEYS)
    dkey = _first_key(keys, DIST_KEYS)
    if kkey is None or dkey is None:
        wanted = (("camera matrix", kkey, CAMERA_MATRIX_KEYS), ("distortion coefficients", dkey, DIST_KEYS))
        absent = [(n, names[0]) for n, k, names in wanted if k is None]
        raise _Fail(
            f"not a camera calibration: no {' and '.join(n for n, _ in absent)} (expected "
            f"{' and '.join(repr(k) for _, k in absent)}; found keys: {', '.join(keys) or 'none'})"
        )
    k = _read_matrix(root.getNode(kkey), kkey)
    if k.shape not in ((3, 3), (9,)):
        raise _Fail(f"'{kkey}' must be a 3x3 matrix, got {'x'.join(map(str, k.shape))}")
    d = _read_matrix(root.getNode(dkey), dkey)
    if d.ndim > 1 and min(d.shape) != 1:
        raise _Fail(f"'{dkey}' must be a vector, got {'x'.join(map(str, d.shape))}")
    for key, arr in ((kkey, k), (dkey, d)):
        if not np.all(np.isfinite(arr)):
            raise _Fail(f"'{key}' contains a non-finite number")
    used = {kkey, dkey, WIDTH_KEY, HEIGHT_KEY, NAME_KEY, *IMAGE_SIZE_KEYS}
    stored = _stored_size(root, keys)
    fmt = syntax
    if DIST_MODEL_KEY in keys:
        fmt = ROS_YAML if syntax == OPENCV_YAML else syntax
        _check_ros_model(root.getNode(DIST_MODEL_KEY), d.size)
    name_node = root.getNode(NAME_KEY)
    name = name_node.string().strip() if name_node.isString() else ""
    extra: dict[str, Any] = {key: _to_python(root.getNode(key)) for key in keys if key not in used}
    extra["source_format"] = fmt
    size = stored if stored is not None else image_size
    if size is None:
        raise _Fail(
            f"the file does not record the image size ({WIDTH_KEY}/{HEIGHT_KEY}); "
            "the frame size must be given (image_size=(width, height))"
        )
    return _model(k, d, size, name or p.stem, where, extra)


def _check_ros_model(node: cv2.FileNode, n_coeffs: int) -> None:
    model = node.string().strip().lower() if node.isString() else ""
    if model in ROS_FISHEYE_MODELS:
        raise _Fail(
            f"distortion_model '{model}' is a fisheye model, which is not supported yet "
            "(calibrate with plumb_bob or rational_polynomial)"
        )
    if model not in ROS_DIST_MODELS:
        raise _Fail(
            f"unsupported distortion_model '{node.string() if node.isString() else _kind(node)}' "
            f"(supported: {', '.join(ROS_DIST_MODELS)})"
        )
    if n_coeffs != ROS_DIST_MODELS[model]:
        raise _Fail(
            f"distortion_model {model} has {ROS_DIST_MODELS[model]} coefficients, "
            f"but distortion_coefficients has {n_coeffs}"
        )


def _stored_size(root: cv2.FileNode, keys: list[str]) -> Size | None:
    has_w, has_h = WIDTH_KEY in keys, HEIGHT_KEY in keys
    if has_w or has_h:
        if not (has_w and has_h):
            present, absent = (WIDTH_KEY, HEIGHT_KEY) if has_w else (HEIGHT_KEY, WIDTH_KEY)
            raise _Fail(f"has {present} but not {absent}")
        return _read_int(root.getNode(WIDTH_KEY), WIDTH_KEY), _read_int(root.getNode(HEIGHT_KEY), HEIGHT_KEY)
    skey = _first_key(keys, IMAGE_SIZE_KEYS)
    if skey is None:
        return None
    s = _read_matrix(root.getNode(skey), skey).ravel()
    if s.size != 2 or not np.all(s == np.round(s)):
        raise _Fail(f"'{skey}' must be two integers [width, height], got {s.tolist()}")
    return int(s[0]), int(s[1])


def _first_key(keys: list[str], names: tuple[str, ...]) -> str | None:
    return next((n for n in names if n in keys), None)


def _kind(node: cv2.FileNode) -> str:
    return _NODE_KINDS.get(node.type(), "an unknown value")


def _read_int(node: cv2.FileNode, key: str) -> int:
    if node.type() in _NUMERIC:
        v = node.real()
        if np.isfinite(v) and v == int(v):
            return int(v)
    text = node.string() if node.isString() else _kind(node)
    raise _Fail(f"'{key}' must be an integer, got {text!r}")


def _read_numbers(node: cv2.FileNode, key: str) -> np.ndarray:
    """A list of numbers, or a list of equally long lists of numbers (nested lists become 2-D)."""
    items = [node.at(i) for i in range(node.size())]
    if items and all(it.isSeq() for it in items):
        rows = [_read_numbers(it, key) for it in items]
        if any(r.ndim != 1 or r.size != rows[0].size for r in rows):
            raise _Fail(f"'{key}' has rows of different lengths")
        return np.array(rows)
    out = np.empty(len(items))
    for i, it in enumerate(items):
        if it.type() not in _NUMERIC:
            got = repr(it.string()) if it.isString() else _kind(it)
            raise _Fail(f"'{key}' must contain numbers, element {i} is {got}")
        out[i] = it.real()
    return out


def _read_matrix(node: cv2.FileNode, key: str) -> np.ndarray:
    """An opencv-matrix / ROS ``{rows, cols, data}`` map, an opencv-nd-matrix, or a plain (nested) list."""
    if node.isSeq():
        return _read_numbers(node, key)
    if not node.isMap():
        raise _Fail(f"'{key}' must be a matrix (rows, cols, data) or a list of numbers, got {_kind(node)}")
    sub = list(node.keys())
    if "data" not in sub or not node.getNode("data").isSeq():
        raise _Fail(f"'{key}' has no 'data' list")
    data = _read_numbers(node.getNode("data"), f"{key}.data").ravel()
    if "rows" in sub or "cols" in sub:
        if not ("rows" in sub and "cols" in sub):
            raise _Fail(f"'{key}' needs both 'rows' and 'cols'")
        rows = _read_int(node.getNode("rows"), f"{key}.rows")
        cols = _read_int(node.getNode("cols"), f"{key}.cols")
        if rows < 0 or cols < 0 or rows * cols != data.size:
            n = rows * cols
            raise _Fail(f"'{key}': rows x cols = {rows}x{cols} = {n} but data has {data.size} numbers")
        return data.reshape(rows, cols)
    if "sizes" in sub:
        sizes_node = node.getNode("sizes")
        sizes = (
            [int(v) for v in _read_numbers(sizes_node, f"{key}.sizes").ravel()]
            if sizes_node.isSeq()
            else [_read_int(sizes_node, f"{key}.sizes")]
        )
        if int(np.prod(sizes)) != data.size:
            raise _Fail(f"'{key}' says sizes {sizes} but has {data.size} numbers")
        return data.reshape(sizes)
    return data


def _to_python(node: cv2.FileNode) -> Any:
    """A FileNode as plain Python (matrices as ndarrays), for CameraModel.extra."""
    t = node.type()
    if t == cv2.FileNode_INT:
        return int(node.real())
    if t == cv2.FileNode_REAL:
        return float(node.real())
    if t == cv2.FileNode_STRING:
        return node.string()
    if t == cv2.FileNode_SEQ:
        return [_to_python(node.at(i)) for i in range(node.size())]
    if t == cv2.FileNode_MAP:
        sub = list(node.keys())
        if "data" in sub:
            try:
                return _read_matrix(node, "extra")
            except _Fail:
                pass
        return {k: _to_python(node.getNode(k)) for k in sub}
    return None


def _model(
    k: np.ndarray, d: np.ndarray, size: Size, name: str, where: str, extra: dict[str, Any]
) -> CameraModel:
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError) as e:
        raise _Fail(f"image size must be (width, height), got {size!r}") from e
    return CameraModel(k.reshape(3, 3), d.ravel(), (w, h), name=name, source_file=where, extra=extra)


# --------------------------------------------------------------------------------------------- writers

# Writer choices: ROS camera_info YAML (the default), OpenCV FileStorage (YAML, or XML/JSON by extension).
ROS = "ros"
OPENCV = "opencv"
WRITE_FORMATS = (ROS, OPENCV)
BACKUP_TIME_FORMAT = "%Y-%m-%dT%H%M%S"
# Keys the writers own; quality figures (``report``) may not reuse them.
_RESERVED_KEYS = {
    WIDTH_KEY,
    HEIGHT_KEY,
    NAME_KEY,
    DIST_MODEL_KEY,
    "rectification_matrix",
    "projection_matrix",
    *CAMERA_MATRIX_KEYS,
    *DIST_KEYS,
    *IMAGE_SIZE_KEYS,
}
_KEY_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_PLAIN_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_./-]*$")
ReportValue = int | float | str


@dataclass(frozen=True)
class SavedFile:
    """A file written: where, the dated backup of the file it replaced (None if there was none), format."""

    path: Path
    backup: Path | None
    format: str


def save_calibration(
    model: CameraModel,
    path: str | os.PathLike[str],
    fmt: str = ROS,
    report: Mapping[str, ReportValue] | None = None,
) -> SavedFile:
    """Write ``model`` as ROS camera_info YAML (``fmt="ros"``) or OpenCV FileStorage (``"opencv"``).

    ROS: the keys ROS ``camera_calibration`` writes; ``plumb_bob`` for 5 coefficients (4 are written
    as 5 with k3 = 0), ``rational_polynomial`` for 8. OpenCV: ``!!opencv-matrix`` nodes plus image size
    and camera_name, YAML unless ``path`` ends in .xml or .json. Numbers are in full precision, so the
    file reads back exactly. ``report`` adds flat figures (int, float, str) as extra keys.

    Atomic; an existing file with other bytes is kept as ``NAME.<its mtime>.EXT``, e.g.
    ``c920.2026-12-12T071530.yaml`` (returned as ``backup``). Raises :class:`CalibrationFileError`.
    """
    p = Path(path).expanduser()
    extras = _check_report(report or {}, p)
    if fmt == ROS:
        data = _ros_yaml(model, extras, p).encode("utf-8")
        written = ROS_YAML
    elif fmt == OPENCV:
        written = {".xml": OPENCV_XML, ".json": OPENCV_JSON}.get(p.suffix.lower(), OPENCV_YAML)
        data = _opencv_text(model, extras, written).encode("utf-8")
    else:
        raise CalibrationFileError(
            f"{p}: unknown calibration format {fmt!r} (use {' or '.join(WRITE_FORMATS)})"
        )
    return SavedFile(p, write_atomic(p, data), written)


def save_npy_pair(model: CameraModel, folder: str | os.PathLike[str]) -> list[SavedFile]:
    """The original system's ``calibration_matrix.npy`` (3x3) + ``distortion_coefficients.npy`` (1xN)
    in ``folder`` (created if needed), with a dated backup of an old file that differs, and
    ``calibration_pair.sha256``.

    Written as a unit: the new files are staged beside the old ones, the manifest (one atomic write)
    commits them, then each is renamed into place. :func:`load_calibration` reads the old pair until
    the manifest is replaced and the new pair after, even when the process dies between the renames;
    the next write finishes such an interrupted one first. Raises :class:`CalibrationFileError`.
    """
    f = Path(folder).expanduser()
    if f.exists() and not f.is_dir():
        raise CalibrationFileError(
            f"{f}: is {special_kind(f) or 'a file'}; "
            f"--npy needs a folder for {NPY_MATRIX_FILE} + {NPY_DIST_FILE}"
        )
    new: dict[str, bytes] = {}
    arrays = {NPY_MATRIX_FILE: model.camera_matrix, NPY_DIST_FILE: model.dist_coeffs.reshape(1, -1)}
    for name, arr in arrays.items():
        buf = io.BytesIO()
        np.save(buf, np.asarray(arr, np.float64), allow_pickle=False)
        new[name] = buf.getvalue()
    try:
        f.mkdir(parents=True, exist_ok=True)
        for name in (*NPY_FILES, NPY_MANIFEST):
            check_output_file(f / name, "--npy", error=CalibrationFileError)
        _finish_interrupted_pair(f)
        old = {name: _read_if_there(f / name) for name in NPY_FILES}
        changed = [name for name in NPY_FILES if old[name] != new[name]]
        backups: dict[str, Path | None] = dict.fromkeys(NPY_FILES)
        for name in changed:
            mode = (f / name).stat().st_mode & 0o777 if old[name] is not None else 0o644
            replace_atomically(_staged_path(f / name), new[name], create_mode=0o600, chmod=mode)
            if old[name] is not None:  # before the commit: once it is made, the old file may go any time
                backups[name] = _link_backup(f / name, backup_path(f / name))
        manifest = "".join(f"{_sha256(new[name])}  {name}\n" for name in NPY_FILES).encode()
        replace_atomically(f / NPY_MANIFEST, manifest, create_mode=0o644)  # the commit
        for name in changed:
            os.replace(_staged_path(f / name), f / name)
    except OSError as e:
        raise CalibrationFileError(f"cannot write {f}: {e.strerror or e}") from None
    return [SavedFile(f / name, backups[name], NPY_PAIR) for name in NPY_FILES]


def _finish_interrupted_pair(folder: Path) -> None:
    """Rename into place a staged file the manifest already names (a write cut short after its commit),
    and remove staged or temporary files of a write cut short before it."""
    sums = _read_manifest(folder)
    for name in NPY_FILES:
        staged = _staged_path(folder / name)
        if staged.exists():
            data = _read_if_there(staged)
            ours = sums is not None and data is not None and _sha256(data) == sums[name]
            if ours and _not_older(staged, folder / name):
                os.replace(staged, folder / name)
            else:
                staged.unlink()
    for name in (*NPY_FILES, NPY_MANIFEST):
        for tmp in folder.glob(f".{name}*.tmp"):  # replace_atomically's, left by a kill
            with contextlib.suppress(OSError):
                tmp.unlink()


def _link_backup(path: Path, backup: Path) -> Path:
    """``backup`` as a hard link to ``path`` (a copy where the filesystem has no hard links)."""
    try:
        os.link(path, backup)
    except OSError:  # filesystems without hard links
        shutil.copy2(path, backup)
    return backup


def backup_path(path: Path) -> Path:
    """Where :func:`write_atomic` keeps the current ``path``: its name with the file's modification time."""
    stamp = datetime.fromtimestamp(path.stat().st_mtime).strftime(BACKUP_TIME_FORMAT)
    stem, suffix = (path.stem, path.suffix) if path.suffix else (path.name, "")
    cand = path.with_name(f"{stem}.{stamp}{suffix}")
    n = 2
    while cand.exists():
        cand = path.with_name(f"{stem}.{stamp}-{n}{suffix}")
        n += 1
    return cand


def write_atomic(path: str | os.PathLike[str], data: bytes, keep_backup: bool = True) -> Path | None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``, so ``path`` always holds
    either the old or the new content. With ``keep_backup`` an existing, different file is first linked
    (or copied) to :func:`backup_path`; returns that backup's path, else None. ``path`` must be a
    regular file or a new one (see :func:`~posedetector.io.files.check_output_file`): a device, FIFO
    or folder raises :class:`CalibrationFileError` before anything is read or written."""
    p = Path(path)
    check_output_file(p, None, make_parents=True, error=CalibrationFileError)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        backup = None
        mode = 0o644  # mkstemp makes 0600; calibrations are meant to be read by other tools and users
        if p.exists():
            st = p.stat()
            if st.st_size == len(data) and _read_if_there(p) == data:
                return None
            mode = st.st_mode & 0o777
            if keep_backup:
                backup = backup_path(p)

        def link_backup() -> None:
            if backup is not None:
                _link_backup(p, backup)

        replace_atomically(p, data, create_mode=0o600, chmod=mode, before_replace=link_backup)
        return backup
    except OSError as e:
        raise CalibrationFileError(f"cannot write {p}: {e.strerror or e}") from None


def _check_report(report: Mapping[str, ReportValue], p: Path) -> dict[str, ReportValue]:
    out: dict[str, ReportValue] = {}
    for key, value in report.items():
        if not _KEY_RE.match(key) or key in _RESERVED_KEYS:
            raise CalibrationFileError(
                f"{p}: {key!r} cannot be a quality key (lower_case, not a calibration key)"
            )
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise CalibrationFileError(
                f"{p}: quality key {key!r} must be a number or a string, got {value!r}"
            )
        if isinstance(value, float) and not np.isfinite(value):
            raise CalibrationFileError(f"{p}: quality key {key!r} is not finite")
        out[key] = value
    return out


def _ros_dist(model: CameraModel, p: Path) -> tuple[str, np.ndarray]:
    d = model.dist_coeffs
    if d.size == 4:
        d = np.append(d, 0.0)
    for name, n in ROS_DIST_MODELS.items():
        if d.size == n:
            return name, d
    raise CalibrationFileError(
        f"{p}: ROS camera_info holds 5 (plumb_bob) or 8 (rational_polynomial) distortion coefficients, "
        f"this model has {model.dist_coeffs.size}: use --format opencv"
    )


def _yaml_float(x: float) -> str:
    """Shortest round-trip repr, always with a '.' before any exponent (YAML 1.1 floats, as PyYAML reads)."""
    s = repr(float(x))
    mant, e, exp = s.partition("e")
    if "." not in mant:
        mant += ".0"
    if e and exp[0] not in "+-":
        exp = "+" + exp
    return mant + (f"e{exp}" if e else "")


def _yaml_str(s: str) -> str:
    if _PLAIN_NAME_RE.match(s) and s.lower() not in ("true", "false", "yes", "no", "null", "on", "off", "~"):
        return s
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _yaml_value(v: ReportValue) -> str:
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _yaml_float(v)
    return '"' + " ".join(str(v).split()).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _ros_yaml(model: CameraModel, extras: Mapping[str, ReportValue], p: Path) -> str:
    dist_model, d = _ros_dist(model, p)
    k = model.camera_matrix
    new_k, _ = cv2.getOptimalNewCameraMatrix(k, d, model.image_size, 0.0)
    proj = np.zeros((3, 4))
    proj[:, :3] = new_k

    def matrix(name: str, m: np.ndarray) -> str:
        m = np.atleast_2d(m)
        data = ", ".join(_yaml_float(v) for v in m.ravel())
        return f"{name}:\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  data: [{data}]\n"

    w, h = model.image_size
    text = (
        f"image_width: {w}\n"
        f"image_height: {h}\n"
        f"camera_name: {_yaml_str(model.name)}\n"
        + matrix("camera_matrix", k)
        + f"distortion_model: {dist_model}\n"
        + matrix("distortion_coefficients", d.reshape(1, -1))
        + matrix("rectification_matrix", np.eye(3))
        + matrix("projection_matrix", proj)
    )
    if extras:
        text += "# calibration quality (posedetector); ROS tools ignore these keys\n"
        text += "".join(f"{key}: {_yaml_value(v)}\n" for key, v in extras.items())
    return text


def _opencv_text(model: CameraModel, extras: Mapping[str, ReportValue], fmt: str) -> str:
    flag = {OPENCV_XML: cv2.FILE_STORAGE_FORMAT_XML, OPENCV_JSON: cv2.FILE_STORAGE_FORMAT_JSON}.get(
        fmt, cv2.FILE_STORAGE_FORMAT_YAML
    )
    fs = cv2.FileStorage("calibration", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | flag)
    w, h = model.image_size
    fs.write(WIDTH_KEY, w)
    fs.write(HEIGHT_KEY, h)
    fs.write(NAME_KEY, model.name)
    fs.write(CAMERA_MATRIX_KEYS[0], model.camera_matrix)
    fs.write(DIST_KEYS[0], model.dist_coeffs.reshape(1, -1))
    for key, v in extras.items():
        fs.write(key, v if not isinstance(v, str) else " ".join(v.split()))
    return fs.releaseAndGetString()


# --------------------------------------------------------------------------------------------- display


def calibration_to_summary(model: CameraModel) -> dict[str, Any]:
    """Plain values for display: name, size (w, h), fx, fy, cx, cy (px), dist (list), source file."""
    k = model.camera_matrix
    return {
        "name": model.name,
        "size": model.image_size,
        "fx": float(k[0, 0]),
        "fy": float(k[1, 1]),
        "cx": float(k[0, 2]),
        "cy": float(k[1, 2]),
        "dist": [float(v) for v in model.dist_coeffs],
        "source_file": model.source_file,
    }


def safe_name(text: str) -> str:
    """A camera name usable as a file name: letters, digits, '_', '-', '.'."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", text.strip()).strip("._")
    return name or "camera"
