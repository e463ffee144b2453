"""Where results go: JSON lines (file or stdout) and a live console table."""

from __future__ import annotations

import json
import os
import sys
import time
from typing import IO, TextIO

from posedetector.errors import InputError
from posedetector.pipeline import FrameResult


class JsonlSink:
    """One JSON object per frame, flushed per line so readers see each frame as it happens."""

    def __init__(self, path: str) -> None:
        self._own = path != "-"
        if self._own:
            try:
                self._fh: IO[str] = open(path, "w", encoding="utf-8")  # noqa: SIM115
            except OSError as e:
                raise InputError(f"cannot write --jsonl {path}: {e.strerror}") from None
        else:
            self._fh = sys.stdout

    def __call__(self, result: FrameResult) -> None:
        self._fh.write(json.dumps(result.to_json(), separators=(",", ":")) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._own:
            self._fh.close()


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
