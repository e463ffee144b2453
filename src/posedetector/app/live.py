"""Reading a frame source next to the UI: a grabber thread per source, keeping only the newest frame.

No Textual here: the screens' workers (``screens/base.py``) drive these. The grabber thread owns the
source from open to close, so a camera is always opened, read and released by the same thread, and
"sources are closed" is something :class:`SourceRegistry` can wait for and tests can assert.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from posedetector.errors import SourceError
from posedetector.sources.base import Frame, FrameSource, SourceInfo


@dataclass
class Processed:
    """What a screen's processor made of one frame: the image to preview and anything for the UI."""

    image: np.ndarray
    """BGR (or gray) image the preview shows, at any size (the worker downscales it)."""
    payload: Any = None
    overlay: Any = None
    """A :class:`~posedetector.tui.widgets.preview.Overlay` drawn at preview resolution, or ``None``."""


class FrameProcessor(Protocol):
    """Runs in the capture worker thread for each frame the UI will show (never touches widgets)."""

    def __call__(self, frame: Frame) -> Processed: ...


def show_frame(frame: Frame) -> Processed:
    """The plain preview: the frame as it is."""
    return Processed(frame.image)


class RateMeter:
    """Events per second over the last ``window_s`` seconds."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()

    def tick(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        self._times.append(now)
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()
        return self.rate()

    def rate(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


@dataclass
class Grabbed:
    """A frame with the monotonic time the grabber received it (for frame-to-screen latency)."""

    frame: Frame
    received_s: float
    number: int
    """How many frames the source had delivered, this one included."""


class FrameGrabber:
    """Opens ``source`` in its own thread, reads it as fast as it delivers and keeps the newest frame.

    A consumer slower than the camera then always gets the latest frame instead of a growing backlog.
    The thread closes the source when :meth:`stop` is called, at the end of a file, or on an error
    (kept in :attr:`error`).
    """

    def __init__(
        self, source: FrameSource, name: str = "", on_closed: Callable[[], None] | None = None
    ) -> None:
        self.source = source
        self.name = name or type(source).__name__
        self.error: BaseException | None = None
        self.info: SourceInfo | None = None
        self.delivered = 0
        self._on_closed = on_closed
        self._cond = threading.Condition()
        self._latest: Grabbed | None = None
        self._taken = 0
        self._opened = threading.Event()
        self._stop = threading.Event()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"grab-{self.name}", daemon=True)

    def start(self) -> FrameGrabber:
        self._thread.start()
        return self

    @property
    def closed(self) -> bool:
        """The source has been closed (or never opened)."""
        return self._closed.is_set()

    def _run(self) -> None:
        try:
            with self.source:
                self.info = self.source.info
                self._opened.set()
                with contextlib.closing(self.source.frames()) as frames:
                    for frame in frames:
                        now = time.monotonic()
                        with self._cond:
                            self.delivered += 1
                            self._latest = Grabbed(frame, now, self.delivered)
                            self._cond.notify_all()
                        if self._stop.is_set():
                            break
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, which reports it
            self.error = e
        finally:
            self._closed.set()
            self._opened.set()
            with self._cond:
                self._cond.notify_all()
            if self._on_closed is not None:
                self._on_closed()

    def wait_open(self, cancelled: Callable[[], bool], timeout_s: float = 30.0) -> SourceInfo | None:
        """Block until the source is open; ``None`` if cancelled. Raises what opening raised."""
        deadline = time.monotonic() + timeout_s
        while not self._opened.wait(0.05):
            if cancelled():
                return None
            if time.monotonic() > deadline:
                raise SourceError(f"{self.name}: no answer after {timeout_s:g} s while opening")
        if self.error is not None and self.info is None:
            raise self.error
        return self.info

    def next_frame(self, timeout_s: float = 0.1) -> Grabbed | None:
        """The newest frame not yet taken, waiting up to ``timeout_s``; ``None`` if none came."""
        with self._cond:
            if self._latest is None or self._latest.number == self._taken:
                self._cond.wait(timeout_s)
            g = self._latest
            if g is None or g.number == self._taken:
                return None
            self._taken = g.number
            return g

    @property
    def finished(self) -> bool:
        """No more frames will come, and the newest has been taken."""
        with self._cond:
            return self._closed.is_set() and (self._latest is None or self._latest.number == self._taken)

    def stop(self, timeout_s: float = 3.0) -> bool:
        """Ask the thread to close the source and wait for it; True once it is closed."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        return self._closed.is_set() or not self._thread.is_alive()


@dataclass
class SourceRegistry:
    """Every grabber the app has started: so a new screen waits for the last one's camera to be released."""

    _grabbers: list[FrameGrabber] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    opened: int = 0
    """Sources opened so far (for tests and the benchmark)."""

    def add(self, grabber: FrameGrabber) -> None:
        with self._lock:
            self._grabbers = [g for g in self._grabbers if not g.closed]
            self._grabbers.append(grabber)
            self.opened += 1

    @property
    def open_count(self) -> int:
        with self._lock:
            return sum(1 for g in self._grabbers if not g.closed)

    def wait_all_closed(self, timeout_s: float = 3.0, cancelled: Callable[[], bool] | None = None) -> bool:
        """Wait until every source is closed (a camera can be open only once)."""
        deadline = time.monotonic() + timeout_s
        while self.open_count:
            if (cancelled is not None and cancelled()) or time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def stop_all(self, timeout_s: float = 3.0) -> bool:
        """Stop every grabber and wait for their sources to close (used when the app exits)."""
        with self._lock:
            grabbers = list(self._grabbers)
        deadline = time.monotonic() + timeout_s
        for g in grabbers:
            g.stop(max(0.0, deadline - time.monotonic()))
        return self.open_count == 0
