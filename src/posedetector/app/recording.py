"""Recording detected poses to files: the JSON-lines stream (docs/jsonl.md) and a CSV with a row per marker,
both written by the sinks of :mod:`posedetector.app.sinks`.

The capture worker writes, the UI starts and stops: :class:`RecordingSlot` is the thread-safe handover.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from posedetector.app.sinks import CSV_COLUMNS, CsvSink, JsonlSink
from posedetector.errors import InputError
from posedetector.pipeline import FrameResult

__all__ = ["CSV_COLUMNS", "PoseRecorder", "RecordingSlot", "RecordingSummary"]


@dataclass(frozen=True)
class RecordingSummary:
    """What a finished recording wrote."""

    jsonl: Path
    csv: Path
    frames: int
    rows: int
    seconds: float


def _free_stem(folder: Path, stem: str) -> str:
    """``stem``, or ``stem-2``, ``stem-3``... : the first whose .jsonl and .csv are both new in ``folder``
    (two recordings started within one second must not write over each other)."""
    candidate, n = stem, 1
    while (folder / f"{candidate}.jsonl").exists() or (folder / f"{candidate}.csv").exists():
        n += 1
        candidate = f"{stem}-{n}"
    return candidate


class PoseRecorder:
    """Writes every result it is given to ``<stem>.jsonl`` (:class:`JsonlSink`) and ``<stem>.csv``
    (:class:`CsvSink`) in ``folder`` (created if needed). ``stem`` defaults to ``poses-DATE-TIME``,
    with ``-2``, ``-3``... when a recording of that second is already there.

    Raises :class:`InputError` when the folder or a file cannot be created.
    """

    def __init__(self, folder: str | Path, stem: str | None = None) -> None:
        folder = Path(folder).expanduser()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the recordings folder {folder}: {e.strerror}") from None
        stem = stem or _free_stem(folder, time.strftime("poses-%Y%m%d-%H%M%S"))
        self.jsonl_path = (folder / f"{stem}.jsonl").resolve()
        self.csv_path = (folder / f"{stem}.csv").resolve()
        self._jsonl = JsonlSink(str(self.jsonl_path), flag="")
        try:
            self._csv = CsvSink(str(self.csv_path), flag="")
        except InputError:
            self._jsonl.close()
            raise
        self.frames = 0
        self._start = time.monotonic()

    @property
    def rows(self) -> int:
        """Marker rows written to the CSV so far."""
        return self._csv.rows

    def __call__(self, result: FrameResult) -> None:
        self._jsonl(result)
        self._csv(result)
        self.frames += 1

    def close(self) -> RecordingSummary:
        self._jsonl.close()
        self._csv.close()
        return RecordingSummary(
            self.jsonl_path, self.csv_path, self.frames, self.rows, time.monotonic() - self._start
        )


class RecordingSlot:
    """Holds the current recorder, if any; ``write`` (worker thread) and ``start``/``stop`` (UI) may race."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._recorder: PoseRecorder | None = None
        self.error: str | None = None
        """Set when a write failed (disk full...); the recording has then been stopped."""

    @property
    def active(self) -> PoseRecorder | None:
        return self._recorder

    def start(self, folder: str | Path) -> PoseRecorder:
        """Open a new recording (stopping any running one)."""
        recorder = PoseRecorder(folder)
        with self._lock:
            old, self._recorder = self._recorder, recorder
            self.error = None
        if old is not None:
            old.close()
        return recorder

    def stop(self) -> RecordingSummary | None:
        with self._lock:
            rec, self._recorder = self._recorder, None
        return rec.close() if rec is not None else None

    def write(self, result: FrameResult) -> None:
        with self._lock:
            if self._recorder is None:
                return
            try:
                self._recorder(result)
            except (OSError, ValueError) as e:
                self.error = f"recording stopped: {e}"
                rec, self._recorder = self._recorder, None
                with contextlib.suppress(OSError):
                    rec.close()
