"""Follow pose (eye-in-hand): keep a marker at an offset by turning a pan-tilt unit the camera rides on.

The form: the target offset X / Y / Z (mm, the original's inputs), the pan-tilt port (serial ports found by
``serial.tools.list_ports``, the simulated boards, or any URL pyserial opens) and protocol. Start runs the
:class:`~posedetector.app.follow_session.FollowSession` of ``posedetector follow`` in the screen's frame
grabber thread (so every serial exchange happens there, never in the UI). The live picture shows the marker
and, as a yellow cross, where it should be; beside it the servo angles read back from the board, the
controller's state (TRACK / HOLD / HOME / IDLE) and the bearing error.

Stopping: the Stop button, Space (the app's emergency stop, registered with ``add_stopper`` while
following), leaving the screen and quitting all stop following at once and home the servos at the home
rate, as ``posedetector follow --on-exit home`` (and its Ctrl+C) does; then the port and the camera are
closed. A fault (port gone, garbled replies) is shown as its one-line message with what was done for the
servos (relaxed where the link still works), never as a traceback.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import ClassVar

from rich.console import Group
from rich.table import Table
from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Grid, Horizontal, Vertical
from textual.message import Message
from textual.widgets import Button, ContentSwitcher, Input, Select, Static

from posedetector.app.follow_session import (
    OTHER_PORT,
    STATE_WORDS,
    FollowFrame,
    FollowSession,
    FollowSource,
    degrees,
    port_options,
    read_follow_form,
    screen_config,
    serial_ports,
)
from posedetector.app.follow_session import protocol_of as protocol_of
from posedetector.app.live import Processed
from posedetector.app.pose_setup import camera_and_tags
from posedetector.app.status import calibration_status, is_synthetic
from posedetector.errors import PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import PanTiltSettings
from posedetector.pantilt import PROTOCOLS
from posedetector.pantilt.controller import ControllerConfig, FollowState
from posedetector.pantilt.follow_loop import FollowStep
from posedetector.sources.base import FrameSource, SourceInfo
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import CalibrationChoices, LiveScreen
from posedetector.tui.widgets.pose_overlay import pose_overlay, target_cross
from posedetector.tui.widgets.preview import Preview

OTHER = OTHER_PORT
STATUS_PERIOD_S = 0.125
PROTOCOL_CHOICES = (("Pololu Maestro", "maestro"), ("line protocol", "line"))
STATE_STYLES = {
    FollowState.TRACK: "bold green",
    FollowState.HOLD: "bold yellow",
    FollowState.HOME: "bold cyan",
    FollowState.IDLE: "bold",
}
HELP = """\
**Follow a marker with a pan-tilt unit**: the camera rides on the unit (eye-in-hand) and is turned to keep
the marker where you want it in the picture.

- **Target X, Y** (mm): where the marker's centre should sit in the camera frame, right of (X) and below
  (Y) the optical axis. 0, 0 keeps it in the middle of the picture. **Z** (mm) is the distance you want: a
  pan-tilt cannot change it, so it is only reported as the distance error.
- **Port**: the board's serial port (a Pololu Maestro in *USB Dual Port* mode shows as two ports: use the
  first), a **simulated** unit to try it without hardware, or *Other* for any port or URL
  (`/dev/ttyUSB0`, `socket://host:port`, a pty from `python -m posedetector.pantilt.sim.pty`).
  `r` looks for ports again. **Protocol**: Maestro, or our line protocol (the firmware in `firmware/`).
- **Start** (`Enter`): the picture shows the marker (outline, axes, id) and, as a yellow cross, where it
  should be. Beside it: the controller's **state** (TRACK following, HOLD marker lost, HOME going home
  after a second without it, IDLE home and waiting), the servo **angles** read back from the board, and
  the **bearing error** (how far off the marker is, in degrees).
- **Stop** (`x`, or the button), the **emergency stop** (`Space`, from any screen, even while typing),
  leaving this screen and quitting all stop following at once and send the servos **home** slowly (20°/s),
  where they stay; then the port is closed and the camera released.
- A **fault** (port unplugged, a board that does not answer or answers garbage) stops following and is
  shown with what was done for the servos (relaxed, where the board can still hear us).

It needs a calibrated camera. Without one it says so and offers the synthetic camera (which rides a
simulated pan-tilt), a calibration file you already have, or the Calibrate screen.
"""


class PortsListed(Message, bubble=False):
    def __init__(self, ports: list[tuple[str, str]]) -> None:
        super().__init__()
        self.ports = ports


class FollowDisplay:
    """Worker side: the picture of the frame the controller used, with the marker and the target drawn."""

    def __init__(self, camera: CameraModel, target: ControllerConfig) -> None:
        self.camera = camera
        self.target = target

    def __call__(self, frame: FollowFrame) -> Processed:  # type: ignore[override]
        step = frame.step
        assert step is not None
        overlay = pose_overlay(step.result, self.camera)
        t = self.target
        followed = next((m for m in step.result.markers if m.marker_id == step.follow_id), None)
        depth = float(followed.tvec_mm[2]) if followed is not None else (t.target_z_mm or 0.0)
        overlay.lines.extend(target_cross(self.camera, t.target_x_mm, t.target_y_mm, depth))
        return Processed(frame.image, step, overlay)


class FollowScreen(CalibrationChoices, LiveScreen):
    """Eye-in-hand following with a pan-tilt unit."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("x", "stop_following", "Stop"),
        Binding("r", "rescan", "Ports"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.camera: CameraSettings | None = None
        self.session: FollowSession | None = None
        """The connection of the current (or last) run."""
        self.following = False
        self.last_step: FollowStep | None = None
        self.ports: list[tuple[str, str]] = []
        self.detail = ""
        self.frames_seen = 0
        self._remove_stopper: Callable[[], None] | None = None
        self._status_at = 0.0
        self._message: Text | None = None
        """Why following stopped (a stop, a fault), shown under the numbers."""
        self._rescanning = False
        self._faulted = False
        self._stop_label: Text | None = None

    # ------------------------------------------------------------------ layout

    def compose_body(self) -> ComposeResult:
        pt = self.pd_app.settings.pantilt
        x, y, z = pt.target_offset_mm
        with ContentSwitcher(initial="follow-live", id="follow-switcher"):
            with Horizontal(id="follow-live"):
                with Vertical(id="follow-side", classes="side"):
                    yield Static("Keep the marker at (mm)", classes="label")
                    with Horizontal(id="target"):
                        for axis, value in (("x", x), ("y", y), ("z", z)):
                            yield Static(f"{axis.upper()} ", classes="axis")
                            yield Input(f"{value:g}", type="number", id=f"target-{axis}", compact=True)
                    yield Static("Pan-tilt", classes="label")
                    with Grid(id="pantilt-form"):
                        yield Static("Port", classes="label")
                        yield Select(self._port_options(), value=self._initial_port(), allow_blank=False,
                                     id="port", compact=True)  # fmt: skip
                        yield Static("", classes="label", id="port-other-label")
                        yield Input(
                            pt.port if self._initial_port() == OTHER else "",
                            placeholder="/dev/ttyUSB0, socket://...",
                            id="port-other",
                            compact=True,
                        )
                        yield Static("Protocol", classes="label")
                        protocol = pt.protocol if pt.protocol in PROTOCOLS else "maestro"
                        yield Select(
                            PROTOCOL_CHOICES, value=protocol, allow_blank=False, id="protocol", compact=True
                        )
                    yield Button("Start following (Enter)", variant="primary", id="start-stop", compact=True)
                    yield Static("", id="follow-status")
                yield Preview("", id="preview")
            with Vertical(id="follow-needs-calibration"):
                yield Static("", id="follow-needs-text")
                with Grid(id="follow-needs-options"):
                    yield Button(
                        "Use the synthetic camera", id="follow-synthetic", variant="primary", compact=True
                    )
                    yield Static("It rides a simulated pan-tilt: try following now, without hardware.")
                    yield Button("Load a calibration file", id="follow-load-calibration", compact=True)
                    yield Static(
                        "One you already have: ROS or OpenCV YAML/XML/JSON, or the original's folder with "
                        "calibration_matrix.npy and distortion_coefficients.npy."
                    )
                    yield Button("Calibrate this camera", id="follow-go-calibrate", compact=True)
                    yield Static("Go to the Calibrate screen (menu item 2).")

    def on_mount(self) -> None:
        self.sub_title = "Follow pose (eye-in-hand)"
        self.preview.border_title = "Camera on the pan-tilt"
        self.preview.set_message("Not following yet. Set the target and the pan-tilt, then Start (Enter).")
        self._port_changed()
        self._list_ports()
        self.begin(self.pd_app.settings.camera)

    # ------------------------------------------------------------------ calibration, or not

    def begin(self, camera: CameraSettings) -> None:
        """Show the form for ``camera`` if it is calibrated, else say what is needed."""
        settings = self.pd_app.settings
        status = calibration_status(settings) if camera == settings.camera else None
        self.camera = camera
        if not is_synthetic(camera.source) and (status is None or not status.ready):
            self.refuse(camera, status.problem if status else None)
            return
        self.query_one("#follow-switcher", ContentSwitcher).current = "follow-live"
        self._show_status()
        self.query_one("#start-stop", Button).focus()
        sim = self._chosen_port().startswith("sim://")
        which = "the synthetic camera" if is_synthetic(camera.source) else settings.camera_name
        board = "a simulated pan-tilt" if sim else "the pan-tilt"
        self.hint(f"Enter starts following with {which} on {board}. Tab: the target and the port.")
        self.refresh_bindings()

    def refuse(self, camera: CameraSettings, problem: str | None = None) -> None:
        name = self.pd_app.settings.camera_name
        why = f"The saved calibration is {problem}." if problem else "This camera has no calibration yet."
        self.query_one("#follow-needs-text", Static).update(
            Text.assemble(
                ("Follow needs a calibrated camera.\n\n", "bold"),
                f"{why} Without its focal length and lens distortion the marker's position would be wrong, "
                f"so following does not start for {name} ({camera.source}). What you can do:",
            )
        )
        self.query_one("#follow-switcher", ContentSwitcher).current = "follow-needs-calibration"
        self.query_one("#follow-synthetic", Button).focus()
        self.hint("Not started: no calibration for this camera. Choose one of the three (Tab, Enter).", True)
        self.refresh_bindings()

    @on(Button.Pressed, "#follow-synthetic")
    def _use_synthetic(self) -> None:
        self.use_synthetic_camera()

    @on(Button.Pressed, "#follow-go-calibrate")
    def _go_calibrate(self) -> None:
        self.go_calibrate()

    @on(Button.Pressed, "#follow-load-calibration")
    def _load_calibration(self) -> None:
        self.pick_calibration_file()

    # ------------------------------------------------------------------ ports

    def _port_options(self) -> list[tuple[str, str]]:
        return port_options(self.ports, self.pd_app.settings.pantilt.port)

    def _initial_port(self) -> str:
        saved = self.pd_app.settings.pantilt.port
        return saved if saved in [v for _, v in self._port_options()] else OTHER

    @work(thread=True, exclusive=True, group="ports", exit_on_error=False, description="Listing serial ports")
    def _list_ports(self) -> None:
        try:
            ports = serial_ports()
        except Exception:  # noqa: BLE001 - listing must never break the screen: the simulators stay
            ports = []
        self.post_message(PortsListed(ports))

    def on_ports_listed(self, message: PortsListed) -> None:
        self.ports = message.ports
        select = self.query_one("#port", Select)
        current = select.value
        select.set_options(self._port_options())
        values = [v for _, v in self._port_options()]
        select.value = current if current in values else self._initial_port()
        self._port_changed()
        if self._rescanning:
            self._rescanning = False
            n = len(self.ports)
            found = f"{n} serial port{'s' if n != 1 else ''} found" if n else "No serial port found"
            self.notify(f"{found}: they are listed under Port, with the simulated boards.", timeout=6)

    def action_rescan(self) -> None:
        if not self.following:
            self._rescanning = True
            self._list_ports()

    def _chosen_port(self) -> str:
        value = self.query_one("#port", Select).value
        if value == OTHER:
            return self.query_one("#port-other", Input).value.strip()
        return str(value)

    @on(Select.Changed, "#port")
    def _port_chosen(self) -> None:
        self._port_changed()
        if self.query_one("#port", Select).value == OTHER and self.is_mounted:
            self.query_one("#port-other", Input).focus()

    @on(Input.Changed, "#port-other")
    def _port_changed(self) -> None:
        other = self.query_one("#port", Select).value == OTHER
        self.query_one("#port-other").display = other
        self.query_one("#port-other-label").display = other
        implied = protocol_of(self._chosen_port())
        protocol = self.query_one("#protocol", Select)
        if implied in PROTOCOLS:
            protocol.value = implied
        protocol.disabled = implied is not None or self.following

    # ------------------------------------------------------------------ the form

    def read_form(self) -> tuple[PanTiltSettings, str]:
        """The form as pan-tilt settings and its protocol; raises :class:`PoseDetectorError` if invalid."""
        x, y, z = (self.query_one(f"#target-{axis}", Input).value for axis in "xyz")
        protocol = str(self.query_one("#protocol", Select).value)
        return read_follow_form((x, y, z), self._chosen_port(), protocol, self.pd_app.settings.pantilt)

    def _set_form_enabled(self, enabled: bool) -> None:
        for wid in ("#target-x", "#target-y", "#target-z", "#port", "#port-other"):
            self.query_one(wid).disabled = not enabled
        self._port_changed()
        button = self.query_one("#start-stop", Button)
        button.label = "Start following (Enter)" if enabled else "Stop following (Enter)"
        button.variant = "primary" if enabled else "error"

    # ------------------------------------------------------------------ start and stop

    @on(Input.Submitted, "#follow-side Input")
    @on(Button.Pressed, "#start-stop")
    def _start_or_stop(self) -> None:
        if self.following:
            self.action_stop_following()
        else:
            self.action_start()

    def action_start(self) -> None:
        if self.following or self.camera is None:
            return
        try:
            pantilt, protocol = self.read_form()
        except PoseDetectorError as e:
            self.hint(f"Not started: {e}", error=True)
            return
        if pantilt != self.pd_app.settings.pantilt:
            self.pd_app.update_settings(pantilt=pantilt)
        settings, camera = self.pd_app.settings, self.camera
        try:
            session = FollowSession(
                screen_config(pantilt, protocol, camera),
                self.pd_app.make_source,
                lambda source, info: camera_and_tags(settings, camera, source, info),
            )
        except (PoseDetectorError, ValueError) as e:
            self.hint(f"Not started: {e}", error=True)
            return
        self.session = session
        self.last_step = None
        self.frames_seen = 0
        self._message = None
        self._stop_label = None
        self._faulted = False
        # Registered before connecting: Space stops the servos from the first command on.
        self._remove_stopper = self.pd_app.add_stopper("pan-tilt", self._emergency_stop)
        self.following = True
        self._set_form_enabled(False)
        self.query_one("#start-stop", Button).focus()
        self.hint(f"Connecting to {pantilt.port} ... Space is the emergency stop.")
        self._show_status()
        self.start_stream(self.camera)
        self.refresh_bindings()

    def stop(self, why: str) -> str | None:
        """Stop following and home the servos (UI thread); returns what was done for them."""
        session = self.session
        if session is None or (session.stopped is not None and not self.following):
            return None
        done = session.stop("home")
        self._stop_label = Text(f"{why}: ", "bold")
        self._finished(self._stop_label + Text(done))
        return done

    def action_stop_following(self) -> None:
        if self.following:
            done = self.stop("Stopped")
            self.hint(f"Stopped; {done}. Enter starts again, Escape goes back.")

    def _emergency_stop(self) -> None:
        """Space (from any screen) and quitting: stop following now; servos home (as follow's Ctrl+C)."""
        session = self.session
        if session is None:
            return
        done = session.stop("home")
        if self.is_mounted:
            self.call_later(self._after_emergency_stop, done)

    def _after_emergency_stop(self, done: str) -> None:
        if self.following:
            self._stop_label = Text("EMERGENCY STOP: ", "bold red")
            self._finished(self._stop_label + Text(done))
            self.hint(f"Emergency stop: following stopped, {done}. Enter starts again.", error=True)

    def _finished(self, message: Text | None) -> None:
        """Not following any more: the form comes back, Space is no longer the stop."""
        self.following = False
        if message is not None:
            self._message = message
        if self._remove_stopper is not None:
            self._remove_stopper()
            self._remove_stopper = None
        self._set_form_enabled(True)
        self.preview.border_subtitle = "stopped" if self.last_step is not None else ""
        self._show_status(force=True)
        self.refresh_bindings()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        live = self.query_one("#follow-switcher", ContentSwitcher).current == "follow-live"
        if action == "stop_following":
            return live and self.following
        if action == "rescan":
            return live and not self.following
        return super().check_action(action, parameters)

    # ------------------------------------------------------------------ the stream

    def build_source(self, camera: CameraSettings) -> FrameSource:
        session = self.session
        assert session is not None
        return FollowSource(session)

    def make_processor(self, source: FrameSource, info: SourceInfo) -> tuple[FollowDisplay, str]:
        session = source.session  # type: ignore[attr-defined]
        assert isinstance(source, FollowSource) and session.camera_model is not None
        return FollowDisplay(session.camera_model, session.config.controller), session.detail

    def stream_opened(self, message: SourceOpened) -> None:
        self.detail = message.detail
        if self.following and self.session is not None:
            self.hint(
                f"Following on {self.session.config.port}. x or Enter stops (servos go home); "
                "Space is the emergency stop."
            )
        self._show_status(force=True)

    def frame_shown(self, message: FrameProcessed) -> None:
        if not self.following:
            return  # a last frame still on its way after a stop
        step: FollowStep = message.payload
        self.last_step = step
        self.frames_seen += 1
        state = step.output.state.value.upper()
        self.preview.border_subtitle = f"{state} · yellow cross: where the marker should be"
        self._show_status()

    def stream_failed(self, message: SourceFailed) -> None:
        if (
            message.kind == "CalibrationFileError"
            and self.camera is not None
            and not is_synthetic(self.camera.source)
        ):
            self._finished(None)
            self.refuse(self.camera, message.error)
            return
        self._faulted = True
        self._finished(Text.assemble(("Stopped by a fault: ", "bold red"), message.error))
        self.hint(
            "Stopped by a fault (its message is in the picture). Fix it, then Enter starts again.", True
        )

    def stream_closed(self, message: SourceClosed) -> None:
        session = self.session
        if not self.following and self._stop_label is not None and session is not None and session.stopped:
            # A stop that had to wait for the board ("stopping ...") was completed by the loop's thread.
            self._message = self._stop_label + Text(session.stopped)
            self._show_status(force=True)
        if self.following:
            # The loop ended by itself (a stop from elsewhere, or the camera ran out of frames).
            session = self.session
            done = session.stopped if session is not None and session.stopped else "servos homing"
            self._finished(Text.assemble(("Stopped: ", "bold"), done))
            self.hint(f"Stopped after {message.frames} frames; {done}. Enter starts again.")

    # ------------------------------------------------------------------ the panel

    def _step_table(self, step: FollowStep) -> Table:
        out = step.output
        grid = Table.grid(padding=(0, 1))
        grid.add_column(style="bold", no_wrap=True, min_width=5)
        grid.add_column()
        if self.following:
            state = Text(out.state.value.upper(), STATE_STYLES[out.state])
            state.append(" " + STATE_WORDS[out.state].format(id=step.follow_id), "")
        else:
            state = Text.assemble(("STOPPED", "bold red"), (" (the last readings)", "dim"))
        grid.add_row("State", state)
        pan, tilt = step.pantilt_deg
        grid.add_row("Pan", degrees(pan))
        grid.add_row("Tilt", degrees(tilt))
        err = out.bearing_error_deg
        if err is None:
            grid.add_row("Error", Text("no marker", "dim"))
        else:
            total = math.hypot(*err)
            grid.add_row(
                "Error",
                Text(f"{total:.2f}° ({err[0]:+.2f}°, {err[1]:+.2f}°)", "green" if total < 1.0 else "yellow"),
            )
        d = out.distance_error_mm
        if d is not None:
            grid.add_row("Dist.", f"{d:+.1f} mm from Z")
        if self.following:
            grid.add_row("Speed", f"{self.display_fps.rate():.0f} fps shown, detect {step.detect_ms:.0f} ms")
        return grid

    def _show_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._status_at < STATUS_PERIOD_S:
            return
        self._status_at = now
        parts: list[Text | Table] = []
        step = self.last_step
        if self.following and step is None:
            parts.append(Text("Connecting ...", "bold"))
        if step is not None and not self._faulted:  # a fault's message needs the room
            parts.append(self._step_table(step))
        if self._message is not None:
            parts.append(self._message)
        self.query_one("#follow-status", Static).update(Group(*parts))

    # ------------------------------------------------------------------ leaving

    def action_back(self) -> None:
        if self.following:
            self.stop("Stopped (left the screen)")
        super().action_back()

    def on_unmount(self) -> None:
        session = self.session
        if session is not None:
            session.stop("home")  # idempotent: already stopped by Escape, Space or quitting
        if self._remove_stopper is not None:
            self._remove_stopper()
            self._remove_stopper = None
