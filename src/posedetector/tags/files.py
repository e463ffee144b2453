"""Writing one tag file: atomically, with a failure as an :class:`InputError` a user can act on."""

from __future__ import annotations

from pathlib import Path

from posedetector.errors import InputError
from posedetector.io.files import replace_atomically


def write_file(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temp file in the same folder and ``os.replace``; returns ``path``.

    The file gets mode 0666 less the umask; raises :class:`InputError` naming ``path`` when it cannot
    be written (the old file, if any, is left as it was).
    """
    try:
        return replace_atomically(path, data)
    except OSError as e:
        raise InputError(f"cannot write {path}: {e.strerror or e}") from None
