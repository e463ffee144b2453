"""The Calibrate screen's run without Textual: the board, capture, solve, the result, save.

:class:`CalibrationSession` is the state the screen renders, in the order an operator goes through it
(:data:`SETUP` the board form, :data:`CAPTURE`, :data:`SOLVING`, :data:`REPORT`):

1. The board (:func:`board_spec`, counted in squares for both kinds) is looked for in every frame shown by
   a :class:`CaptureProcessor` (the live-source worker thread calls it); with the synthetic camera the
   frames are a :class:`~posedetector.sources.synthetic_board.WavingBoardSource` showing that board.
2. :meth:`CalibrationSession.begin_capture` hands each frame to a
   :class:`~posedetector.calibration.CaptureSession`, which keeps it as a view (saved by a
   :class:`~posedetector.calibration.ViewFolder` in ``views_dir/<camera>-<date>``) when the board is
   found, sharp and new.
3. :func:`solve` (any thread) runs :func:`~posedetector.calibration.detect_folder` and
   :func:`~posedetector.calibration.calibrate`, as ``posedetector calibrate --images``, on the views just
   captured or on a folder captured earlier (:meth:`CalibrationSession.folder_job`); the result is judged
   by the calibration core's verdict.
4. :meth:`CalibrationSession.save` writes ``calib_dir/<camera>.yaml`` (ROS camera_info YAML), keeping an
   older file as a dated backup.

The session's methods are called from one thread (the UI's), but for
:meth:`CalibrationSession.open_processor` (the worker's, once the source opened); the
:class:`CaptureProcessor` is shared with the worker and :func:`solve` runs in a thread of its own.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from posedetector.app.status import for_the_app, is_synthetic
from posedetector.calibration import (
    MIN_VIEWS,
    CalibrationResult,
    CaptureProgress,
    CaptureSession,
    Detection,
    ModelOptions,
    PatternDetector,
    PatternSpec,
    ViewFolder,
    calibrate,
    detect_folder,
    read_capture_meta,
)
from posedetector.calibration.capture import KEPT
from posedetector.errors import PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import SavedFile, safe_name, save_calibration
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import BoardSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.synthetic_board import WavingBoardSource

log = logging.getLogger(__name__)

CALIB_DIR = Path("calib_data")
"""Where calibrations go (``calib_data/<camera>.yaml``, as ``posedetector calibrate``) and views are kept."""
VIEWS_DIR = CALIB_DIR / "views"
MAX_VIEWS = 40
ENOUGH_VIEWS = 15
"""Views from which the hint stops asking for more (the calibration core recommends 15-40)."""

SETUP, CAPTURE, SOLVING, REPORT = "setup", "capture", "solving", "report"

STAGES = {
    "detect": "Finding the board in the views",
    "solve": "Solving the camera",
    "validate": "Checking it on views left out of the fit",
}
"""The solve's progress stages, in words."""

ADVICE = {
    "good": "Good calibration.",
    "usable": "Usable, with the reasons shown; more varied views would improve it.",
    "redo": "Not good enough: capture again with more varied views.",
}
"""What a verdict level means for the operator."""


def board_spec(board: BoardSettings) -> PatternSpec:
    """The calibration core's pattern for the settings' board (counted in squares for both kinds).

    Raises :class:`~posedetector.errors.PoseDetectorError` when the core refuses the board.
    """
    if board.kind == "chessboard":
        return PatternSpec("chessboard", board.squares_x - 1, board.squares_y - 1, board.square_mm)
    return PatternSpec(
        "charuco",
        board.squares_x,
        board.squares_y,
        board.square_mm,
        board.marker_mm,
        board.dictionary,
        board.legacy,
    )


def corners_label(spec: PatternSpec) -> str:
    """What the detector will look for on ``spec``, in words."""
    gx, gy = spec.grid
    if spec.kind == "chessboard":
        return f"looks for {gx} x {gy} inner corners"
    markers = (spec.cols * spec.rows) // 2
    return f"looks for {gx} x {gy} corners, {markers} markers"


def board_summary(spec: PatternSpec) -> str:
    """``spec`` in one line, counted in squares."""
    if spec.kind == "chessboard":
        return f"Chessboard {spec.cols + 1}x{spec.rows + 1} squares of {spec.square_mm:g} mm"
    legacy = ", legacy" if spec.legacy else ""
    return (
        f"ChArUco {spec.cols}x{spec.rows} squares of {spec.square_mm:g} mm, "
        f"markers {spec.marker_mm:g} mm {spec.dictionary}{legacy}"
    )


def camera_file_name(settings_name: str, source: str, info: SourceInfo | None) -> str:
    """``synthetic`` for the synthetic camera; else the camera's name as the app shows it, file-safe."""
    if is_synthetic(source):
        return "synthetic"
    extra = info.extra if info is not None else {}
    name = extra.get("camera_name") or extra.get("model") or settings_name or source
    return safe_name(str(name))


def views_folder(views_dir: Path, name: str) -> Path:
    """A folder of ``views_dir`` that does not exist yet, named for the camera and the local time."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = views_dir / f"{name}-{stamp}"
    n = 1
    while folder.exists():
        n += 1
        folder = views_dir / f"{name}-{stamp}-{n}"
    return folder


# --------------------------------------------------------------------------------------------- worker side


@dataclass
class CaptureView:
    """What the worker made of one frame (the screen's payload for it)."""

    spec: PatternSpec
    detection: Detection | None
    progress: CaptureProgress | None
    """The session's state after this frame, while capturing."""
    error: str | None = None
    """Capture stopped: a view could not be saved."""

    @property
    def kept(self) -> bool:
        """This frame was kept as a view."""
        return self.progress is not None and self.progress.last.outcome == KEPT


class CaptureProcessor:
    """Worker side: finds the board in every frame shown and, while capturing, lets the session keep views.

    :meth:`begin` (UI thread) starts a capture session; :meth:`finish` (any thread) ends it and waits for a
    view being saved, so the folder is complete when solving starts.
    """

    def __init__(self, spec: PatternSpec) -> None:
        self.spec = spec
        self._detector = PatternDetector(spec)
        self._lock = threading.Lock()
        self._session: CaptureSession | None = None
        self.capturing = False
        self.folder: ViewFolder | None = None

    def begin(self, folder: ViewFolder, max_views: int = MAX_VIEWS) -> None:
        session = CaptureSession(self.spec, every=1, max_views=max_views, sink=folder)
        with self._lock:
            self._session = session
            self.folder = folder
            self.capturing = True

    def finish(self) -> CaptureSession | None:
        """Stop keeping views (waits for a frame being examined) and return the session."""
        self.capturing = False
        with self._lock:
            return self._session

    @property
    def views_kept(self) -> int:
        s = self._session
        return len(s.kept) if s is not None else 0

    def __call__(self, frame: Frame) -> CaptureView:
        image = frame.image
        progress: CaptureProgress | None = None
        error = None
        with self._lock:
            session = self._session
            if self.capturing and session is not None and len(session.kept) < session.max_views:
                try:
                    progress = session.consider(image, frame.index, frame.name)
                except (PoseDetectorError, OSError) as e:
                    self.capturing = False
                    error = f"capture stopped: {e}"
                det = progress.detection if progress is not None else None
            else:
                det = self._detector.detect(image)
        return CaptureView(self.spec, det, progress, error)


# --------------------------------------------------------------------------------------------- solving


@dataclass(frozen=True)
class SolveJob:
    """One solve of the session (``run`` numbers them: the result of an abandoned one is ignored)."""

    run: int
    folder: Path
    spec: PatternSpec
    name: str
    """The camera's file-safe name: the calibration is saved as ``<name>.yaml``."""
    processor: CaptureProcessor | None = None
    """The capture that filled ``folder`` (its last view is waited for), or None for an existing folder."""
    truth: CameraModel | None = None
    """The synthetic camera's exact model, to compare with."""
    note: str = ""
    """Where the views come from, in words."""


@dataclass(frozen=True)
class Solved:
    """How a :class:`SolveJob` ended: a result, or why there is none."""

    run: int
    result: CalibrationResult | None
    error: str = ""


class _Cancelled(Exception):
    """The solve was abandoned."""


def solve(
    job: SolveJob,
    progress: Callable[[str, int, int], None] | None = None,
    cancelled: Callable[[], bool] = lambda: False,
) -> Solved | None:
    """Detect the board in ``job.folder``'s views and calibrate from them (any thread, seconds).

    ``progress(stage, done, total)`` follows it (stages as :data:`STAGES`); None when ``cancelled()``
    became true on the way. Errors come back as :attr:`Solved.error`, in the app's words.
    """

    def step(stage: str, done: int, total: int) -> None:
        if cancelled():
            raise _Cancelled
        if progress is not None:
            progress(stage, done, total)

    try:
        if job.processor is not None:
            job.processor.finish()  # the last view is on disk
        views = detect_folder(job.folder, job.spec, progress=step)
        result = calibrate(views, ModelOptions(), job.name, progress=step)
    except _Cancelled:
        return None
    except PoseDetectorError as e:
        return Solved(job.run, None, for_the_app(e))
    except Exception as e:  # noqa: BLE001 - a bug, but the operator gets a message
        log.exception("calibration failed")
        return Solved(job.run, None, f"unexpected error: {type(e).__name__}: {e}")
    return Solved(job.run, result)


# --------------------------------------------------------------------------------------------- the session


class CalibrationSession:
    """The state of one Calibrate screen: mode, the board looked for, the capture, the last result."""

    def __init__(self, spec: PatternSpec, calib_dir: Path = CALIB_DIR, views_dir: Path = VIEWS_DIR) -> None:
        self.mode = SETUP
        self.spec = spec
        """The board the live picture looks for."""
        self.calib_dir = calib_dir
        self.views_dir = views_dir
        self.processor: CaptureProcessor | None = None
        self.truth: CameraModel | None = None
        """The synthetic camera's exact model (None for a real camera)."""
        self.result: CalibrationResult | None = None
        self.saved_path: Path | None = None
        """The file the result was saved to (absolute), once saved."""
        self.job: SolveJob | None = None
        self.run = 0

    # ------------------------------------------------------------------ the live source

    def build_source(
        self, camera: CameraSettings, factory: Callable[[CameraSettings], FrameSource]
    ) -> FrameSource:
        """The source for ``camera``: the synthetic camera shows this session's board, waved."""
        if is_synthetic(camera.source):
            return WavingBoardSource(camera, self.spec.geometry(), factory)
        return factory(camera)

    def open_processor(self, source: FrameSource) -> CaptureProcessor:
        """A new processor for the board (worker thread, once ``source`` opened)."""
        processor = CaptureProcessor(self.spec)
        self.processor = processor
        self.truth = source.hints.camera_model if isinstance(source, WavingBoardSource) else None
        return processor

    def set_board(self, spec: PatternSpec, synthetic: bool) -> bool:
        """Look for ``spec`` from now on; True when the stream must restart to show it (synthetic camera)."""
        if spec == self.spec:
            return False
        self.spec = spec
        if synthetic:
            return True
        if self.processor is not None:
            self.processor = CaptureProcessor(spec)  # the worker picks it up with the next frame
        return False

    # ------------------------------------------------------------------ capture

    def begin_capture(self, settings_name: str, source: str, info: SourceInfo | None) -> ViewFolder | None:
        """Start keeping views in a new folder of ``views_dir``; None before a processor.

        The folder is named for the camera (:func:`camera_file_name` of the settings' camera name, its
        source and the mode it opened in). Raises :class:`~posedetector.errors.PoseDetectorError` when
        the folder cannot be made.
        """
        processor = self.processor
        if processor is None:
            return None
        name = camera_file_name(settings_name, source, info)
        description = info.description if info is not None else source
        folder = ViewFolder(views_folder(self.views_dir, name), self.spec, description, name)
        processor.begin(folder)
        self.mode = CAPTURE
        return folder

    @property
    def views_kept(self) -> int:
        return self.processor.views_kept if self.processor is not None else 0

    def back_to_board(self) -> tuple[int, Path | None]:
        """End the capture (its views stay in their folder): how many were kept, and where."""
        kept, where = 0, None
        if self.processor is not None:
            self.processor.finish()
            kept = self.processor.views_kept
            where = self.processor.folder.path if self.processor.folder is not None else None
            self.processor = CaptureProcessor(self.processor.spec)
        self.mode = SETUP
        return kept, where

    def capture_job(self) -> SolveJob | None:
        """The solve of the views captured (capture stops); None when not capturing.

        Raises :class:`~posedetector.errors.PoseDetectorError` with fewer than ``MIN_VIEWS`` views.
        """
        processor = self.processor
        if self.mode != CAPTURE or processor is None or processor.folder is None:
            return None
        n = processor.views_kept
        if n < MIN_VIEWS:
            raise PoseDetectorError(f"Only {n} views so far: at least {MIN_VIEWS} are needed.")
        processor.capturing = False
        folder = processor.folder
        note = f"captured just now in {folder.path}"
        return self._new_job(folder.path, self.spec, folder.meta["camera_name"], processor, note)

    def folder_job(
        self, path: Path, form_spec: Callable[[], PatternSpec | None], default_name: str
    ) -> SolveJob:
        """The solve of a folder captured earlier (capture stops).

        The board comes from its ``capture.json``, else from ``form_spec()`` in setup (the session's board
        otherwise); the camera name from ``capture.json``, else ``default_name``. Raises
        :class:`~posedetector.errors.PoseDetectorError` saying what is wrong.
        """
        if not path.is_dir():
            what = "is a file, not a folder" if path.exists() else "does not exist"
            raise PoseDetectorError(f"{path} {what}: pick the folder holding the views.")
        meta = read_capture_meta(path) or {}
        spec: PatternSpec | None = None
        note = f"in {path}"
        if isinstance(meta.get("pattern"), dict):
            with contextlib.suppress(PoseDetectorError, KeyError, TypeError, ValueError):
                spec = PatternSpec.from_dict(meta["pattern"])
                note += " (board from its capture.json)"
        if spec is None:
            spec = form_spec() if self.mode == SETUP else self.spec
            if spec is None:
                raise PoseDetectorError(
                    "Fix the board first (see the red line): the folder has no capture.json."
                )
        name = str(meta.get("camera_name") or "") or default_name
        if self.processor is not None:
            self.processor.finish()
        return self._new_job(path, spec, safe_name(name), None, note)

    def _new_job(
        self, folder: Path, spec: PatternSpec, name: str, processor: CaptureProcessor | None, note: str
    ) -> SolveJob:
        self.run += 1
        truth = self.truth if processor is not None else None
        self.job = SolveJob(self.run, folder, spec, name, processor, truth, note)
        self.result = None
        self.saved_path = None
        self.mode = SOLVING
        return self.job

    def finished(self, solved: Solved) -> bool:
        """Take the outcome of a solve; False (ignored) for one abandoned since."""
        if solved.run != self.run:
            return False
        self.result = solved.result
        self.mode = REPORT
        return True

    # ------------------------------------------------------------------ the result

    def calibration_path(self, result: CalibrationResult) -> Path:
        """Where ``result`` is saved: ``calib_dir/<camera>.yaml``."""
        return self.calib_dir / f"{safe_name(result.camera.name)}.yaml"

    def save(self) -> SavedFile | None:
        """Save the result (ROS camera_info YAML, an older file kept as a dated backup); None without one.

        Raises :class:`~posedetector.errors.PoseDetectorError` when the file cannot be written.
        """
        result = self.result
        if self.mode != REPORT or result is None:
            return None
        saved = save_calibration(result.camera, self.calibration_path(result), "ros", result.file_keys())
        self.saved_path = saved.path.resolve()
        return saved

    def capture_again(self) -> None:
        """Back to the board form, the result dropped."""
        self.result = None
        self.processor = None
        self.mode = SETUP

    def leave(self) -> None:
        """Stop keeping views (the screen is left)."""
        if self.processor is not None:
            self.processor.capturing = False

    # ------------------------------------------------------------------ what to show

    def allows(self, action: str) -> bool | None:
        """Whether the screen's ``action`` applies now (None: shown but disabled); True for others."""
        mode = self.mode
        if action == "solve":
            if mode != CAPTURE:
                return False
            return True if self.views_kept >= MIN_VIEWS else None
        if action == "save":
            return mode == REPORT and self.result is not None and self.saved_path is None
        if action == "board":
            return mode == CAPTURE
        if action in ("capture_again", "scroll_report"):
            return mode == REPORT
        if action == "from_folder":
            return mode != SOLVING
        if action == "pause":
            return mode in (SETUP, CAPTURE)
        return True

    def next_step(self, synthetic: bool) -> str | None:
        """What to do next in this mode, in words (None in the report, which says it itself)."""
        if self.mode == SETUP:
            if synthetic:
                return (
                    "The synthetic camera shows this board being waved. Enter starts capturing views; "
                    "Tab changes the board."
                )
            return (
                "Describe your board (Tab: next box) and hold it in view: its corners show when found. "
                "Then Start capture."
            )
        if self.mode == CAPTURE:
            n = self.views_kept
            if n < MIN_VIEWS:
                more = f"{MIN_VIEWS - n} more view{'s' if MIN_VIEWS - n != 1 else ''} before s can solve"
            elif n < ENOUGH_VIEWS:
                more = f"s solves now; {ENOUGH_VIEWS}-{MAX_VIEWS} views are best"
            else:
                more = "s solves (or keep filling the bars and grid)"
            return (
                f"Move the board slowly: whole picture, corners, near, far, tilted. {n} views kept: {more}."
            )
        if self.mode == SOLVING:
            return "Calibrating in the background ... Escape abandons it."
        return None
