"""Where results go: JSON lines and CSV (files or stdout), and a live console table."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import sys
import time
from collections.abc import Iterator
from typing import Protocol, TextIO

from posedetector.errors import InputError
from posedetector.io.files import check_output_file
from posedetector.pipeline import FrameResult


class Sink(Protocol):
    """Takes every frame's result; :meth:`close` once at the end."""

    def __call__(self, result: FrameResult) -> None: ...

    def close(self) -> None: ...


def check_writable(path: str, flag: str) -> None:
    """Raises the :class:`InputError` opening ``path`` would (``flag`` names it), without opening it:
    ``-``, a file, or a stream such as ``/dev/null`` or a FIFO; never a folder or a missing folder.

    So that a command writing two files refuses a bad second one before it empties the first.
    """
    check_output_file(path, flag or None, stream=True)


class _TextOut:
    """A sink's text stream (``-``: stdout, not closed here): a write that fails (a full disk, a device
    that takes nothing) is one :class:`InputError` naming the flag and the path, said once; a reader
    that goes away (``BrokenPipeError``) is left to the command, for which it is no error."""

    def __init__(self, path: str, flag: str) -> None:
        self._where = f"{flag} {path}" if flag else path
        self._failed = False
        self._own = path != "-"
        self.fh: TextIO = sys.stdout
        if self._own:
            check_writable(path, flag)
            try:
                self.fh = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115
            except OSError as e:
                raise InputError(f"cannot write {self._where}: {e.strerror}") from None

    @contextlib.contextmanager
    def writing(self) -> Iterator[TextIO]:
        """Write inside, flushed at the end, so each frame reaches the reader as it happens."""
        try:
            yield self.fh
            self.fh.flush()
        except BrokenPipeError:
            raise
        except OSError as e:
            self._failed = True
            raise InputError(f"cannot write {self._where}: {e.strerror or e}") from None

    def close(self) -> None:
        if self._own:
            try:
                self.fh.close()
            except OSError as e:
                if not self._failed:  # the first failure was said already
                    raise InputError(f"cannot write {self._where}: {e.strerror or e}") from None


class JsonlSink:
    """One JSON object per frame (docs/jsonl.md), flushed per line so readers see each frame as it happens.

    ``path``: a file, or ``-`` for stdout. Raises :class:`InputError` naming ``flag`` and ``path`` when the
    file cannot be created.
    """

    def __init__(self, path: str, flag: str = "--jsonl") -> None:
        self._out = _TextOut(path, flag)

    def __call__(self, result: FrameResult) -> None:
        with self._out.writing() as fh:
            fh.write(json.dumps(result.to_json(), separators=(",", ":")) + "\n")

    def close(self) -> None:
        self._out.close()


CSV_COLUMNS = (
    "frame", "timestamp_s", "image", "id", "dictionary", "side_mm",
    "x_mm", "y_mm", "z_mm", "cam_x_mm", "cam_y_mm", "cam_z_mm",
    "roll_deg", "pitch_deg", "yaw_deg", "reprojection_error_px",
    "sigma_x_mm", "sigma_y_mm", "sigma_z_mm",
)  # fmt: skip
"""A row per marker per frame, the JSON line's values at its precision: ``x/y/z_mm`` the marker in the
camera frame (``tvec_mm``), ``cam_*`` the camera in the marker frame (``cam2marker_mm``), the angles
``euler_deg``, ``sigma_*`` the predicted standard deviation of ``x/y/z_mm`` (``sigma_mm``; empty when
the corner refinement gives none)."""


class CsvSink:
    """:data:`CSV_COLUMNS`, a header then a row per marker, flushed per frame.

    ``path``: a file, or ``-`` for stdout. Raises :class:`InputError` naming ``flag`` and ``path`` when the
    file cannot be created.
    """

    def __init__(self, path: str, flag: str = "--csv") -> None:
        self._out = _TextOut(path, flag)
        self._csv = csv.writer(self._out.fh)
        with self._out.writing():
            self._csv.writerow(CSV_COLUMNS)
        self.rows = 0
        """Marker rows written so far."""

    def __call__(self, result: FrameResult) -> None:
        with self._out.writing():
            self._write_rows(result)

    def _write_rows(self, result: FrameResult) -> None:
        f = result.frame
        for m in result.markers:
            roll, pitch, yaw = m.euler_deg
            sigma = ["", "", ""] if m.sigma_mm is None else [f"{v:.4f}" for v in m.sigma_mm]
            self._csv.writerow(
                [f.index, f"{f.timestamp_s:.6f}", f.name or "", m.marker_id, m.dictionary, f"{m.side_mm:g}"]
                + [f"{v:.3f}" for v in (*m.tvec_mm, *m.cam2marker_mm, roll, pitch, yaw)]
                + [f"{m.reprojection_error_px:.4f}", *sigma]
            )
            self.rows += 1

    def close(self) -> None:
        self._out.close()


class ConsoleTable:
    """A table of the latest poses, redrawn in place on a terminal (a line per second otherwise)."""

    def __init__(self, stream: TextIO | None = None, title: str = "") -> None:
        self.stream = stream or sys.stdout
        self.title = title
        self.tty = self.stream.isatty() and os.environ.get("TERM") != "dumb"
        self._lines = 0
        self._times: list[float] = []
        self._last_plain = 0.0

    def _fps(self) -> float:
        now = time.monotonic()
        self._times = [t for t in self._times if now - t < 2.0] + [now]
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def render(self, r: FrameResult, fps: float) -> list[str]:
        lines = [
            f"{self.title}  frame {r.frame.index}  t={r.frame.timestamp_s:7.2f}s  {fps:5.1f} fps  "
            f"detect+pose {r.latency_ms:5.1f} ms  (Ctrl+C stops)",
            f"{'id':>5} | {'marker in camera: x, y, z mm':^28} | {'camera in marker: x, y, z mm':^28} | "
            f"{'roll':>7} {'pitch':>7} {'yaw':>7} deg | {'err px':>6} | {'σz mm':>6}",
        ]
        for m in r.markers:
            t, c = m.tvec_mm, m.cam2marker_mm
            roll, pitch, yaw = m.euler_deg
            lines.append(
                f"{m.marker_id:>5} | {t[0]:8.1f} {t[1]:8.1f} {t[2]:9.1f} | "
                f"{c[0]:8.1f} {c[1]:8.1f} {c[2]:9.1f} | "
                f"{roll:7.2f} {pitch:7.2f} {yaw:7.2f}     | {m.reprojection_error_px:6.3f} | "
                + ("     -" if m.sigma_mm is None else f"{m.sigma_mm[2]:6.2f}")
            )
        if not r.markers:
            lines.append("   (no markers in view)")
        return lines

    def __call__(self, result: FrameResult) -> None:
        fps = self._fps()
        lines = self.render(result, fps)
        if self.tty:
            # Move to the first line of the previous table, clear to the end, redraw.
            prefix = f"\x1b[{self._lines}F\x1b[J" if self._lines else ""
            self.stream.write(prefix + "\n".join(lines) + "\n")
            self._lines = len(lines)
        else:
            now = time.monotonic()
            if now - self._last_plain < 1.0:
                return
            self._last_plain = now
            self.stream.write("\n".join(lines) + "\n")
        self.stream.flush()

    def close(self) -> None:
        pass
