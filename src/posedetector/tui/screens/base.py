"""What every screen shares: header, hint line, footer, help and Escape; and the live-source worker.

:class:`LiveScreen` is the base of every screen that shows a camera: call :meth:`LiveScreen.start_stream`
and override :meth:`LiveScreen.make_processor` (worker thread: turn a frame into a preview image and a
payload) and the ``stream_*`` / :meth:`LiveScreen.frame_shown` hooks (UI thread). The worker downscales
for the preview, drops stale frames and always releases the source, also when the screen is left.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.screen import Screen
from textual.widgets import Footer, Header, Static
from textual.worker import get_current_worker

from posedetector.app.live import FrameGrabber, FrameProcessor, RateMeter, show_frame
from posedetector.app.status import for_the_app
from posedetector.errors import PoseDetectorError
from posedetector.io.settings import CameraSettings
from posedetector.sources.base import FrameSource, SourceInfo
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.widgets.preview import Preview, make_picture

if TYPE_CHECKING:
    from posedetector.tui.app import PoseDetectorApp

log = logging.getLogger(__name__)


class BaseScreen(Screen[None]):
    """A screen of the app: header, body, a line saying what to do next, and the footer with its keys."""

    HELP: ClassVar[str] = ""
    """Markdown shown by the help panel (F1 or ?): what this screen is for and what to do next."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back"),
        Binding("f1", "help", "Help"),
        Binding("question_mark", "help", "Help", show=False),
    ]

    @property
    def pd_app(self) -> PoseDetectorApp:
        return self.app  # type: ignore[return-value]

    def compose(self) -> ComposeResult:
        yield Header(show_clock=False, icon="")
        yield from self.compose_body()
        with Horizontal(id="hint-row"):
            yield Static("", id="hint")
            yield Static(" Space: EMERGENCY STOP ", id="estop")
        yield Footer()

    def compose_body(self) -> ComposeResult:
        """The screen's own widgets, between the header and the hint line."""
        yield from ()

    def hint(self, text: str, error: bool = False) -> None:
        """Say what to do next (the line above the footer)."""
        widget = self.query_one("#hint", Static)
        widget.update(text)
        widget.set_class(error, "error")

    def action_back(self) -> None:
        if len(self.app.screen_stack) > 2:
            self.app.pop_screen()

    def action_help(self) -> None:
        from posedetector.tui.screens.help import HelpScreen

        self.app.push_screen(HelpScreen(self.sub_title or self.title or "", self.HELP))


class LiveScreen(BaseScreen):
    """A screen showing a live source in ``#preview`` (a :class:`Preview` the subclass composes)."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("p", "pause", "Pause")]

    def __init__(self) -> None:
        super().__init__()
        self.stream = 0
        """Number of the current stream; messages of older ones are ignored."""
        self.streaming = False
        self.paused = False
        """While paused the worker keeps reading (and recording) but posts no frames."""
        self.source_info: SourceInfo | None = None
        self.last_frame: FrameProcessed | None = None
        self.display_fps = RateMeter()

    @property
    def preview(self) -> Preview:
        return self.query_one("#preview", Preview)

    # ------------------------------------------------------------------ control (UI thread)

    def start_stream(self, camera: CameraSettings) -> int:
        """(Re)start reading ``camera``; any previous stream of this screen is stopped first."""
        self.stream += 1
        self.streaming = True
        self.paused = False
        self.refresh_bindings()
        self.source_info = None
        self.last_frame = None
        self.preview.clear(f"Opening {camera.source} ...")
        self._read_source(camera, self.stream, self.preview)
        return self.stream

    def stop_stream(self) -> None:
        """Stop reading; the worker releases the source in its own thread."""
        self.stream += 1
        self.streaming = False
        self.refresh_bindings()
        self.workers.cancel_group(self, "source")

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "pause":
            return self.streaming  # hidden from the footer while nothing streams
        return True

    def action_pause(self) -> None:
        if not self.streaming:
            return
        self.paused = not self.paused
        self.preview.border_subtitle = "paused (p resumes)" if self.paused else ""

    # ------------------------------------------------------------------ hooks

    def build_source(self, camera: CameraSettings) -> FrameSource:
        """Worker thread: build (not open) the source. Default: the app's source factory."""
        return self.pd_app.make_source(camera)

    def make_processor(self, source: FrameSource, info: SourceInfo) -> tuple[FrameProcessor, str]:
        """Worker thread, after the source opened: the per-frame processor and a line saying what it does.

        Raise :class:`~posedetector.errors.PoseDetectorError` to refuse (e.g. no calibration).
        """
        return show_frame, ""

    def stream_opened(self, message: SourceOpened) -> None:
        """UI thread: the source is open (``message.info`` is the mode obtained)."""

    def frame_shown(self, message: FrameProcessed) -> None:
        """UI thread: a frame was just put in the preview; show its payload."""

    def stream_failed(self, message: SourceFailed) -> None:
        """UI thread: the source failed; the preview already shows the error."""

    def stream_closed(self, message: SourceClosed) -> None:
        """UI thread: the source was released."""

    # ------------------------------------------------------------------ the worker

    @work(thread=True, exclusive=True, group="source", exit_on_error=False, description="Reading frames")
    def _read_source(self, camera: CameraSettings, stream: int, preview: Preview) -> None:
        worker = get_current_worker()
        registry = self.pd_app.sources
        grabber: FrameGrabber | None = None
        ended = False

        def cancelled() -> bool:
            return worker.is_cancelled

        try:
            # A camera opens only once: wait for the previous screen's worker to release it.
            if not registry.wait_all_closed(5.0, cancelled) and not worker.is_cancelled:
                raise PoseDetectorError("the previous source is still closing; try again")
            if worker.is_cancelled:
                return
            source = self.build_source(camera)
            grabber = FrameGrabber(source, camera.source)
            registry.add(grabber)
            grabber.start()
            info = grabber.wait_open(cancelled)
            if info is None:
                return
            processor, detail = self.make_processor(source, info)
            self.post_message(SourceOpened(stream, info, source.hints, detail))
            rate = RateMeter()
            while not worker.is_cancelled:
                grabbed = grabber.next_frame(0.1)
                if grabbed is None:
                    if grabber.finished:
                        ended = grabber.error is None
                        break
                    continue
                t0 = time.perf_counter()
                processed = processor(grabbed.frame)
                if self.paused:
                    continue
                cols, rows = preview.cells
                picture = make_picture(processed.image, cols, rows, overlay=processed.overlay)
                took_ms = (time.perf_counter() - t0) * 1000.0
                self.post_message(
                    FrameProcessed(
                        stream, picture, processed.image, processed.overlay, processed.payload,
                        grabbed.frame.index, rate.tick(), took_ms, grabbed.received_s,
                    )
                )  # fmt: skip
            if grabber.error is not None:
                raise grabber.error
        except PoseDetectorError as e:
            self.post_message(SourceFailed(stream, for_the_app(e), type(e).__name__))
        except Exception as e:  # noqa: BLE001 - a bug, but the operator gets a message, not a dead screen
            log.exception("frame worker failed")
            self.post_message(SourceFailed(stream, f"unexpected error: {type(e).__name__}: {e}", "bug"))
        finally:
            frames = 0
            if grabber is not None:
                if not grabber.stop(5.0):
                    log.warning("source %s did not close within 5 s", camera.source)
                frames = grabber.delivered
            self.post_message(SourceClosed(stream, frames, ended))

    # ------------------------------------------------------------------ message handlers

    @on(SourceOpened)
    def _source_opened(self, message: SourceOpened) -> None:
        if message.stream != self.stream:
            return
        self.source_info = message.info
        self.preview.set_message(f"{message.info.description}: waiting for the first frame ...")
        self.stream_opened(message)

    @on(FrameProcessed)
    def _frame_processed(self, message: FrameProcessed) -> None:
        if message.stream != self.stream or self.paused:
            return
        self.last_frame = message
        self.display_fps.tick()
        self.preview.show(message.picture, message.image, message.overlay)
        self.frame_shown(message)

    @on(SourceFailed)
    def _source_failed(self, message: SourceFailed) -> None:
        if message.stream != self.stream:
            return
        self.streaming = False
        self.refresh_bindings()
        self.preview.clear(message.error)
        self.stream_failed(message)

    @on(SourceClosed)
    def _source_closed(self, message: SourceClosed) -> None:
        if message.stream != self.stream:
            return
        self.streaming = False
        self.refresh_bindings()
        self.stream_closed(message)


class CalibrationChoices:
    """What Detect and Follow offer when the camera has no calibration: the synthetic camera, a
    file picked in the terminal, or the Calibrate screen. Mixed into a :class:`LiveScreen`."""

    def use_synthetic_camera(self: LiveScreen) -> None:  # type: ignore[misc]
        cam = self.pd_app.settings.camera
        self.begin(CameraSettings("synthetic", cam.width or 640, cam.height or 480, cam.fps or 30.0))

    def go_calibrate(self: LiveScreen) -> None:  # type: ignore[misc]
        self.pd_app.open_screen("calibrate", replace=True)

    def pick_calibration_file(self: LiveScreen) -> None:  # type: ignore[misc]
        from posedetector.tui.widgets.path_picker import PathPicker

        self.app.push_screen(
            PathPicker(
                "Load a calibration file",
                "A ROS or OpenCV calibration file (YAML, XML, JSON), or the folder with the original "
                "system's calibration_matrix.npy and distortion_coefficients.npy.",
            ),
            self._calibration_picked,  # type: ignore[attr-defined]
        )

    def _calibration_picked(self: LiveScreen, path: Path | None) -> None:  # type: ignore[misc]
        from posedetector.io.calibration_files import load_calibration

        if path is None:
            return
        settings = self.pd_app.settings
        cam = settings.camera
        try:
            load_calibration(path, (cam.width or 640, cam.height or 480))
        except PoseDetectorError as e:
            self.hint(f"Not loaded: {e}", error=True)
            return
        if self.pd_app.update_settings(calibrations=settings.with_calibration(cam.source, path).calibrations):
            self.notify(f"Calibration for {settings.camera_name} saved: {path}")
        self.begin(cam)
