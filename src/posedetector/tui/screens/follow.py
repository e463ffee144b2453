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

from collections.abc import Callable
from typing import ClassVar

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, ContentSwitcher, Input, Static

from posedetector.app.follow_session import (
    FollowSession,
    FollowSource,
    read_follow_form,
    screen_config,
)
from posedetector.app.resolve import camera_and_tags
from posedetector.app.status import calibration_status, is_synthetic
from posedetector.errors import PoseDetectorError
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import PanTiltSettings
from posedetector.pantilt.follow_loop import FollowStep
from posedetector.sources.base import FrameSource, SourceInfo
from posedetector.tui.messages import FrameProcessed, SourceClosed, SourceFailed, SourceOpened
from posedetector.tui.screens.base import CalibrationChoices, LiveScreen
from posedetector.tui.widgets.follow_status import FollowStatus
from posedetector.tui.widgets.needs_calibration import NeedsCalibration
from posedetector.tui.widgets.pantilt_port import PanTiltPortForm
from posedetector.tui.widgets.pose_overlay import FollowDisplay
from posedetector.tui.widgets.preview import Preview

"""The port choice "Other port or URL ..."."""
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
        self.detail = ""
        self.frames_seen = 0
        self._remove_stopper: Callable[[], None] | None = None
        self._message: Text | None = None
        """Why following stopped (a stop, a fault), shown under the numbers."""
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
                    yield PanTiltPortForm(pt.port, pt.protocol, id="pantilt-form")
                    yield Button("Start following (Enter)", variant="primary", id="start-stop", compact=True)
                    yield FollowStatus(id="follow-status")
                yield Preview("", id="preview")
            yield NeedsCalibration(
                "follow-",
                "It rides a simulated pan-tilt: try following now, without hardware.",
                id="follow-needs-calibration",
            )

    def on_mount(self) -> None:
        self.sub_title = "Follow pose (eye-in-hand)"
        self.preview.border_title = "Camera on the pan-tilt"
        self.preview.set_message("Not following yet. Set the target and the pan-tilt, then Start (Enter).")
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
        sim = self.port_form.chosen_port.startswith("sim://")
        which = "the synthetic camera" if is_synthetic(camera.source) else settings.camera_name
        board = "a simulated pan-tilt" if sim else "the pan-tilt"
        self.hint(f"Enter starts following with {which} on {board}. Tab: the target and the port.")
        self.refresh_bindings()

    def refuse(self, camera: CameraSettings, problem: str | None = None) -> None:
        name = self.pd_app.settings.camera_name
        why = f"The saved calibration is {problem}." if problem else "This camera has no calibration yet."
        self.query_one("#follow-switcher", ContentSwitcher).current = "follow-needs-calibration"
        self.query_one(NeedsCalibration).show(
            Text.assemble(
                ("Follow needs a calibrated camera.\n\n", "bold"),
                f"{why} Without its focal length and lens distortion the marker's position would be wrong, "
                f"so following does not start for {name} ({camera.source}). What you can do:",
            )
        )
        self.hint("Not started: no calibration for this camera. Choose one of the three (Tab, Enter).", True)
        self.refresh_bindings()

    @property
    def port_form(self) -> PanTiltPortForm:
        return self.query_one(PanTiltPortForm)

    def action_rescan(self) -> None:
        if not self.following:
            self.port_form.rescan()

    # ------------------------------------------------------------------ the form

    def read_form(self) -> tuple[PanTiltSettings, str]:
        """The form as pan-tilt settings and its protocol; raises :class:`PoseDetectorError` if invalid."""
        x, y, z = (self.query_one(f"#target-{axis}", Input).value for axis in "xyz")
        form = self.port_form
        return read_follow_form(
            (x, y, z), form.chosen_port, form.chosen_protocol, self.pd_app.settings.pantilt
        )

    def _set_form_enabled(self, enabled: bool) -> None:
        for wid in ("#target-x", "#target-y", "#target-z", "#port", "#port-other"):
            self.query_one(wid).disabled = not enabled
        self.port_form.locked = not enabled
        self.port_form.port_changed()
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
            self.port_form.saved_port = pantilt.port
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

    def _show_status(self, force: bool = False) -> None:
        self.query_one(FollowStatus).show(
            self.last_step,
            following=self.following,
            message=self._message,
            faulted=self._faulted,
            fps=self.display_fps.rate(),
            force=force,
        )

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
