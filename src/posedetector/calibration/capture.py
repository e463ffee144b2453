"""Guided capture of calibration views from any frame source, headless; a UI draws the progress.

A frame is kept as a view when the pattern is found (ChArUco: enough corners, not on one line), it is
sharp enough, and its ROS-style (X, Y, Size, Skew) differs from every kept view's by more than 0.2.
:class:`CaptureSession` consumes frames and yields a :class:`CaptureProgress` after every examined
frame, so the CLI prints it and the TUI can show it live from the same object.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from posedetector.calibration import coverage as cov
from posedetector.calibration.patterns import Detection, PatternDetector, PatternSpec
from posedetector.calibration.views import DEFAULT_MAX_BLUR_PX
from posedetector.errors import InputError
from posedetector.io.calibration_files import write_atomic
from posedetector.io.files import read_input_file
from posedetector.sources.base import Frame

CAPTURE_FILE = "capture.json"
VIEW_PATTERN = "view_{:04d}.png"

KEPT, NOT_FOUND, UNUSABLE, BLURRED, SIMILAR = "kept", "not found", "unusable", "blurred", "similar"


@dataclass(frozen=True)
class Decision:
    """What happened to one examined frame: ``outcome`` is one of kept / not found / unusable /
    blurred / similar, ``reason`` says it in words."""

    frame_index: int
    outcome: str
    reason: str
    view_number: int | None = None
    path: Path | None = None


@dataclass
class CaptureProgress:
    """The session's state after an examined frame (what a live display shows)."""

    frames_seen: int
    frames_examined: int
    views_kept: int
    max_views: int
    bars: list[cov.Bar]
    grid: np.ndarray
    last: Decision
    detection: Detection | None
    """The pattern found in the last examined frame (for overlays), kept or not."""

    @property
    def bars_complete(self) -> bool:
        """ROS's 'good enough': every bar full (or 40 views)."""
        return cov.bars_complete(self.bars) or self.views_kept >= cov.ROS_ENOUGH_VIEWS

    @property
    def done(self) -> bool:
        return self.views_kept >= self.max_views


ViewSink = Callable[[int, np.ndarray, Detection], Path | None]
"""sink(view number from 1, image, detection) -> where it was saved (or None)."""


@dataclass
class CaptureSession:
    """Examines one frame in ``every``, keeps up to ``max_views`` views (see the module docstring)."""

    spec: PatternSpec
    every: int = 30
    max_views: int = 40
    max_blur_px: float = DEFAULT_MAX_BLUR_PX
    min_distance: float = cov.MIN_PARAM_DISTANCE
    sink: ViewSink | None = None
    kept: list[Detection] = field(default_factory=list)
    kept_params: list[cov.ViewParams] = field(default_factory=list)
    frames_seen: int = 0
    frames_examined: int = 0

    def __post_init__(self) -> None:
        if self.every < 1:
            raise InputError(f"--every {self.every} must be at least 1")
        if self.max_views < 1:
            raise InputError(f"--max-views {self.max_views} must be at least 1")
        self._detector = PatternDetector(self.spec)
        self._size: tuple[int, int] | None = None

    def run(self, frames: Iterable[Frame], max_frames: int | None = None) -> Iterator[CaptureProgress]:
        """Consume ``frames`` until ``max_frames`` or ``max_views``; one progress per examined frame.

        Frames that are skipped are not looked at, so a source that renders lazily pays nothing for them.
        """
        for frame in frames:
            if max_frames is not None and self.frames_seen >= max_frames:
                return
            self.frames_seen += 1
            if (self.frames_seen - 1) % self.every:
                continue
            progress = self.consider(frame.image, frame.index, frame.name)
            yield progress
            if progress.done:
                return

    def consider(self, image: np.ndarray, index: int = 0, name: str | None = None) -> CaptureProgress:
        """Examine one frame now (no ``every`` skipping) and keep it if it is worth it."""
        self.frames_examined += 1
        h, w = image.shape[:2]
        if self._size is None:
            self._size = (w, h)
        elif (w, h) != self._size:
            raise InputError(f"frame {index} is {w}x{h} but the first was {self._size[0]}x{self._size[1]}")
        det = self._detector.detect(image, name or f"frame {index}")
        decision = self._decide(det, index)
        if decision.outcome == KEPT:
            assert det is not None
            n = len(self.kept) + 1
            path = self.sink(n, image, det) if self.sink else None
            self.kept.append(det)
            params = cov.view_params(det, self.spec.grid)
            assert params is not None
            self.kept_params.append(params)
            decision = Decision(index, KEPT, f"kept view {n}{_describe(det)}", n, path)
        return self.progress(decision, det)

    def progress(self, last: Decision, det: Detection | None = None) -> CaptureProgress:
        size = self._size or (640, 480)
        return CaptureProgress(
            self.frames_seen,
            self.frames_examined,
            len(self.kept),
            self.max_views,
            cov.bars(self.kept_params),
            cov.grid_counts(self.kept, size),
            last,
            det,
        )

    def _decide(self, det: Detection | None, index: int) -> Decision:
        if det is None:
            return Decision(index, NOT_FOUND, "pattern not found")
        why = self._detector.usable(det)
        if why is not None:
            return Decision(index, UNUSABLE, why)
        if det.sharpness_px is not None and det.sharpness_px > self.max_blur_px:
            return Decision(
                index,
                BLURRED,
                f"blurred: edges {det.sharpness_px:.1f} px wide (limit {self.max_blur_px:g} px)",
            )
        params = cov.view_params(det, self.spec.grid)
        if params is None:
            return Decision(index, UNUSABLE, "no complete rectangle of corners")
        j, d = cov.nearest_view(params, self.kept_params)
        if d <= self.min_distance:
            return Decision(
                index, SIMILAR, f"too similar to view {j + 1} (difference {d:.2f}, over 0.2 needed)"
            )
        return Decision(index, KEPT, "")


def _describe(det: Detection) -> str:
    sharp = f", edges {det.sharpness_px:.1f} px" if det.sharpness_px is not None else ""
    return f" ({det.n_corners} corners{sharp})"


# ------------------------------------------------------------------------------------------ folder


def check_fresh_folder(path: str | Path) -> Path:
    """``path`` if views may go there: it does not exist yet, or is an empty folder (views are never
    written over old ones). Nothing is created. Raises :class:`InputError`."""
    p = Path(path).expanduser()
    if p.exists():
        if not p.is_dir():
            raise InputError(f"--out {p} is a file: give a new folder for the views")
        entries = [e.name for e in p.iterdir()]
        if entries:
            raise InputError(
                f"--out {p} already holds {len(entries)} files: give a new folder (views are never written "
                "over old ones)"
            )
    return p


class ViewFolder:
    """Writes views as ``view_0001.png``... atomically into a fresh folder, plus ``capture.json``.

    The folder is checked at once but only created with the first view, so a capture that keeps
    nothing leaves nothing behind.
    """

    def __init__(self, path: str | Path, spec: PatternSpec, source: str = "", camera_name: str = "") -> None:
        self.path = check_fresh_folder(path)
        self.meta: dict[str, Any] = {
            "pattern": spec.to_dict(),
            "source": source,
            "camera_name": camera_name,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "views": [],
        }

    def __call__(self, n: int, image: np.ndarray, det: Detection) -> Path:
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise InputError(f"cannot encode view {n} as PNG")
        if n == 1:
            check_fresh_folder(self.path)  # nobody filled it meanwhile
        target = self.path / VIEW_PATTERN.format(n)
        write_atomic(target, png.tobytes(), keep_backup=False)
        self.meta["views"].append(
            {
                "file": target.name,
                "frame": det.name,
                "corners": det.n_corners,
                "sharpness_px": det.sharpness_px,
            }
        )
        self.write_meta()
        return target

    def write_meta(self, **extra: Any) -> None:
        self.meta.update(extra)
        write_atomic(
            self.path / CAPTURE_FILE, (json.dumps(self.meta, indent=2) + "\n").encode(), keep_backup=False
        )


def read_capture_meta(folder: str | Path) -> dict[str, Any] | None:
    """The ``capture.json`` a capture left in ``folder``, or None."""
    p = Path(folder) / CAPTURE_FILE
    try:
        data = json.loads(read_input_file(p, None))  # never a FIFO or a device named capture.json
    except (OSError, ValueError, InputError):
        return None
    return data if isinstance(data, dict) else None
