"""Detect pose (eye-to-hand): live picture with the markers drawn, a pose table, FPS/latency, recording."""

from __future__ import annotations

import time
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import ContentSwitcher, DataTable, Static

from posedetector.app.live import Processed
from posedetector.app.overlay import annotate
from posedetector.app.recording import RecordingSlot
from posedetector.app.resolve import camera_and_tags
from posedetector.app.status import calibration_status, is_synthetic
from posedetector.errors import PoseDetectorError
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings
from posedetector.markers.detector import Refinement
from posedetector.pipeline import FrameResult, PosePipeline
from posedetector.pose.filters import PoseFilter
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import CalibrationChoices, LiveScreen
from posedetector.tui.widgets.needs_calibration import NeedsCalibration
from posedetector.tui.widgets.pose_overlay import pose_overlay
from posedetector.tui.widgets.preview import Preview

COLUMNS = ("id", "x mm", "y mm", "z mm", "roll °", "pitch °", "yaw °", "err px", "± mm")
COLUMN_KEYS = ("id", "x", "y", "z", "roll", "pitch", "yaw", "err", "sigma")
GOAL_MM = 1.0
"""The product's accuracy goal: a position whose predicted σ is under it shows green."""
TABLE_PERIOD_S = 0.125
REFINE_LABELS = {"edges": "edge fit", "model": "model fit"}  # short: the side panel sizes to its text

HELP = """\
**See every marker's pose live.** The camera is fixed and looks at the markers (eye-to-hand).

- The picture shows each marker found: its outline, id and axes (x red, y green, z blue).
- The table has a row per marker: **x, y, z** in mm and **roll, pitch, yaw** in degrees, and the
  reprojection error in px (below 1 px is good). By default x, y, z is the *marker in the camera
  frame* (x right, y down, z forward); `c` switches to the *camera in the marker frame*, as the
  original system showed. The angles are always those of the JSON stream (camera in marker).
- `r` starts and stops **recording**: every frame's poses go to a JSON-lines file (the `detect --jsonl`
  format) and a CSV file, in the recordings folder; the paths are shown.
- **± mm** is the live accuracy estimate: the predicted standard deviation of the position (from
  the corner noise the edge fit measured and the calibration's uncertainty), green within the
  1 mm goal, yellow outside it.
- Poses are smoothed with a One Euro filter (less jitter when still, little lag when moving) and
  each marker is searched near where it was, the whole frame twice a second.
- `m` switches the corners between the **edge fit** (the default: fast) and the **model fit**
  (the whole decoded marker fitted to its pixels: half the scatter or less, most of all for small or
  far markers, for 1-2 ms more per marker on a desktop core). The panel on the right says which is on.
- `p` pauses the picture and the table (recording goes on).

It needs a calibrated camera. Without one it says so and offers the synthetic camera, a calibration
file you already have, or the Calibrate screen.
"""


class DetectProcessor:
    """Worker side: detect and solve each marker, record the result, and say what to draw over the preview."""

    def __init__(self, pipeline: PosePipeline, recording: RecordingSlot) -> None:
        self.pipeline = pipeline
        self.recording = recording

    def __call__(self, frame: Frame) -> Processed:
        result = self.pipeline.process(frame)
        self.recording.write(result)
        return Processed(frame.image, result, pose_overlay(result, self.pipeline.camera))


class DetectScreen(CalibrationChoices, LiveScreen):
    """Eye-to-hand pose detection."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("r", "record", "Record"),
        Binding("s", "save_frame", "Save image"),
        Binding("c", "toggle_frame", "Cam/marker"),
        Binding("m", "toggle_model", "Model fit"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.recording = RecordingSlot()
        self.camera: CameraSettings | None = None
        self.detail = ""
        self.camera_in_marker = False
        """Show x, y, z as the camera in the marker frame instead of the marker in the camera frame."""
        self.last_result: FrameResult | None = None
        self.processor: DetectProcessor | None = None
        self._table_ids: list[int] = []
        self._info_at = 0.0
        self._table_at = 0.0
        self._info_had_frame = False
        self._settings: Settings | None = None
        self.refine: Refinement = "edges"
        """Corner refinement for the next frames: the edge fit, or (m) the slower, more precise model fit."""

    def compose_body(self) -> ComposeResult:
        with ContentSwitcher(initial="live", id="detect-switcher"):
            with Vertical(id="live"):
                with Horizontal(id="detect-top"):
                    yield Preview("", id="preview")
                    yield Static("", id="detect-info", classes="side")
                yield DataTable(id="poses", cursor_type="none", zebra_stripes=True)
            yield NeedsCalibration(
                "", "Try detection now on the built-in, exactly calibrated camera.", id="needs-calibration"
            )

    def on_mount(self) -> None:
        self.sub_title = "Detect pose (eye-to-hand)"
        table = self.query_one("#poses", DataTable)
        for label, key in zip(COLUMNS, COLUMN_KEYS, strict=True):
            header = Text(label, justify="left" if key == "id" else "right")
            table.add_column(header, key=key, width=max(len(label), 7) if key != "id" else 4)
        self.preview.border_title = "Live picture"
        self._set_table_title()
        self.begin(self.pd_app.settings.camera)

    def on_unmount(self) -> None:
        self.recording.stop()

    # ------------------------------------------------------------------ starting, or refusing to

    def begin(self, camera: CameraSettings) -> None:
        """Start detecting on ``camera`` if it is calibrated, else explain what is needed."""
        settings = self.pd_app.settings
        status = calibration_status(settings) if camera == settings.camera else None
        if not is_synthetic(camera.source) and (status is None or not status.ready):
            self.refuse(camera, status.problem if status else None)
            return
        self.camera = camera
        self._settings = settings
        self.query_one("#detect-switcher", ContentSwitcher).current = "live"
        self.refresh_bindings()
        self.hint("Starting ... r records, c switches x/y/z between marker-in-camera and camera-in-marker.")
        self.start_stream(camera)

    def refuse(self, camera: CameraSettings, problem: str | None = None) -> None:
        self.stop_stream()
        self.camera = camera
        name = self.pd_app.settings.camera_name
        why = f"The saved calibration is {problem}." if problem else "This camera has no calibration yet."
        text = Text.assemble(
            ("Detect needs a calibrated camera.\n\n", "bold"),
            f"{why} Without its focal length and lens distortion the distances would be wrong, so "
            f"detection does not start for {name} ({camera.source}). What you can do:",
        )
        self.query_one("#detect-switcher", ContentSwitcher).current = "needs-calibration"
        self.refresh_bindings()
        self.query_one(NeedsCalibration).show(text)
        self.hint("Not started: no calibration for this camera. Choose one of the three (Tab, Enter).", True)

    # ------------------------------------------------------------------ worker side

    def make_processor(self, source: FrameSource, info: SourceInfo) -> tuple[DetectProcessor, str]:
        assert self._settings is not None and self.camera is not None
        model, tags, detail = camera_and_tags(self._settings, self.camera, source, info)
        pipeline = PosePipeline(model, tags, self.refine, pose_filter=PoseFilter(), tracking=True)
        self.processor = DetectProcessor(pipeline, self.recording)
        return self.processor, detail

    # ------------------------------------------------------------------ UI side

    def stream_opened(self, message: SourceOpened) -> None:
        self.detail = message.detail
        self.hint("Detecting. r records to a file, c switches the x/y/z frame, p pauses, Escape goes back.")
        self._update_info(force=True)

    def frame_shown(self, message: FrameProcessed) -> None:
        result: FrameResult = message.payload
        # The picture follows every frame; the numbers ~8 times a second (readable, and the table's
        # redraw is the UI thread's largest cost). A paused or toggled table is always current.
        now = time.monotonic()
        if self.last_result is None or now - self._table_at >= TABLE_PERIOD_S:
            self._table_at = now
            self.last_result = result
            self._update_table(result)
        self._update_info()

    def _finish_recording(self) -> None:
        if self.recording.active is not None:
            self.action_record()  # the source stopped: close the files and say where they are

    def stream_failed(self, message: SourceFailed) -> None:
        self._finish_recording()
        if (
            message.kind == "CalibrationFileError"
            and self.camera is not None
            and not is_synthetic(self.camera.source)
        ):
            self.refuse(self.camera, message.error)
            return
        self.hint(f"Stopped: {message.error}", error=True)

    def stream_closed(self, message: SourceClosed) -> None:
        self._finish_recording()
        if message.ended:
            self.hint(f"The source ended after {message.frames} frames. Escape goes back.")
            self._update_info(force=True, ended=message.frames)

    def _row(self, m) -> list[str | Text]:  # noqa: ANN001 - MarkerPose
        x, y, z = m.cam2marker_mm if self.camera_in_marker else m.tvec_mm
        roll, pitch, yaw = m.euler_deg
        err = m.reprojection_error_px
        if m.sigma_mm is None:
            sigma = Text("-", justify="right")
        else:
            s = float(np.linalg.norm(m.sigma_mm))
            sigma = Text(f"{s:.2f}", "green" if s < GOAL_MM else "yellow", justify="right")
        return [
            Text(str(m.marker_id), "bold"),
            *(Text(f"{v:.1f}", justify="right") for v in (x, y, z, roll, pitch, yaw)),
            Text(f"{err:.2f}", "green" if err < 1.0 else "yellow", justify="right"),
            sigma,
        ]

    def _update_table(self, result: FrameResult) -> None:
        table = self.query_one("#poses", DataTable)
        ids = [m.marker_id for m in result.markers]
        if ids != self._table_ids:
            table.clear()
            for m in result.markers:
                table.add_row(*self._row(m), key=str(m.marker_id))
            self._table_ids = ids
        else:
            for m in result.markers:
                for key, value in zip(COLUMN_KEYS[1:], self._row(m)[1:], strict=True):
                    table.update_cell(str(m.marker_id), key, value)
        table.border_subtitle = "" if ids else "no markers in view"

    def _set_table_title(self) -> None:
        table = self.query_one("#poses", DataTable)
        table.border_title = (
            "x y z: camera in marker frame (c switches)" if self.camera_in_marker
            else "x y z: marker in camera frame (c switches)"
        )  # fmt: skip

    def _update_info(self, force: bool = False, ended: int | None = None) -> None:
        now = time.monotonic()
        first = self.last_frame is not None and not self._info_had_frame
        if not (force or first) and now - self._info_at < 0.25:
            return
        self._info_at = now
        self._info_had_frame = self.last_frame is not None
        info = self.source_info
        text = Text()
        if info is not None:
            fps = f" @ {info.fps:g} fps" if info.fps else ""
            text.append(f"{info.description}\n", "bold")
            text.append(f"{info.width}x{info.height}{fps}\n")
        for part in self.detail.split(" · "):
            if part:
                text.append(f"{part}\n", "dim")
        frame = self.last_frame
        if ended is not None:
            text.append(f"\nended after {ended} frames\n", "yellow")
        elif frame is not None:
            result: FrameResult = frame.payload
            age_ms = (time.monotonic() - frame.received_s) * 1000.0
            text.append(f"\n{self.display_fps.rate():5.1f} fps shown\n")
            text.append(f"{result.latency_ms:5.1f} ms detect+pose\n")
            text.append(f"{age_ms:5.0f} ms frame to screen\n")
        text.append(f"\ncorners: {REFINE_LABELS[self.refine]}\n", "dim")
        rec = self.recording.active
        if rec is not None:
            text.append(f"\n● REC {rec.frames} frames\n", "bold red")
            text.append(f"{rec.jsonl_path.name}\n(.csv too)", "red")
        elif self.recording.error:
            text.append(f"\n{self.recording.error}", "red")
        else:
            text.append("\nr: record to a file", "dim")
        self.query_one("#detect-info", Static).update(text)

    # ------------------------------------------------------------------ actions

    def action_record(self) -> None:
        if self.recording.active is not None:
            summary = self.recording.stop()
            assert summary is not None
            self.notify(
                f"Recorded {summary.frames} frames ({summary.rows} marker rows) in {summary.seconds:.0f} s:\n"
                f"{summary.jsonl}\n{summary.csv}",
                title="Recording saved",
                timeout=10,
            )
            self.hint(f"Saved {summary.jsonl} and {summary.csv.name}. r records again.")
        else:
            if not self.streaming:
                self.hint("Nothing to record: detection is not running.", error=True)
                return
            try:
                rec = self.recording.start(self.pd_app.settings.recordings_dir)
            except PoseDetectorError as e:
                self.hint(f"Cannot record: {e}", error=True)
                return
            self.hint(f"Recording to {rec.jsonl_path} and .csv. r stops.")
        self._update_info(force=True)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action in ("record", "save_frame", "toggle_frame", "toggle_model"):
            return self.query_one("#detect-switcher", ContentSwitcher).current == "live"
        return super().check_action(action, parameters)

    def action_save_frame(self) -> None:
        """The frame on screen, full size, drawn by :func:`~posedetector.app.overlay.annotate`."""
        if self.last_result is None or self.processor is None:
            self.hint("No frame to save yet.", error=True)
            return
        folder = Path(self.pd_app.settings.recordings_dir).expanduser()
        path = (folder / time.strftime(f"frame-%Y%m%d-%H%M%S-{self.last_result.frame.index}.png")).resolve()
        image = annotate(self.last_result.frame.image, self.last_result, self.processor.pipeline.camera)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            ok = cv2.imwrite(str(path), image)
        except (OSError, cv2.error) as e:
            ok, path = False, f"{path} ({e})"
        if ok:
            self.hint(f"Saved the picture: {path}")
        else:
            self.hint(f"Could not save {path}", error=True)

    def action_toggle_model(self) -> None:
        self.refine = "edges" if self.refine == "model" else "model"
        if self.processor is not None:
            # Read by the worker once per frame: the next frame uses it.
            self.processor.pipeline.detector.refine = self.refine
        self.hint(
            "Model fit: the whole marker fitted to its pixels: half the scatter or less, "
            "1-2 ms more per marker."
            if self.refine == "model"
            else "Edge fit: the fast default."
        )
        self._update_info(force=True)

    def action_toggle_frame(self) -> None:
        self.camera_in_marker = not self.camera_in_marker
        self._set_table_title()
        self._table_ids = []  # rebuild the rows in the new frame
        if self.last_result is not None:
            self._update_table(self.last_result)
