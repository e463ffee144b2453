"""The files a command reads and writes: which paths may be used, and atomic writes.

:func:`check_output_file` and :func:`check_input_file` are the one answer to "may I write this output"
and "may I read this input": an output is ``-`` (stdout), a regular file, or a new file; an input is a
regular file of a sane size. A device (``/dev/zero``, ``/dev/null``), a FIFO, a socket or a folder is
refused before anything is opened, so nothing is read without end, a device node is never replaced by
a regular file, and nothing blocks on a FIFO.

:func:`replace_atomically`: a file always holds either its old or its new content, never half of one.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from collections.abc import Callable, Iterable
from pathlib import Path

from posedetector.errors import InputError, PoseDetectorError

MAX_INPUT_BYTES = 64 * 1024 * 1024
"""The largest input file read whole (bytes). Calibration, object and settings files are a few KB;
64 MB is thousands of times that, yet small enough to read into memory on a Raspberry Pi."""

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
)


def special_kind(path: str | os.PathLike[str]) -> str | None:
    """What ``path`` is when it exists but is not a regular file ("a folder", "a character device",
    "a FIFO (named pipe)", ...), following symbolic links; None for a regular file or nothing there."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    return None if stat.S_ISREG(mode) else _kind_of(mode)


def _kind_of(mode: int) -> str:
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def _where(flag: str | None, path: str | os.PathLike[str]) -> str:
    return f"{flag} {path}" if flag else str(path)


def check_output_file(
    path: str | os.PathLike[str],
    flag: str | None,
    *,
    make_parents: bool = False,
    stream: bool = False,
    error: type[PoseDetectorError] = InputError,
) -> None:
    """Raises ``error`` (one line naming ``flag`` and ``path``) unless ``path`` may be written as a file.

    Allowed: ``-`` (stdout), an existing regular file we may write, or a new file whose folder exists
    (with ``make_parents``: whose nearest existing ancestor is a folder, the rest to be created).
    Refused: a folder, a device, a FIFO, a socket (symbolic links followed), a missing folder, no
    permission. With ``stream`` (a writer that only opens and appends, such as the pose sinks) a
    device or a FIFO is allowed too: ``/dev/null``, ``/dev/stdout``, ``>(cmd)``. Nothing is opened
    or created.
    """
    if str(path) == "-":
        return
    target = Path(path)
    where = _where(flag, path)
    kind = special_kind(target)
    if kind == "a folder":
        raise error(f"cannot write {where}: it is a folder, give a file name")
    if kind is not None and stream:
        return
    if kind is not None:
        raise error(f"cannot write {where}: it is {kind}, not a regular file")
    if target.exists():
        if not os.access(target, os.W_OK):
            raise error(f"cannot write {where}: Permission denied")
        return
    parent = target.parent
    if make_parents:
        parent = next((q for q in target.parents if q.exists()), Path("."))
    if not parent.is_dir():
        problem = f"{parent} is {special_kind(parent) or 'a file'}, not a folder"
        problem = problem if parent.exists() else "No such file or directory"
        raise error(f"cannot write {where}: {problem}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise error(f"cannot write {where}: Permission denied")


def check_input_file(
    path: str | os.PathLike[str],
    flag: str | None,
    max_bytes: int = MAX_INPUT_BYTES,
    *,
    error: type[PoseDetectorError] = InputError,
) -> int:
    """The size in bytes of ``path`` if it may be read whole: a regular file (symbolic links followed)
    of at most ``max_bytes``. Else raises ``error``, one line naming ``flag`` and ``path`` (missing,
    a folder, a device, a FIFO, a socket, too large). Nothing is opened."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise error(f"cannot read {_where(flag, path)}: {_reason(e)}") from None
    return _check_input_stat(st, path, flag, max_bytes, error)


def read_input_file(
    path: str | os.PathLike[str],
    flag: str | None,
    max_bytes: int = MAX_INPUT_BYTES,
    *,
    error: type[PoseDetectorError] = InputError,
) -> bytes:
    """The bytes of ``path``, checked as :func:`check_input_file` does but on the opened file (opened
    without blocking, so a FIFO swapped in after a check cannot hang it), and never more than
    ``max_bytes`` read. Raises ``error`` (one line naming ``flag`` and ``path``)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as e:
        raise error(f"cannot read {_where(flag, path)}: {_reason(e)}") from None
    with os.fdopen(fd, "rb") as f:
        _check_input_stat(os.fstat(fd), path, flag, max_bytes, error)
        os.set_blocking(fd, True)
        try:
            data = f.read(max_bytes + 1)
        except OSError as e:
            raise error(f"cannot read {_where(flag, path)}: {_reason(e)}") from None
    if len(data) > max_bytes:  # it grew since the check
        raise error(f"cannot read {_where(flag, path)}: {_too_large(len(data), max_bytes)}")
    return data


def _reason(e: OSError) -> str:
    if isinstance(e, FileNotFoundError):
        return "no such file"
    return e.strerror or str(e)


def _too_large(size: int, max_bytes: int) -> str:
    return f"{size} bytes is too large (at most {max_bytes // (1024 * 1024)} MB)"


def _check_input_stat(
    st: os.stat_result,
    path: str | os.PathLike[str],
    flag: str | None,
    max_bytes: int,
    error: type[PoseDetectorError],
) -> int:
    mode = st.st_mode
    if not stat.S_ISREG(mode):
        raise error(f"cannot read {_where(flag, path)}: it is {_kind_of(mode)}, not a regular file")
    if st.st_size > max_bytes:
        raise error(f"cannot read {_where(flag, path)}: {_too_large(st.st_size, max_bytes)}")
    return st.st_size


def replace_atomically(
    path: str | os.PathLike[str],
    data: bytes,
    *,
    create_mode: int = 0o666,
    chmod: int | None = None,
    before_replace: Callable[[], None] | None = None,
) -> Path:
    """Write ``data`` to a temporary file beside ``path``, fsync it, then ``os.replace`` it over ``path``.

    The temporary file is created with ``create_mode`` (the umask applies) and then, if given, set to
    ``chmod`` exactly; ``before_replace`` runs just before the rename (e.g. to link a backup of the
    old file). On any failure the temporary file is removed and the error (``OSError``) propagates.
    A ``path`` that exists but is not a regular file (a device, a FIFO, a folder) is never replaced:
    ``OSError`` (``EINVAL``) before anything is written.
    """
    p = Path(path)
    kind = special_kind(p)
    if kind is not None:
        raise OSError(errno.EINVAL, f"it is {kind}, not a regular file", str(p))
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, create_mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if chmod is not None:
            os.chmod(tmp, chmod)
        if before_replace is not None:
            before_replace()
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    return p


def refuse_outputs_over_inputs(
    outputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
) -> None:
    """Raises :class:`InputError` when an output (flag, path) names the same file as an input: writing
    it would destroy the input (``--jsonl c.yaml`` beside ``--calib c.yaml``). ``-`` and unset paths
    are skipped; links are followed."""
    existing = [(flag, Path(p).expanduser()) for flag, p in inputs if p and str(p) != "-"]
    for out_flag, out in outputs:
        if not out or str(out) == "-":
            continue
        target = Path(out).expanduser()
        for in_flag, source in existing:
            with contextlib.suppress(OSError):  # a missing file is no input to lose
                if os.path.samefile(target, source):
                    raise InputError(
                        f"{out_flag} {out} is the {in_flag} file: writing there would destroy it; "
                        "give another path"
                    )
