"""Calibrate: the board, a live picture of its corners, automatic capture with the coverage, solve, save.

The screen renders a :class:`~posedetector.app.calibration_session.CalibrationSession` (which holds the
flow without Textual) one pane at a time: the board form (:class:`BoardForm`) or the capture's coverage
(:class:`CapturePanel`) left of the live picture, then the solve's progress and the report with Save
(:class:`ReportPane`). "Calibrate from a folder" (a :class:`PathPicker`) solves views captured earlier,
here or by ``posedetector capture``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.message import Message
from textual.widgets import Button, ContentSwitcher, Input
from textual.worker import get_current_worker

from posedetector.app import calibration_session as cal
from posedetector.app.calibration_session import CaptureView, Solved, SolveJob, board_spec
from posedetector.app.live import FrameProcessor, Processed
from posedetector.app.status import is_synthetic
from posedetector.calibration import PatternSpec
from posedetector.errors import PoseDetectorError
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import BoardSettings
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import LiveScreen
from posedetector.tui.widgets.board_form import BoardForm
from posedetector.tui.widgets.calibration_report import ReportPane, report_summary, saved_text
from posedetector.tui.widgets.capture_panel import CapturePanel, corners_overlay
from posedetector.tui.widgets.path_picker import PathPicker
from posedetector.tui.widgets.preview import Preview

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


@dataclass
class SolveProgress(Message, bubble=False):
    run: int
    stage: str
    done: int
    total: int

    def can_replace(self, message: Message) -> bool:
        return isinstance(message, SolveProgress) and message.run == self.run


@dataclass
class SolveFinished(Message, bubble=False):
    solved: Solved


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
        self.session = cal.CalibrationSession(board_spec(BoardSettings()))
        self.camera: CameraSettings | None = None
        self.last_view: CaptureView | None = None
        self._capture_when_open = False
        self._panel_at = 0.0

    # The session's state, read-only, as the screen's.
    mode = property(lambda self: self.session.mode)
    processor = property(lambda self: self.session.processor)
    truth = property(lambda self: self.session.truth)
    result = property(lambda self: self.session.result)
    saved_path = property(lambda self: self.session.saved_path)

    @property
    def synthetic(self) -> bool:
        return self.camera is not None and is_synthetic(self.camera.source)

    def compose_body(self) -> ComposeResult:
        self.form = BoardForm(lambda: self.pd_app.settings.board, id="cal-board")
        self.panel = CapturePanel(id="cal-coverage")
        self.report = ReportPane(id="cal-report")
        with ContentSwitcher(initial="cal-live", id="cal-switcher"):
            with Horizontal(id="cal-live"):
                with ContentSwitcher(initial="cal-board", id="cal-side", classes="side"):
                    yield self.form
                    yield self.panel
                yield Preview("", id="preview")
            yield self.report

    def on_mount(self) -> None:
        self.sub_title = "Calibrate"
        self.preview.border_title = "Live picture"
        self.camera = self.pd_app.settings.camera
        board = self.form.check()
        if board is not None:
            self.session.spec = board_spec(board)
        self._focus_form()
        self.set_mode(cal.SETUP)
        self.start_stream(self.camera)

    # ------------------------------------------------------------------ modes

    def set_mode(self, mode: str) -> None:
        self.session.mode = mode
        self.query_one("#cal-switcher", ContentSwitcher).current = (
            "cal-report" if mode in (cal.SOLVING, cal.REPORT) else "cal-live"
        )
        self.query_one("#cal-side", ContentSwitcher).current = (
            "cal-board" if mode == cal.SETUP else "cal-coverage"
        )
        self.report.show_mode(mode)
        self.form.editing = mode == cal.SETUP
        if mode in (cal.CAPTURE, cal.SOLVING):
            self.set_focus(None)  # letters are keys here, not text
        self.refresh_bindings()
        self._say_next()

    def _focus_form(self) -> None:
        """The synthetic camera shows the board of the form: ready to start. A real one: start at the top."""
        self.query_one("#start-capture" if self.synthetic else "#board-kind").focus()

    def _say_next(self) -> None:
        text = self.session.next_step(self.synthetic)
        if text is not None:
            self.hint(text)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        allowed = self.session.allows(action)
        return super().check_action(action, parameters) if allowed is True else allowed

    # ------------------------------------------------------------------ the board form

    @on(BoardForm.Settled)
    def _form_settled(self) -> None:
        self.apply_board()

    def apply_board(self) -> PatternSpec | None:
        """Validate the form; a valid board is saved and becomes the one the live picture looks for."""
        self.form.forget_edits()
        board = self.form.check()
        if board is None:
            return None
        spec = board_spec(board)
        if board != self.pd_app.settings.board:
            self.pd_app.update_settings(board=board)
        if self.session.set_board(spec, self.synthetic) and self.camera is not None:
            self.start_stream(self.camera)  # the synthetic camera shows the new board
        return spec

    # ------------------------------------------------------------------ the live source

    def build_source(self, camera: CameraSettings) -> FrameSource:
        return self.session.build_source(camera, super().build_source)

    def make_processor(self, source: FrameSource, info: SourceInfo) -> tuple[FrameProcessor, str]:
        first = self.session.open_processor(source)

        def process(frame: Frame) -> Processed:
            view = (self.session.processor or first)(frame)  # the current board's, when it changed
            return Processed(frame.image, view, corners_overlay(view))

        return process, ""

    def stream_opened(self, message: SourceOpened) -> None:
        if self._capture_when_open:
            self._capture_when_open = False
            self._begin_capture()

    def frame_shown(self, message: FrameProcessed) -> None:
        view: CaptureView = message.payload
        self.last_view = view
        det = view.detection
        found = f"board found: {det.n_corners} corners" if det is not None else "no board in view"
        self.preview.border_subtitle = found
        if view.error:
            self.hint(view.error, error=True)
        if self.mode == cal.CAPTURE and view.progress is not None:
            now = time.monotonic()
            if view.kept or now - self._panel_at > 0.25:
                self._panel_at = now
                self._show_progress(view)
                if view.kept:
                    self._say_next()
                    self.refresh_bindings()

    def stream_failed(self, message: SourceFailed) -> None:
        if self.mode in (cal.SETUP, cal.CAPTURE):
            error = message.error.rstrip(".")
            self.hint(f"{error}. 'Calibrate from a folder' works without a camera.", error=True)

    def stream_closed(self, message: SourceClosed) -> None:
        if message.ended and self.mode in (cal.SETUP, cal.CAPTURE):
            self.hint(f"The source ended after {message.frames} frames.")

    # ------------------------------------------------------------------ capture

    @on(Input.Submitted, "#board-form Input")
    @on(Button.Pressed, "#start-capture")
    def action_start_capture(self) -> None:
        if self.mode != cal.SETUP:
            return
        before = self.session.spec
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
        if (spec != before and self.synthetic) or self.source_info is None or self.processor is None:
            self._capture_when_open = True  # the stream restarts with the new board, or is still opening
            return
        self._begin_capture()

    def _begin_capture(self) -> None:
        if self.camera is None:
            return
        try:
            folder = self.session.begin_capture(
                self.pd_app.settings.camera_name, self.camera.source, self.source_info
            )
        except PoseDetectorError as e:
            self.hint(f"Cannot capture: {e}", error=True)
            return
        if folder is None:
            return
        self.panel.start(self.session.spec)
        self.notify(f"The views kept are saved in {folder.path.resolve()}", title="Capturing", timeout=6)
        self._show_progress(None)
        self.set_mode(cal.CAPTURE)

    def _show_progress(self, view: CaptureView | None) -> None:
        size = (self.source_info.width, self.source_info.height) if self.source_info else (640, 480)
        self.panel.show(view.progress if view is not None else None, size)

    def action_board(self) -> None:
        """Back to the board form (the views kept so far stay in their folder)."""
        if self.mode != cal.CAPTURE:
            return
        kept, where = self.session.back_to_board()
        if kept and where is not None:
            self.notify(f"The {kept} views kept stay in {where}.", timeout=8)
        self.set_mode(cal.SETUP)
        self._focus_form()

    # ------------------------------------------------------------------ solving

    def action_solve(self) -> None:
        try:
            job = self.session.capture_job()
        except PoseDetectorError as e:
            self.hint(str(e), error=True)
            return
        if job is not None:
            self.stop_stream()  # frees the CPU for the solver; the camera is released
            self._start_solve(job)

    def _start_solve(self, job: SolveJob) -> None:
        self.report.solving(job.note)
        self.set_mode(cal.SOLVING)
        self._solve(job)

    @work(thread=True, exclusive=True, group="solve", exit_on_error=False, description="Calibrating")
    def _solve(self, job: SolveJob) -> None:
        worker = get_current_worker()

        def progress(stage: str, done: int, total: int) -> None:
            self.post_message(SolveProgress(job.run, stage, done, total))

        solved = cal.solve(job, progress, lambda: worker.is_cancelled)
        if solved is not None:
            self.post_message(SolveFinished(solved))

    @on(SolveProgress)
    def _solve_progress(self, message: SolveProgress) -> None:
        if message.run == self.session.run and self.mode == cal.SOLVING:
            self.report.progress(cal.STAGES.get(message.stage, message.stage), message.done, message.total)

    @on(SolveFinished)
    def _solved(self, message: SolveFinished) -> None:
        if not self.session.finished(message.solved):
            return
        result, job, report = self.result, self.session.job, self.report
        if result is None:
            report.show_failure(message.solved.error)
            self.set_mode(cal.REPORT)
            self.query_one("#save").display = False
            self.query_one("#capture-again", Button).focus()
            self.hint(f"Not calibrated: {message.solved.error}", error=True)
            return
        summary = report_summary(
            result, job.truth if job else None, job.note if job else "", self.pd_app.settings.camera
        )
        path = self.session.calibration_path(result)
        report.show_result(result, summary, path)
        self.set_mode(cal.REPORT)
        self.query_one("#save", Button).focus()
        advice = cal.ADVICE[result.verdict.level]
        self.hint(f"{advice} Enter saves it as {path}. PgDn: the rest of the report; c captures again.")
        self.query_one("#report-scroll").scroll_home(animate=False)

    def action_scroll_report(self, pages: int) -> None:
        self.report.scroll(pages)

    # ------------------------------------------------------------------ saving

    @on(Button.Pressed, "#save")
    def action_save(self) -> None:
        if self.camera is None:
            return
        try:
            saved = self.session.save()
        except PoseDetectorError as e:
            self.hint(f"Not saved: {e}", error=True)
            return
        if saved is None:
            return
        settings = self.pd_app.settings
        source = settings.camera.source
        registered = self.pd_app.update_settings(
            calibrations=settings.with_calibration(source, saved.path).calibrations
        )
        self.report.show_saved(saved_text(saved, registered, settings.camera_name, is_synthetic(source)))
        self.query_one("#capture-again", Button).focus()
        self.hint(f"Saved {self.saved_path}. Escape: back to the menu (or c captures again).")
        self.refresh_bindings()

    # ------------------------------------------------------------------ again, folder

    @on(Button.Pressed, "#capture-again")
    def action_capture_again(self) -> None:
        if self.mode != cal.REPORT:
            return
        self.report.reset_save()
        self.session.capture_again()
        self.set_mode(cal.SETUP)
        self._focus_form()
        if self.camera is not None:
            self.start_stream(self.camera)

    @on(Button.Pressed, "#from-folder")
    @on(Button.Pressed, "#report-folder")
    def action_from_folder(self) -> None:
        if self.mode == cal.SOLVING:
            return
        start = self.session.views_dir if self.session.views_dir.is_dir() else Path.cwd()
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
        settings = self.pd_app.settings
        name = cal.camera_file_name(settings.camera_name, settings.camera.source, self.source_info)
        try:
            job = self.session.folder_job(path, self.apply_board, name)
        except PoseDetectorError as e:
            self.hint(str(e), error=True)
            return
        self.stop_stream()
        self._start_solve(job)

    def on_unmount(self) -> None:
        self.session.leave()
        self.workers.cancel_group(self, "solve")
