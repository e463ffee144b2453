"""Calibrate: the board, a live picture of its corners, automatic capture with the coverage, solve, save.

The flow, one pane at a time on the left of the live picture:

1. **Board** (``settings.board``): chessboard or ChArUco, counted in squares. The live picture shows the
   corners as soon as the board is found, so a wrong count shows at once. With the synthetic camera the
   picture is the synthetic waving board (:class:`~posedetector.sources.synthetic_board.SyntheticBoardSource`,
   rendered through the camera's exact model) showing the board of the form.
2. **Capture**: :class:`CaptureProcessor` (worker thread) hands each shown frame to a
   :class:`~posedetector.calibration.CaptureSession`, which keeps it as a view (saved by a
   :class:`~posedetector.calibration.ViewFolder` in ``calib_data/views/<camera>-<date>``) when the board is
   found, sharp and new; the coverage bars, the grid and the reason for the last decision are shown.
3. **Solve** in a thread worker (:func:`~posedetector.calibration.detect_folder` and
   :func:`~posedetector.calibration.calibrate`, as ``posedetector calibrate --images``), with progress.
4. **Report** (RMS, per-view errors as a chart, views left out and why, held-out error, verdict with
   reasons, pose error) and **save** to ``calib_data/<camera>.yaml``
   (:func:`~posedetector.calibration_io.save_calibration`, a dated backup of an older file), registered
   as this camera's calibration in the settings.

"Calibrate from a folder" (a :class:`PathPicker`) solves views captured earlier, here or by ``posedetector
capture``; the board comes from the folder's ``capture.json`` when it has one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from rich.table import Table
from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.message import Message
from textual.timer import Timer
from textual.widgets import Button, Checkbox, ContentSwitcher, Input, ProgressBar, Select, Static
from textual.worker import get_current_worker

from posedetector.app.live import FrameProcessor, Processed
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
from posedetector.calibration.coverage import bars, grid_counts, outer_corners
from posedetector.commands.calibrate import safe_name
from posedetector.errors import PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import save_calibration
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import BoardSettings
from posedetector.markers.dictionaries import all_dictionaries
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.synthetic_board import SyntheticBoardSource
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import LiveScreen
from posedetector.tui.widgets.chart import column_chart
from posedetector.tui.widgets.coverage import bars_text, grid_text
from posedetector.tui.widgets.path_picker import PathPicker
from posedetector.tui.widgets.preview import Overlay, Preview

log = logging.getLogger(__name__)

CALIB_DIR = Path("calib_data")
"""Where calibrations go (``calib_data/<camera>.yaml``, as ``posedetector calibrate``) and views are kept."""
VIEWS_DIR = CALIB_DIR / "views"
MAX_VIEWS = 40
ENOUGH_VIEWS = 15
"""Views from which the hint stops asking for more (the calibration core recommends 15-40)."""
FORM_DELAY_S = 0.4
"""The live picture follows the board form this long after the last key."""

HELP = """\
**Calibrate the camera**: measure its focal length and lens distortion, once per camera and resolution,
so that distances come out right. You need a flat printed board.

1. **Board**: chessboard or ChArUco, and its size. Count the **squares** (a chessboard of 10 x 7 squares
   has 9 x 6 inner corners: the line under the form says which corners will be looked for). Measure one
   square on the print with a ruler. ChArUco also needs the marker side and dictionary; tick *legacy*
   for boards made with OpenCV older than 4.6 or many online generators. When the board is right, its
   corners show in green on the live picture.
2. **Capture** (`Enter` on the form): hold the board still for a moment, then move it: across the whole
   picture and into all four corners, near and far, tilted left, right, up and down (up to about 45°).
   A view is kept when the board is found, sharp and different enough from the views kept so far; the
   line under the bars says why the last frame was skipped. Fill the **bars** (X, Y, Size, Skew turn
   green when covered) and the **grid** (a dot is a part of the picture no view reached yet).
3. **Solve** (`s`, from 4 views; 15-40 are best). It runs in the background: the app never freezes.
4. **Report**: the RMS error (under 0.5 px is good), the error of every view as a chart, the views
   left out and why, the *held-out* error (views predicted by a calibration made without them: the
   honest number), the verdict with its reasons, and the pose error to expect.
5. **Save** (`s` or Enter): `calib_data/<camera>.yaml` (ROS camera_info YAML). An older file is kept as a
   dated backup, never overwritten. The file becomes this camera's calibration: Home, Detect and Follow
   use it.

**Calibrate from a folder** (`f`) solves views you captured before (here, or with `posedetector capture`).
The views of every capture stay in `calib_data/views/`.

With the **synthetic camera** the picture is a rendered board waved in front of it, so the whole flow
works without a camera; the report then compares the result with the camera's true focal length.
"""

_STAGES = {
    "detect": "Finding the board in the views",
    "solve": "Solving the camera",
    "validate": "Checking it on views left out of the fit",
}


def board_spec(board: BoardSettings) -> PatternSpec:
    """The calibration core's pattern for the settings' board (counted in squares for both kinds)."""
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
    gx, gy = spec.grid
    if spec.kind == "chessboard":
        return f"looks for {gx} x {gy} inner corners"
    markers = (spec.cols * spec.rows) // 2
    return f"looks for {gx} x {gy} corners, {markers} markers"


def board_summary(spec: PatternSpec) -> str:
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


# --------------------------------------------------------------------------------------------- worker side


@dataclass
class CaptureView:
    """What the worker made of one frame (the payload of :class:`FrameProcessed`)."""

    spec: PatternSpec
    detection: Detection | None
    progress: CaptureProgress | None
    """The session's state after this frame, while capturing."""
    error: str | None = None
    """Capture stopped: a view could not be saved."""


def corners_overlay(det: Detection | None, spec: PatternSpec, kept: bool = False) -> Overlay:
    """The corners found as dots and the largest complete rectangle of them as an outline."""
    overlay = Overlay()
    if det is None:
        return overlay
    colour = (0, 255, 0)
    for x, y in det.corners_px:
        overlay.dots.append((float(x), float(y), colour))
    quad = outer_corners(det, spec.grid)
    if quad is not None:
        overlay.lines.append((quad, (0, 255, 0) if kept else (0, 200, 255), True))
    if kept:
        x, y = det.corners_px.min(axis=0)
        overlay.labels.append((float(x), float(y), " kept "))
    return overlay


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

    def __call__(self, frame: Frame) -> Processed:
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
        kept = progress is not None and progress.last.outcome == KEPT
        return Processed(
            image, CaptureView(self.spec, det, progress, error), corners_overlay(det, self.spec, kept)
        )


# --------------------------------------------------------------------------------------------- messages


@dataclass
class SolveProgress(Message, bubble=False):
    run: int
    stage: str
    done: int
    total: int

    def can_replace(self, message: Message) -> bool:
        return isinstance(message, SolveProgress) and message.run == self.run


@dataclass
class Solved(Message, bubble=False):
    run: int
    result: CalibrationResult


@dataclass
class SolveFailed(Message, bubble=False):
    run: int
    error: str


class _Cancelled(Exception):
    """The solve was abandoned (the screen was left)."""


@dataclass(frozen=True)
class SolveJob:
    run: int
    folder: Path
    spec: PatternSpec
    name: str
    processor: CaptureProcessor | None = None
    """The capture that filled ``folder`` (its last view is waited for), or None for an existing folder."""
    truth: CameraModel | None = None
    """The synthetic camera's exact model, to compare with."""
    note: str = ""


# --------------------------------------------------------------------------------------------- the report


def _ci(result: CalibrationResult, name: str) -> float:
    return 1.96 * result.solution.std.get(name, 0.0)


def report_summary(
    result: CalibrationResult,
    truth: CameraModel | None = None,
    note: str = "",
    settings_camera: CameraSettings | None = None,
) -> Table:
    """The numbers an operator needs, in words, one row each (the full text report comes below)."""
    cam = result.camera
    vs = result.viewset
    k = cam.camera_matrix
    w, h = cam.image_size
    level = result.verdict.level
    colour = {"good": "bold green", "usable": "bold yellow"}.get(level, "bold red")
    table = Table.grid(padding=(0, 1))
    table.add_column(style="bold", no_wrap=True, min_width=8)
    table.add_column()
    source = f"{len(result.used)} of {vs.n_images} views, {w}x{h}" + (f", {note}" if note else "")
    table.add_row("From", source)
    table.add_row("Board", board_summary(vs.spec))
    verdict = Text(level.upper(), colour)
    verdict.append(": ready to use" if level == "good" else "", colour)
    for reason in result.verdict.reasons:
        verdict.append(f"\n- {reason}", "yellow" if level == "usable" else "red")
    table.add_row("Verdict", verdict)
    ci = result.ci95_pct
    fx = Text(f"{k[0, 0]:.2f}, {k[1, 1]:.2f} px  (95 %: ±{ci['fx']:.2f} %, ±{ci['fy']:.2f} %)")
    if truth is not None and truth.image_size == cam.image_size:
        efx = (k[0, 0] - truth.fx) / truth.fx * 100
        efy = (k[1, 1] - truth.fy) / truth.fy * 100
        fx.append(f"\ntrue: {truth.fx:.2f}, {truth.fy:.2f} px ", "dim")
        fx.append(f"(off by {efx:+.3f} %, {efy:+.3f} %)", "green" if max(abs(efx), abs(efy)) < 1 else "red")
    table.add_row("fx, fy", fx)
    table.add_row(
        "cx, cy",
        f"{k[0, 2]:.2f}, {k[1, 2]:.2f} px  (95 %: ±{_ci(result, 'cx'):.2f}, ±{_ci(result, 'cy'):.2f} px)",
    )
    rms = result.rms_px
    rms_text = Text(f"{rms:.3f} px", "green" if rms < 0.5 else ("yellow" if rms < 1 else "red"))
    rms_text.append(f" over {sum(v.n_corners for v in result.used)} corners (under 0.5 px is good)")
    table.add_row("RMS", rms_text)
    if result.heldout is not None:
        ho = result.heldout.rms_px
        held = Text(f"{ho:.3f} px", "green" if ho <= max(1.5 * rms, rms + 0.1) else "yellow")
        held.append(" (each view predicted by a calibration made without it)")
    else:
        held = Text("too few views to check", "yellow")
    table.add_row("Held out", held)
    camera = settings_camera
    if camera is not None and camera.width and camera.height and (camera.width, camera.height) != (w, h):
        table.add_row(
            "Note",
            Text(
                f"your camera is set to {camera.width}x{camera.height}, these views are {w}x{h}: use the "
                f"calibration at {w}x{h} (the Camera screen sets the resolution), or calibrate again at "
                f"{camera.width}x{camera.height}",
                "yellow",
            ),
        )
    pose = "\n".join(
        f"a {p.marker_mm:g} mm marker at {p.distance_mm:g} mm: ±{p.depth_mm:.2f} mm in distance, "
        f"±{p.lateral_mm:.2f} mm sideways (95 %)"
        for p in result.pose_errors
    )
    if pose:
        table.add_row("Pose", pose)
    return table


def per_view_chart(result: CalibrationResult, width: int = 70) -> Text:
    """Each used view's reprojection error as a column (red: over 3x the median, yellow: over 2x)."""
    errors = [float(e) for e in result.solution.per_view_px]
    med = float(np.median(errors)) if errors else 0.0
    styles = ["red" if e > 3 * med else ("yellow" if e > 2 * med else "green") for e in errors]
    worst = int(np.argmax(errors)) if errors else 0
    head = Text()
    head.append("Error of each view", "bold")
    if errors:
        head.append(f" (px; median {med:.3f}, worst {result.used[worst].name} {errors[worst]:.3f})\n", "dim")
    chart = column_chart(errors, height=4, width=width, styles=styles, unit="")
    head.append_text(chart)
    head.append(f"\n{'':8}views 1..{len(errors)} in order", "dim")
    return head


def rejected_text(result: CalibrationResult) -> Text:
    rejected = result.all_rejected
    t = Text()
    if not rejected:
        t.append("Views left out: none", "bold")
        return t
    t.append(f"Views left out ({len(rejected)}):\n", "bold")
    for i, r in enumerate(rejected):
        t.append(f"  {r.name}: ", "yellow")
        t.append(r.reason + ("\n" if i < len(rejected) - 1 else ""))
    return t


# --------------------------------------------------------------------------------------------- the screen


class CalibrateScreen(LiveScreen):
    """Board settings, capture with coverage, solve, report and save."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("s", "solve", "Solve"),
        Binding("s", "save", "Save"),
        Binding("b", "board", "Board"),
        Binding("c", "capture_again", "Capture again"),
        Binding("f", "from_folder", "From a folder"),
        Binding("pagedown", "scroll_report(1)", "More", show=False),
        Binding("pageup", "scroll_report(-1)", "Back up", show=False),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.mode = "setup"
        """setup (the board form), capture, solving or report."""
        self.camera: CameraSettings | None = None
        self.spec: PatternSpec | None = None
        """The board the live picture looks for."""
        self.processor: CaptureProcessor | None = None
        self.truth: CameraModel | None = None
        self.result: CalibrationResult | None = None
        self.saved_path: Path | None = None
        self.last_view: CaptureView | None = None
        self._run = 0
        self._job: SolveJob | None = None
        self._form_timer: Timer | None = None
        self._capture_when_open = False
        self._panel_at = 0.0

    # ------------------------------------------------------------------ layout

    def compose_body(self) -> ComposeResult:
        board = self.pd_app.settings.board
        dicts = [(d.name, d.name) for d in all_dictionaries()]
        with ContentSwitcher(initial="cal-live", id="cal-switcher"):
            with Horizontal(id="cal-live"):
                with ContentSwitcher(initial="cal-board", id="cal-side", classes="side"):
                    with Vertical(id="cal-board"):
                        yield Static("Your board [dim](count squares)[/]", classes="label")
                        with Grid(id="board-form"):
                            yield Static("Type", classes="label")
                            yield Select(
                                [("Chessboard", "chessboard"), ("ChArUco", "charuco")],
                                value=board.kind, allow_blank=False, id="board-kind", compact=True,
                            )  # fmt: skip
                            yield Static("Squares", classes="label")
                            with Horizontal(id="squares"):
                                yield Input(
                                    str(board.squares_x), type="integer", id="squares-x", compact=True
                                )
                                yield Static(" x ", id="squares-by")
                                yield Input(
                                    str(board.squares_y), type="integer", id="squares-y", compact=True
                                )
                            yield Static("Square mm", classes="label")
                            yield Input(f"{board.square_mm:g}", type="number", id="square-mm", compact=True)
                            yield Static("Marker mm", classes="label")
                            yield Input(f"{board.marker_mm:g}", type="number", id="marker-mm", compact=True)
                            yield Static("Dictionary", classes="label")
                            yield Select(
                                dicts,
                                value=board.dictionary,
                                allow_blank=False,
                                id="board-dict",
                                compact=True,
                            )
                            yield Static("", classes="label")
                            yield Checkbox("legacy layout", board.legacy, id="board-legacy", compact=True)
                        yield Static("", id="board-check")
                        yield Button(
                            "Start capture (Enter)", variant="primary", id="start-capture", compact=True
                        )
                        yield Button("Calibrate from a folder", id="from-folder", compact=True)
                    with Vertical(id="cal-coverage"):
                        yield Static("", id="board-summary")
                        yield Static("", id="views-count")
                        yield Static("", id="last-decision")
                        yield Static("", id="bars")
                        yield Static("", id="grid")
                yield Preview("", id="preview")
            with Vertical(id="cal-report"):
                yield Static("", id="solve-stage")
                yield ProgressBar(id="solve-progress", show_eta=False)
                with VerticalScroll(id="report-scroll"):
                    yield Static("", id="report-summary")
                    yield Static("", id="report-chart")
                    yield Static("", id="report-rejected")
                    yield Static("", id="report-full")
                with Horizontal(id="report-buttons"):
                    yield Button("Save", variant="primary", id="save", compact=True)
                    yield Button("Capture again", id="capture-again", compact=True)
                    yield Button("From a folder", id="report-folder", compact=True)
                yield Static("", id="save-result")

    def on_mount(self) -> None:
        self.sub_title = "Calibrate"
        self.preview.border_title = "Live picture"
        self.camera = self.pd_app.settings.camera
        try:
            self.spec = board_spec(self.read_board())
        except PoseDetectorError as e:
            self._show_check(str(e), error=True)
            self.spec = board_spec(BoardSettings())
        else:
            self._show_check(corners_label(self.spec))
        self._kind_changed()
        self._focus_form()
        self.set_mode("setup")
        self.start_stream(self.camera)

    # ------------------------------------------------------------------ modes

    def set_mode(self, mode: str) -> None:
        self.mode = mode
        switcher = self.query_one("#cal-switcher", ContentSwitcher)
        switcher.current = "cal-report" if mode in ("solving", "report") else "cal-live"
        self.query_one("#cal-side", ContentSwitcher).current = (
            "cal-board" if mode == "setup" else "cal-coverage"
        )
        solving = mode == "solving"
        self.query_one("#solve-stage").display = solving
        self.query_one("#solve-progress").display = solving
        self.query_one("#report-buttons").display = mode == "report"
        if mode in ("capture", "solving"):
            self.set_focus(None)  # letters are keys here, not text
        self.refresh_bindings()
        self._say_next()

    def _focus_form(self) -> None:
        """The synthetic camera shows the board of the form: ready to start. A real one: start at the top."""
        if self.camera is not None and is_synthetic(self.camera.source):
            self.query_one("#start-capture", Button).focus()
        else:
            self.query_one("#board-kind", Select).focus()

    def _say_next(self) -> None:
        synthetic = self.camera is not None and is_synthetic(self.camera.source)
        if self.mode == "setup":
            if synthetic:
                self.hint(
                    "The synthetic camera shows this board being waved. Enter starts capturing views; "
                    "Tab changes the board."
                )
            else:
                self.hint(
                    "Describe your board (Tab: next box) and hold it in view: its corners show when found. "
                    "Then Start capture."
                )
        elif self.mode == "capture":
            n = self.processor.views_kept if self.processor else 0
            if n < MIN_VIEWS:
                more = f"{MIN_VIEWS - n} more view{'s' if MIN_VIEWS - n != 1 else ''} before s can solve"
            elif n < ENOUGH_VIEWS:
                more = f"s solves now; {ENOUGH_VIEWS}-{MAX_VIEWS} views are best"
            else:
                more = "s solves (or keep filling the bars and grid)"
            self.hint(
                f"Move the board slowly: whole picture, corners, near, far, tilted. {n} views kept: {more}."
            )
        elif self.mode == "solving":
            self.hint("Calibrating in the background ... Escape abandons it.")

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        mode = self.mode
        if action == "solve":
            if mode != "capture":
                return False
            return True if (self.processor and self.processor.views_kept >= MIN_VIEWS) else None
        if action == "save":
            return mode == "report" and self.result is not None and self.saved_path is None
        if action == "board":
            return mode == "capture"
        if action == "capture_again":
            return mode == "report"
        if action == "scroll_report":
            return mode == "report"
        if action == "from_folder":
            return mode != "solving"
        if action == "pause":
            return mode in ("setup", "capture") and super().check_action(action, parameters)
        return super().check_action(action, parameters)

    # ------------------------------------------------------------------ the board form

    def read_board(self) -> BoardSettings:
        """The form as :class:`BoardSettings`; raises :class:`PoseDetectorError` saying what to fix."""
        kind = str(self.query_one("#board-kind", Select).value)

        def number(widget_id: str, what: str, whole: bool = False) -> float:
            text = self.query_one(f"#{widget_id}", Input).value.strip()
            try:
                return int(text) if whole else float(text)
            except ValueError:
                raise PoseDetectorError(f"{what}: give a {'whole ' if whole else ''}number") from None

        sx = int(number("squares-x", "Squares across", True))
        sy = int(number("squares-y", "Squares down", True))
        square = number("square-mm", "Square mm")
        current = self.pd_app.settings.board
        marker = number("marker-mm", "Marker mm") if kind == "charuco" else current.marker_mm
        dictionary = str(self.query_one("#board-dict", Select).value)
        legacy = self.query_one("#board-legacy", Checkbox).value
        if kind == "chessboard" and marker >= square:
            marker = square * 0.7  # unused by chessboards, but must stay valid
        board = BoardSettings(kind, sx, sy, square, marker, dictionary, legacy)  # type: ignore[arg-type]
        board_spec(board)  # the core's own checks (sizes, markers in the dictionary)
        return board

    def _show_check(self, text: str, error: bool = False) -> None:
        self.query_one("#board-check", Static).update(Text(text, "red" if error else "green"))

    def _kind_changed(self) -> None:
        charuco = self.query_one("#board-kind", Select).value == "charuco"
        for wid in ("#marker-mm", "#board-dict", "#board-legacy"):
            self.query_one(wid).disabled = not charuco

    @on(Select.Changed, "#board-kind")
    def _on_kind(self) -> None:
        self._kind_changed()
        self._form_changed()

    @on(Input.Changed, "#board-form Input")
    @on(Select.Changed, "#board-dict")
    @on(Checkbox.Changed, "#board-legacy")
    def _form_changed(self) -> None:
        if not self.is_mounted or self.mode != "setup":
            return
        try:
            self._show_check(corners_label(board_spec(self.read_board())))
        except PoseDetectorError as e:
            self._show_check(str(e), error=True)
        if self._form_timer is not None:
            self._form_timer.stop()
        self._form_timer = self.set_timer(FORM_DELAY_S, self.apply_board)

    def apply_board(self) -> PatternSpec | None:
        """Validate the form; a valid board is saved and becomes the one the live picture looks for."""
        if self._form_timer is not None:
            self._form_timer.stop()
            self._form_timer = None
        try:
            board = self.read_board()
        except PoseDetectorError as e:
            self._show_check(str(e), error=True)
            return None
        spec = board_spec(board)
        self._show_check(corners_label(spec))
        if board != self.pd_app.settings.board:
            self.pd_app.update_settings(board=board)
        if spec != self.spec:
            self.spec = spec
            if self.camera is not None and is_synthetic(self.camera.source):
                self.start_stream(self.camera)  # the synthetic camera shows the new board
            elif self.processor is not None:
                self.processor = CaptureProcessor(spec)  # the worker picks it up with the next frame
        return spec

    # ------------------------------------------------------------------ the live source

    def build_source(self, camera: CameraSettings) -> FrameSource:
        spec = self.spec
        assert spec is not None
        if is_synthetic(camera.source):
            return WavingBoardSource(camera, spec, self.pd_app.make_source)
        return super().build_source(camera)

    def make_processor(self, source: FrameSource, info: SourceInfo) -> tuple[FrameProcessor, str]:
        spec = self.spec
        assert spec is not None
        processor = CaptureProcessor(spec)
        self.processor = processor
        self.truth = source.hints.camera_model if isinstance(source, WavingBoardSource) else None
        return _Switchable(self, processor), ""

    def stream_opened(self, message: SourceOpened) -> None:
        if self._capture_when_open:
            self._capture_when_open = False
            self._begin_capture()

    def frame_shown(self, message: FrameProcessed) -> None:
        view: CaptureView = message.payload
        self.last_view = view
        det = view.detection
        if det is None:
            self.preview.border_subtitle = "no board in view"
        else:
            self.preview.border_subtitle = f"board found: {det.n_corners} corners"
        if view.error:
            self.hint(view.error, error=True)
        if self.mode == "capture" and view.progress is not None:
            now = time.monotonic()
            kept = view.progress.last.outcome == KEPT
            if kept or now - self._panel_at > 0.25:
                self._panel_at = now
                self._show_progress(view.progress)
                if kept:
                    self._say_next()
                    self.refresh_bindings()

    def stream_failed(self, message: SourceFailed) -> None:
        if self.mode in ("setup", "capture"):
            error = message.error.rstrip(".")
            self.hint(f"{error}. 'Calibrate from a folder' works without a camera.", error=True)

    def stream_closed(self, message: SourceClosed) -> None:
        if message.ended and self.mode in ("setup", "capture"):
            self.hint(f"The source ended after {message.frames} frames.")

    # ------------------------------------------------------------------ capture

    @on(Input.Submitted, "#board-form Input")
    @on(Button.Pressed, "#start-capture")
    def action_start_capture(self) -> None:
        if self.mode != "setup":
            return
        before = self.spec
        spec = self.apply_board()
        if spec is None:
            self.hint("Fix the board first (see the red line).", error=True)
            return
        if not self.streaming:
            if self.camera is not None:
                self._capture_when_open = True
                self.hint(
                    f"Opening {self.pd_app.settings.camera_name} again; capture starts when it delivers."
                )
                self.start_stream(self.camera)
            return
        if spec != before and self.camera is not None and is_synthetic(self.camera.source):
            self._capture_when_open = True  # the stream restarts with the new board
            return
        if self.source_info is None or self.processor is None:
            self._capture_when_open = True  # still opening
            return
        self._begin_capture()

    def _views_folder(self, name: str) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        folder = VIEWS_DIR / f"{name}-{stamp}"
        n = 1
        while folder.exists():
            n += 1
            folder = VIEWS_DIR / f"{name}-{stamp}-{n}"
        return folder

    def _begin_capture(self) -> None:
        processor, spec = self.processor, self.spec
        if processor is None or spec is None or self.camera is None:
            return
        settings = self.pd_app.settings
        name = camera_file_name(settings.camera_name, self.camera.source, self.source_info)
        try:
            folder = ViewFolder(
                self._views_folder(name),
                spec,
                self.source_info.description if self.source_info else self.camera.source,
                name,
            )
        except PoseDetectorError as e:
            self.hint(f"Cannot capture: {e}", error=True)
            return
        processor.begin(folder)
        self.query_one("#board-summary", Static).update(Text(board_summary(spec), "bold"))
        self.notify(f"The views kept are saved in {folder.path.resolve()}", title="Capturing", timeout=6)
        self._show_progress(None)
        self.set_mode("capture")

    def _show_progress(self, progress: CaptureProgress | None) -> None:
        n = progress.views_kept if progress is not None else 0
        count = Text()
        count.append(f"{n} view{'s' if n != 1 else ''} kept", "bold green" if n >= ENOUGH_VIEWS else "bold")
        count.append(f" of {MAX_VIEWS}", "dim")
        if n >= MIN_VIEWS:
            count.append(" · s solves", "bold")
        self.query_one("#views-count", Static).update(count)
        if progress is None:
            size = (self.source_info.width, self.source_info.height) if self.source_info else (640, 480)
            self.query_one("#bars", Static).update(bars_text(bars([])))
            self.query_one("#grid", Static).update(grid_text(grid_counts([], size)))
            self.query_one("#last-decision", Static).update(Text("Waiting for the board ...", "dim"))
            return
        self.query_one("#bars", Static).update(bars_text(progress.bars))
        self.query_one("#grid", Static).update(grid_text(progress.grid))
        d = progress.last
        last = Text()
        if d.outcome == KEPT:
            last.append(d.reason, "green")
        else:
            last.append("skipped: ", "yellow")
            last.append(d.reason)
        if progress.done:
            last.append(f"\n{MAX_VIEWS} views: capture done, s solves", "bold green")
        elif progress.bars_complete:
            last.append("\ncoverage complete", "green")
        self.query_one("#last-decision", Static).update(last)

    def action_board(self) -> None:
        """Back to the board form (the views kept so far stay in their folder)."""
        if self.mode != "capture":
            return
        if self.processor is not None:
            self.processor.finish()
            n = self.processor.views_kept
            if n and self.processor.folder is not None:
                self.notify(f"The {n} views kept stay in {self.processor.folder.path}.", timeout=8)
            self.processor = CaptureProcessor(self.processor.spec)
        self.set_mode("setup")
        self._focus_form()

    # ------------------------------------------------------------------ solving

    def action_solve(self) -> None:
        processor = self.processor
        if self.mode != "capture" or processor is None or processor.folder is None or self.spec is None:
            return
        n = processor.views_kept
        if n < MIN_VIEWS:
            self.hint(f"Only {n} views so far: at least {MIN_VIEWS} are needed.", error=True)
            return
        processor.capturing = False
        self.stop_stream()  # frees the CPU for the solver; the camera is released
        note = f"captured just now in {processor.folder.path}"
        self._start_solve(
            processor.folder.path, self.spec, processor.folder.meta["camera_name"], processor, note
        )

    def _start_solve(
        self,
        folder: Path,
        spec: PatternSpec,
        name: str,
        processor: CaptureProcessor | None,
        note: str,
    ) -> None:
        self._run += 1
        truth = self.truth if processor is not None else None
        self._job = SolveJob(self._run, folder, spec, name, processor, truth, note)
        self.result = None
        self.saved_path = None
        for wid in ("#report-summary", "#report-chart", "#report-rejected", "#report-full", "#save-result"):
            self.query_one(wid, Static).update("")
        self.query_one("#solve-stage", Static).update(f"Calibrating from the views {note} ...")
        self.query_one("#solve-progress", ProgressBar).update(total=None, progress=0)
        self.set_mode("solving")
        self._solve(self._job)

    @work(thread=True, exclusive=True, group="solve", exit_on_error=False, description="Calibrating")
    def _solve(self, job: SolveJob) -> None:
        worker = get_current_worker()

        def progress(stage: str, done: int, total: int) -> None:
            if worker.is_cancelled:
                raise _Cancelled
            self.post_message(SolveProgress(job.run, stage, done, total))

        try:
            if job.processor is not None:
                job.processor.finish()  # the last view is on disk
            views = detect_folder(job.folder, job.spec, progress=progress)
            result = calibrate(views, ModelOptions(), job.name, progress=progress)
        except _Cancelled:
            return
        except PoseDetectorError as e:
            self.post_message(SolveFailed(job.run, for_the_app(str(e))))
        except Exception as e:  # noqa: BLE001 - a bug, but the operator gets a message
            log.exception("calibration failed")
            self.post_message(SolveFailed(job.run, f"unexpected error: {type(e).__name__}: {e}"))
        else:
            self.post_message(Solved(job.run, result))

    @on(SolveProgress)
    def _solve_progress(self, message: SolveProgress) -> None:
        if message.run != self._run or self.mode != "solving":
            return
        what = _STAGES.get(message.stage, message.stage)
        self.query_one("#solve-stage", Static).update(f"{what} ... {message.done}/{message.total}")
        self.query_one("#solve-progress", ProgressBar).update(total=message.total, progress=message.done)

    @on(Solved)
    def _solved(self, message: Solved) -> None:
        if message.run != self._run:
            return
        job = self._job
        result = message.result
        self.result = result
        self.query_one("#report-summary", Static).update(
            report_summary(
                result, job.truth if job else None, job.note if job else "", self.pd_app.settings.camera
            )
        )
        width = max(30, self.query_one("#report-scroll").size.width - 2)
        self.query_one("#report-chart", Static).update(per_view_chart(result, width))
        self.query_one("#report-rejected", Static).update(rejected_text(result))
        full = Text("Full report\n", "bold")
        full.append("\n".join(result.report_lines()), "dim")
        self.query_one("#report-full", Static).update(full)
        path = self.calibration_path(result)
        save = self.query_one("#save", Button)
        save.label = f"Save as {path} (Enter)"
        self.set_mode("report")
        save.focus()
        level = result.verdict.level
        advice = {
            "good": "Good calibration.",
            "usable": "Usable, with the reasons shown; more varied views would improve it.",
            "redo": "Not good enough: capture again with more varied views.",
        }[level]
        self.hint(f"{advice} Enter saves it as {path}. PgDn: the rest of the report; c captures again.")
        self.query_one("#report-scroll", VerticalScroll).scroll_home(animate=False)

    @on(SolveFailed)
    def _solve_failed(self, message: SolveFailed) -> None:
        if message.run != self._run:
            return
        self.result = None
        self.query_one("#report-summary", Static).update(
            Text.assemble(("Calibration failed\n\n", "bold red"), message.error)
        )
        self.set_mode("report")
        self.query_one("#save").display = False
        self.query_one("#capture-again", Button).focus()
        self.hint(f"Not calibrated: {message.error}", error=True)

    def action_scroll_report(self, pages: int) -> None:
        scroll = self.query_one("#report-scroll", VerticalScroll)
        if pages > 0:
            scroll.scroll_page_down()
        else:
            scroll.scroll_page_up()

    # ------------------------------------------------------------------ saving

    def calibration_path(self, result: CalibrationResult) -> Path:
        return CALIB_DIR / f"{safe_name(result.camera.name)}.yaml"

    @on(Button.Pressed, "#save")
    def action_save(self) -> None:
        result = self.result
        if self.mode != "report" or result is None or self.camera is None:
            return
        path = self.calibration_path(result)
        try:
            saved = save_calibration(result.camera, path, "ros", result.file_keys())
        except PoseDetectorError as e:
            self.hint(f"Not saved: {e}", error=True)
            return
        settings = self.pd_app.settings
        source = settings.camera.source
        registered = self.pd_app.update_settings(
            calibrations=settings.with_calibration(source, saved.path).calibrations
        )
        self.saved_path = saved.path.resolve()
        text = Text()
        text.append("Saved ", "bold green")
        text.append(f"{self.saved_path} (ROS camera_info YAML)\n")
        if saved.backup is not None:
            text.append("The previous file is kept as ", "dim")
            text.append(f"{saved.backup.resolve()}\n")
        if registered:
            text.append(f"It is now the calibration of {settings.camera_name}", "bold")
            if is_synthetic(source):
                text.append(" (Detect still uses the synthetic camera's exact model).")
            else:
                text.append(": Detect and Follow use it.")
        self.query_one("#save-result", Static).update(text)
        save = self.query_one("#save", Button)
        save.label = "Saved"
        save.disabled = True
        self.query_one("#capture-again", Button).focus()
        self.hint(f"Saved {self.saved_path}. Escape: back to the menu (or c captures again).")
        self.refresh_bindings()

    # ------------------------------------------------------------------ again, folder

    @on(Button.Pressed, "#capture-again")
    def action_capture_again(self) -> None:
        if self.mode != "report":
            return
        save = self.query_one("#save", Button)
        save.display, save.disabled = True, False
        self.result = None
        self.processor = None
        self.set_mode("setup")
        self._focus_form()
        if self.camera is not None:
            self.start_stream(self.camera)

    @on(Button.Pressed, "#from-folder")
    @on(Button.Pressed, "#report-folder")
    def action_from_folder(self) -> None:
        if self.mode == "solving":
            return
        start = VIEWS_DIR if VIEWS_DIR.is_dir() else Path.cwd()
        self.app.push_screen(
            PathPicker(
                "Calibrate from a folder of views",
                "A folder of board views (PNG or JPG) of this camera at one resolution: one from an earlier "
                "capture here (calib_data/views/...), or from 'posedetector capture'. Its capture.json gives "
                "the board; without one, the board of the form is used.",
                start=start,
            ),
            self._folder_picked,
        )

    def _folder_picked(self, path: Path | None) -> None:
        if path is None:
            return
        if not path.is_dir():
            what = "is a file, not a folder" if path.exists() else "does not exist"
            self.hint(f"{path} {what}: pick the folder holding the views.", error=True)
            return
        meta = read_capture_meta(path) or {}
        spec: PatternSpec | None = None
        note = f"in {path}"
        if isinstance(meta.get("pattern"), dict):
            with contextlib.suppress(PoseDetectorError, KeyError, TypeError, ValueError):
                spec = PatternSpec.from_dict(meta["pattern"])
                note += " (board from its capture.json)"
        if spec is None:
            spec = self.apply_board() if self.mode == "setup" else self.spec
            if spec is None:
                self.hint(
                    "Fix the board first (see the red line): the folder has no capture.json.", error=True
                )
                return
        settings = self.pd_app.settings
        name = str(meta.get("camera_name") or "") or camera_file_name(
            settings.camera_name, settings.camera.source, self.source_info
        )
        if self.processor is not None:
            self.processor.finish()
        self.stop_stream()
        self._start_solve(path, spec, safe_name(name), None, note)

    # ------------------------------------------------------------------ leaving

    def on_unmount(self) -> None:
        if self.processor is not None:
            self.processor.capturing = False
        self.workers.cancel_group(self, "solve")


class _BoardFrame(Frame):
    """A frame of the waving board, rendered the first time its image is read (only shown frames are)."""

    def __init__(self, board: SyntheticBoardSource, index: int, timestamp_s: float, clock_index: int) -> None:
        self._board: SyntheticBoardSource | None = board
        self._board_index = index
        self._image: np.ndarray | None = None
        super().__init__(None, clock_index, timestamp_s, None, None)  # type: ignore[arg-type]

    @property  # type: ignore[override]
    def image(self) -> np.ndarray:
        if self._image is None and self._board is not None:
            self._image, self._board = self._board.scene.render(self._board_index)[0], None
        return self._image  # type: ignore[return-value]

    @image.setter
    def image(self, value: np.ndarray | None) -> None:
        self._image = value


class WavingBoardSource(FrameSource):
    """The synthetic camera showing the board being calibrated, waved in front of it.

    The board is :class:`~posedetector.sources.synthetic_board.SyntheticBoardSource`'s (the camera's exact
    model at the chosen size). Its timing comes from the app's own source for the synthetic camera, opened
    at a tiny size so that rendering it costs nothing: that source decides the frame rate and when the
    frames end (tests throttle and count it), and each of its frames shows the board at its timestamp.
    """

    CLOCK_SIZE = (16, 16)

    def __init__(
        self, camera: CameraSettings, spec: PatternSpec, factory: Callable[[CameraSettings], FrameSource]
    ) -> None:
        seed = camera.source.split(":", 1)[1] if ":" in camera.source else "0"
        board_camera = CameraSettings(
            f"synthetic-board:{seed}", camera.width or 640, camera.height or 480, camera.fps or 30.0
        )
        self.board = SyntheticBoardSource(board_camera, spec.geometry())
        self.hints = self.board.hints
        w, h = self.CLOCK_SIZE
        self.clock = factory(dataclasses.replace(camera, width=w, height=h))
        self._info: SourceInfo | None = None

    def open(self) -> SourceInfo:
        clock = self.clock.open()
        board = self.board.open()
        self._info = dataclasses.replace(board, fps=clock.fps or board.fps)
        return self._info

    @property
    def info(self) -> SourceInfo:
        return self._info or self.board.info

    def frames(self) -> Iterator[Frame]:
        fps = self.board.scene.fps
        for f in self.clock.frames():
            yield _BoardFrame(self.board, round(f.timestamp_s * fps), f.timestamp_s, f.index)

    def close(self) -> None:
        try:
            self.clock.close()
        finally:
            self.board.close()


class _Switchable:
    """The processor the worker calls: the screen's current one (swapped when the board changes)."""

    def __init__(self, screen: CalibrateScreen, first: CaptureProcessor) -> None:
        self._screen = screen
        self._first = first

    def __call__(self, frame: Frame) -> Processed:
        processor = self._screen.processor or self._first
        return processor(frame)
