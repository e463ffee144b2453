"""Atomic file writes: a file always holds either its old or its new content, never half of one."""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Callable
from pathlib import Path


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
    """
    p = Path(path)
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
