"""Recording detected poses to files: the JSON-lines stream (docs/jsonl.md) and a CSV with a row per marker.

The capture worker writes, the UI starts and stops: :class:`RecordingSlot` is the thread-safe handover.
"""

from __future__ import annotations

import contextlib
import csv
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from posedetector.app.sinks import JsonlSink
from posedetector.errors import InputError
from posedetector.pipeline import FrameResult

CSV_COLUMNS = (
    "frame", "timestamp_s", "image", "id", "dictionary", "side_mm",
    "x_mm", "y_mm", "z_mm", "cam_x_mm", "cam_y_mm", "cam_z_mm",
    "roll_deg", "pitch_deg", "yaw_deg", "reprojection_error_px",
)  # fmt: skip
"""``x/y/z_mm``: the marker in the camera frame (tvec); ``cam_*``: the camera in the marker frame."""


@dataclass(frozen=True)
class RecordingSummary:
    """What a finished recording wrote."""

    jsonl: Path
    csv: Path
    frames: int
    rows: int
    seconds: float


class PoseRecorder:
    """Writes every result it is given to ``<stem>.jsonl`` and ``<stem>.csv`` in ``folder``."""

    def __init__(self, folder: str | Path, stem: str | None = None) -> None:
        folder = Path(folder).expanduser()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the recordings folder {folder}: {e.strerror}") from None
        stem = stem or time.strftime("poses-%Y%m%d-%H%M%S")
        self.jsonl_path = (folder / f"{stem}.jsonl").resolve()
        self.csv_path = (folder / f"{stem}.csv").resolve()
        self._jsonl = JsonlSink(str(self.jsonl_path))
        try:
            self._csv_file: TextIO = open(self.csv_path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        except OSError as e:
            self._jsonl.close()
            raise InputError(f"cannot write {self.csv_path}: {e.strerror}") from None
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(CSV_COLUMNS)
        self.frames = 0
        self.rows = 0
        self._start = time.monotonic()

    def __call__(self, result: FrameResult) -> None:
        self._jsonl(result)
        f = result.frame
        for m in result.markers:
            t, c = m.tvec_mm, m.cam2marker_mm
            roll, pitch, yaw = m.euler_deg
            self._csv.writerow(
                [f.index, f"{f.timestamp_s:.6f}", f.name or "", m.marker_id, m.dictionary, f"{m.side_mm:g}"]
                + [f"{v:.3f}" for v in (*t, *c, roll, pitch, yaw)]
                + [f"{m.reprojection_error_px:.4f}"]
            )
            self.rows += 1
        self._csv_file.flush()
        self.frames += 1

    def close(self) -> RecordingSummary:
        self._jsonl.close()
        self._csv_file.close()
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
