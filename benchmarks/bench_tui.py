"""Preview FPS and key-to-screen latency of the operator's app while it detects at 720p (not a test).

The app runs for real in a pseudo-terminal (Textual's Linux driver, truecolor output, nothing mocked);
this script is the terminal: it reads and discards the output, and types keys. Key-to-screen latency is
measured end to end, from writing ``c`` (which switches the pose table between frames) to reading the
redrawn table title in the app's output. Preview FPS is the frames the preview widget drew per second.

Two sources, 1280x720 at 30 fps:

- ``synthetic``: the live renderer; it needs ~55 ms of CPU per 720p frame here, so it caps the rate.
- ``replay``: frames rendered beforehand and played at 30 fps, like a camera that costs no CPU.

    .venv/bin/python benchmarks/bench_tui.py [--seconds 15] [--size 100x30] [--source synthetic|replay|both]
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import re
import select
import signal
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

TITLES = {True: "camera in marker frame", False: "marker in camera frame"}
CSI = re.compile(rb"\x1b\[[0-9;?<>=]*[ -/]*[@-~]|\x1b[()][0-9A-Za-z]|\x1b[=>]")


# --------------------------------------------------------------------------------------------- child


def run_app(source_kind: str, result_path: Path, settings_dir: Path) -> None:
    """In the pseudo-terminal: the real app on the Detect screen, reporting what its preview drew."""
    from posedetector.io.settings import CameraSettings
    from posedetector.io.settings_file import LoadedSettings, Settings, SettingsStore
    from posedetector.sources import make_source
    from posedetector.sources.base import Frame, FrameSource, SourceInfo
    from posedetector.tui.app import PoseDetectorApp, paced_source
    from posedetector.tui.screens.detect import DetectScreen

    camera = CameraSettings("synthetic", 1280, 720, 30.0)

    class ReplaySource(FrameSource):
        """Pre-rendered synthetic frames (with their truth) played at 30 fps."""

        def __init__(self, n: int = 45) -> None:
            self.inner = make_source(camera)
            self.hints = self.inner.hints
            with self.inner:
                self.frames_ = [f for f, _ in zip(self.inner.frames(), range(n), strict=False)]
            self._open = False

        def open(self) -> SourceInfo:
            self._open = True
            return self.inner.info

        @property
        def info(self) -> SourceInfo:
            return self.inner.info

        def frames(self) -> Iterator[Frame]:
            start, i = time.monotonic(), 0
            while self._open:
                delay = start + i / 30.0 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                f = self.frames_[i % len(self.frames_)]
                yield Frame(f.image, i, i / 30.0, truth=f.truth)
                i += 1

        def close(self) -> None:
            self._open = False

    replay = ReplaySource() if source_kind == "replay" else None
    samples: list[tuple[float, int, int]] = []

    class BenchApp(PoseDetectorApp):
        def on_mount(self) -> None:
            super().on_mount()
            self.call_later(self.open_screen, "detect")
            self.set_interval(0.25, self._sample)

        def _sample(self) -> None:
            screen = self.screen
            if isinstance(screen, DetectScreen) and screen.query("#preview"):
                shown = screen.preview.frames_shown
                processed = screen.last_frame.frame_index if screen.last_frame else 0
                samples.append((time.monotonic(), shown, processed))

    store = SettingsStore(LoadedSettings(Settings(camera=camera), settings_dir / "settings.json"))
    app = BenchApp(store, source_factory=(lambda cam: replay) if replay else paced_source)
    app.run()
    app.close_sources()
    result_path.write_text(json.dumps({"samples": samples}))


# --------------------------------------------------------------------------------------------- parent


class Terminal:
    """The master side of the pty: drains the app's output and finds text in it."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.bytes_read = 0
        self.tail = b""

    def pump(self, timeout_s: float, needle: bytes = b"") -> bool:
        """Read what is there; True if ``needle`` was in it (or in the end of the previous read)."""
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        if not ready:
            return False
        try:
            data = os.read(self.fd, 1 << 16)
        except OSError:
            return False
        self.bytes_read += len(data)
        text = self.tail + data
        self.tail = text[-4096:]  # text split across two reads is still found
        return bool(needle) and needle in CSI.sub(b"", text)

    def wait_for(self, text: str, timeout_s: float) -> float | None:
        """Monotonic time at which ``text`` appeared in output read from now on."""
        self.tail = b""
        needle = text.encode()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.pump(0.005, needle):
                return time.monotonic()
        return None

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump(0.01)


def measure(source_kind: str, seconds: float, cols: int, rows: int) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-tui-"))
    result_path = tmp / "result.json"
    pid, fd = pty.fork()
    if pid == 0:  # child: becomes the app
        os.environ.update(TERM="xterm-256color", COLORTERM="truecolor")
        try:
            run_app(source_kind, result_path, tmp)
        finally:
            os._exit(0)
    import fcntl
    import termios

    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    os.kill(pid, signal.SIGWINCH)
    term = Terminal(fd)
    if term.wait_for("fps shown", 60.0) is None:
        os.kill(pid, signal.SIGTERM)
        raise SystemExit(f"{source_kind}: the Detect screen did not start")
    term.drain(3.0)  # warm up
    latencies, in_marker = [], False
    t_first = time.monotonic()
    while time.monotonic() - t_first < seconds:
        in_marker = not in_marker
        t0 = time.monotonic()
        os.write(fd, b"c")
        seen = term.wait_for(TITLES[in_marker], 5.0)
        if seen is None:
            raise SystemExit(f"{source_kind}: no screen update within 5 s of a key")
        latencies.append((seen - t0) * 1000.0)
        term.drain(0.3)
    t_last = time.monotonic()
    os.write(fd, b"q")
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        term.pump(0.05)
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            break
    samples = json.loads(result_path.read_text())["samples"]
    window = [s for s in samples if t_first <= s[0] <= t_last]
    (ta, shown_a, proc_a), (tb, shown_b, proc_b) = window[0], window[-1]
    return {
        "source": source_kind,
        "preview_fps": (shown_b - shown_a) / (tb - ta),
        "source_frames_per_s": (proc_b - proc_a) / (tb - ta),
        "latency_ms": latencies,
        "output_kib_per_s": term.bytes_read / 1024 / (t_last - t_first + 3.0),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=15.0, help="measuring time per source (default 15)")
    p.add_argument("--size", default="100x30", help="terminal COLSxROWS (default 100x30)")
    p.add_argument("--source", choices=("synthetic", "replay", "both"), default="both")
    args = p.parse_args()
    cols, rows = (int(v) for v in args.size.lower().split("x"))
    kinds = ("synthetic", "replay") if args.source == "both" else (args.source,)
    print(
        f"Detect screen at 1280x720, terminal {cols}x{rows}, {os.cpu_count()} CPUs, {args.seconds:g} s each"
    )
    print(f"{'source':<10} {'preview fps':>11} {'frames/s':>9} {'key->screen ms: median':>23} {'p95':>6} "
          f"{'max':>6} {'keys':>5} {'output KiB/s':>13}")  # fmt: skip
    for kind in kinds:
        r = measure(kind, args.seconds, cols, rows)
        lat = sorted(r["latency_ms"])
        p95 = lat[min(len(lat) - 1, round(0.95 * (len(lat) - 1)))]
        print(
            f"{kind:<10} {r['preview_fps']:11.1f} {r['source_frames_per_s']:9.1f} "
            f"{statistics.median(lat):23.1f} {p95:6.1f} {lat[-1]:6.1f} {len(lat):5d} "
            f"{r['output_kib_per_s']:13.0f}"
        )
    print("targets: preview >= 15 fps, key->screen < 100 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
