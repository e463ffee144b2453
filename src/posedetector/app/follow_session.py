"""The follow session (eye-in-hand) of ``posedetector follow`` and of the TUI's Follow screen (no Textual).

:class:`FollowSession` is one run: the driver from :func:`~posedetector.pantilt.make_driver`, the camera
(the synthetic camera riding the pan-tilt, :class:`~posedetector.pantilt.sim.scene.PanTiltCameraSource`,
which shares simulated time with a simulated board; or a real one from the caller's factory), the pose
pipeline and :class:`~posedetector.pantilt.follow_loop.FollowLoop`. :meth:`~FollowSession.open` connects
to the board and opens the camera, :meth:`~FollowSession.steps` runs the loop (one
:class:`~posedetector.pantilt.follow_loop.FollowStep` per frame; ``to_json()`` is its JSON line),
:meth:`~FollowSession.stop` leaves the servos safe and :meth:`~FollowSession.close` closes the port and
the camera. :class:`FollowSource` is the same run as a frame source (the TUI's frame grabber).

The guarded stop. The loop reaches the servos only through :class:`GuardedPanTilt`: one exchange with the
board at a time (the session's lock), and once a stop was asked for, no motion command passes it. The stop
itself (the exit action: home at the home rate, relax or hold) is sent under the lock: at once when no
exchange is under way, else by the thread of that exchange as soon as it ends (within ``STOP_WAIT_S`` for
:meth:`~FollowSession.stop`, else by that thread). :func:`signals_stop` makes Ctrl+C, SIGTERM and SIGHUP
such a request.

The numbers. Every number of a run that reaches the controller or the board (gains, rates, latencies,
the target, the baud rate, the marker to follow, the frame rate, the markers' sides) is checked against
:data:`FOLLOW_SETTINGS`, the one table of their allowed ranges, before anything is opened:
:class:`FollowConfig` refuses to be built otherwise (so the CLI and the Follow screen get the same
checks) and :func:`controller_config` applies the same table before the controller's own checks.
One check needs the camera: :meth:`FollowSession.open` checks the marker to follow against the
dictionary the camera's scene uses, after the board was opened and asked where it points, before
any motion command.
"""

from __future__ import annotations

import math
import operator
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TextIO

from posedetector.errors import InputError, PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.settings import MARKER_MM_RANGE, CameraSettings, TagSettings
from posedetector.io.settings_file import PanTiltSettings
from posedetector.markers import dictionaries
from posedetector.markers.detector import Refinement
from posedetector.pantilt import PROTOCOLS, make_driver
from posedetector.pantilt.axes import AxisCalibration, default_pan, default_tilt
from posedetector.pantilt.base import PanTilt
from posedetector.pantilt.controller import ControllerConfig, FollowController, FollowState
from posedetector.pantilt.errors import PanTiltError
from posedetector.pantilt.follow_loop import ExitAction, FollowLoop, FollowStep, safe_stop
from posedetector.pantilt.sim.device import SimClock
from posedetector.pantilt.sim.scene import PanTiltCameraSource, PanTiltScene, follow_camera
from posedetector.pipeline import PosePipeline
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.sources.spec import SourceSpec, is_synthetic

STOP_WAIT_S = 1.0
"""How long :meth:`FollowSession.stop` waits for an exchange with the board before leaving the stop to it."""

SIMULATED_PORTS = (
    ("sim://maestro", "simulated pan-tilt (sim://maestro)"),
    ("sim://line", "simulated line board (sim://line)"),
)

PoseSetup = Callable[[FrameSource, SourceInfo], tuple[CameraModel, TagSettings, str]]
"""(open camera, its mode) -> its camera model, the markers to find, and a line saying which."""


def protocol_of(url: str) -> str | None:
    """The protocol a ``sim://`` URL implies (``sim://line?mute=1`` -> line), else None."""
    if url.startswith("sim://"):
        kind = url[len("sim://") :].split("?", 1)[0]
        return kind or None
    return None


@dataclass(frozen=True)
class Setting:
    """A number a follow run takes from its caller, the range it must be in, and how to name it.

    ``path`` is where it sits in a :class:`FollowConfig` (``controller.home_rate_dps``); ``flag`` the
    command line's flag for it. ``lo``/``hi`` bound the value as the flag gives it, in ``unit``: the
    config's value times ``scale`` (``--servo-lag-ms`` is ms, ``servo_lag_s`` s); ``hi`` may be inf.
    ``lo_open``: ``lo`` itself is refused. ``whole``: an integer.
    """

    path: str
    label: str
    flag: str
    lo: float
    hi: float
    unit: str = ""
    scale: float = 1.0
    lo_open: bool = False
    whole: bool = False

    @property
    def name(self) -> str:
        """How a message names it for the CLI and the app alike: ``home rate (--home-rate)``."""
        return f"{self.label} ({self.flag})"

    @property
    def allowed(self) -> str:
        """The allowed range in words: ``in 1..1000 deg/s``, ``in (0, 1]``, ``a whole number >= 0``."""
        unit = f" {self.unit}" if self.unit else ""
        kind = "a whole number " if self.whole else ""
        lo, hi = f"{self.lo:.15g}", f"{self.hi:.15g}"
        if math.isinf(self.hi):
            return f"{kind}{'>' if self.lo_open else '>='} {lo}{unit}"
        if self.lo_open:
            return f"{kind}in ({lo}, {hi}]{unit}"
        return f"{kind}in {lo}..{hi}{unit}"

    def check(self, value: float | None, name: str | None = None) -> None:
        """Refuse ``value`` (the config's, in its units; None: not given) unless finite and in range.

        Raises :class:`~posedetector.errors.InputError` naming it (``name``, default :attr:`name`),
        the range and the value as the flag gives it.
        """
        if value is None:
            return
        if self.whole:
            ok = isinstance(value, int) and not isinstance(value, bool)
            shown = f"{value}"
            if ok:
                ok = self.lo <= value <= self.hi and (value > self.lo or not self.lo_open)
        else:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            shown = f"{value!r}"
            if ok:
                v = float(value) * self.scale
                shown = f"{v:.15g}"
                ok = math.isfinite(v) and self.lo <= v <= self.hi and (v > self.lo or not self.lo_open)
        if not ok:
            raise InputError(f"{name or self.name} must be {self.allowed}, got {shown}")


FOLLOW_SETTINGS: dict[str, Setting] = {
    s.path: s
    for s in (
        # The controller: (0, 1] is what "a fraction of the error per frame" means; rates from 1 deg/s
        # (far slower rounds to the line board's 0: no limit at all) to well above any hobby servo.
        Setting("controller.gain", "gain", "--gain", 0.0, 1.0, lo_open=True),
        Setting("controller.rate_dps", "rate limit", "--rate", 1.0, 1000.0, "deg/s"),
        Setting("controller.accel_dps2", "acceleration limit", "--accel", 1.0, 5000.0, "deg/s²"),
        Setting("controller.home_rate_dps", "home rate", "--home-rate", 1.0, 1000.0, "deg/s"),
        Setting("controller.servo_lag_s", "servo lag", "--servo-lag-ms", 0.0, 2000.0, "ms", scale=1000.0),
        Setting("controller.target_x_mm", "target X", "--target-x", -10_000.0, 10_000.0, "mm"),
        Setting("controller.target_y_mm", "target Y", "--target-y", -10_000.0, 10_000.0, "mm"),
        Setting("controller.target_z_mm", "target Z", "--target-z", 0.0, 10_000.0, "mm", lo_open=True),
        # The run.
        Setting("baud", "baud rate", "--baud", 300, 4_000_000, whole=True),
        Setting("follow_id", "follow id", "--follow-id", 0, math.inf, whole=True),
        Setting("banner_timeout_s", "banner timeout", "--banner-timeout", 0.0, 60.0, "s", lo_open=True),
        Setting(
            "sim_latency_frames", "simulated latency", "--sim-latency-frames", 0, 30, "frames", whole=True
        ),
        Setting(
            "capture_latency_s", "capture latency", "--capture-latency-ms", 0.0, 2000.0, "ms", scale=1000.0
        ),
        Setting("camera.fps", "frame rate", "--fps", 1.0, 1000.0, "frames/s"),
        # The markers' sides scale every position the controller is given.
        Setting("marker_mm", "marker side", "--marker-mm", *MARKER_MM_RANGE, "mm"),
    )
}
"""The allowed range of every number of a follow run, by its place in :class:`FollowConfig` (the
markers' sides, ``marker_mm``, are the pose setup's)."""


def check_settings(values: dict[str, float | None]) -> None:
    """Check each value (by its :data:`FOLLOW_SETTINGS` path) against its range; raises InputError."""
    for path, value in values.items():
        FOLLOW_SETTINGS[path].check(value)


def controller_config(**fields: Any) -> ControllerConfig:
    """``ControllerConfig(**fields)``, its fields checked against :data:`FOLLOW_SETTINGS` first.

    So a bad number is named as the caller knows it; raises InputError (then the controller's own
    :class:`~posedetector.pantilt.errors.PanTiltConfigError` for the fields the table does not cover).
    """
    check_settings({f"controller.{k}": v for k, v in fields.items() if f"controller.{k}" in FOLLOW_SETTINGS})
    return ControllerConfig(**fields)


def check_markers(tags: TagSettings, follow_id: int | None) -> None:
    """The followed id against the dictionary (the markers' sides are :class:`TagSettings`' own check).

    Raises :class:`~posedetector.errors.InputError`.
    """
    if follow_id is not None:
        d = dictionaries.info(tags.dictionary)
        if not 0 <= follow_id < d.num_ids:
            setting = FOLLOW_SETTINGS["follow_id"]
            raise InputError(f"{setting.name} {follow_id} is not in {d.name}: valid ids are {d.id_range}")


class Halted(Exception):
    """The session was stopped: the loop must not command the servos any more."""


class GuardedPanTilt:
    """The driver behind the session's lock, refusing motion once a stop was asked for (what the loop drives).

    Reads (``position``) and everything else pass through, one caller at a time. After each call the
    stop asked for meanwhile, if any, is sent before the lock is let go. Raises :class:`Halted` instead of
    a motion command.
    """

    MOTION = frozenset({"move", "home", "set_motion_limits", "device_home"})

    def __init__(self, driver: PanTilt, session: FollowSession) -> None:
        self._driver = driver
        self._session = session

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._driver, name)
        if not callable(attr):
            return attr
        session = self._session

        def call(*args: Any, **kwargs: Any) -> Any:
            with session.lock:
                if session.halted and name in self.MOTION:
                    session._run_pending_stop()
                    raise Halted
                session._exchanges += 1
                try:
                    return attr(*args, **kwargs)
                finally:
                    session._exchanges -= 1
                    session._run_pending_stop()

        return call


@dataclass(frozen=True)
class FollowConfig:
    """One follow run: the board, the camera, the controller and what the servos do when it ends."""

    port: str
    """Serial port, ``socket://HOST:PORT``, or a simulated board (``sim://maestro``, ``sim://line``)."""
    protocol: str
    camera: CameraSettings
    """The camera to open (its mode also sizes the synthetic camera)."""
    synthetic_seed: int | None = None
    """Not None: the synthetic camera riding the pan-tilt, its scene seeded so; None: ``camera``."""
    baud: int | None = None
    pan: AxisCalibration = field(default_factory=default_pan)
    tilt: AxisCalibration = field(default_factory=default_tilt)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    refine: Refinement = "subpix"
    follow_id: int | None = None
    """The marker to follow; None: the first one seen."""
    banner_timeout_s: float = 3.5
    """Line protocol: how long to wait for the board's banner after opening (s)."""
    sim_latency_frames: int = 2
    """Frames of pipeline delay simulated for the synthetic camera (it detects faster than a real one)."""
    capture_latency_s: float = 0.030
    """A real camera's exposure to frame arrival (s)."""
    relax_when_idle: bool = False
    realtime: bool | None = None
    """The synthetic camera on the wall clock; None: exactly when the board is not simulated."""
    pace_simulated: bool = False
    """Simulated time still shown at the frame rate (to be watched)."""
    exit_action: ExitAction = "home"

    def __post_init__(self) -> None:
        """Raises :class:`~posedetector.errors.InputError` for a number outside :data:`FOLLOW_SETTINGS`."""
        get = {path: operator.attrgetter(path) for path in FOLLOW_SETTINGS if path != "marker_mm"}
        check_settings({path: getter(self) for path, getter in get.items()})


class FollowSession:
    """One follow run and how it was stopped (see the module docstring).

    ``camera_source`` builds a real camera (not the synthetic one) from its settings; ``pose_setup`` gives
    the camera model and markers for the open camera. Building the session builds the driver (raises
    :class:`~posedetector.pantilt.errors.PanTiltConfigError`); nothing is opened before :meth:`open`.
    """

    def __init__(
        self,
        config: FollowConfig,
        camera_source: Callable[[CameraSettings], FrameSource],
        pose_setup: PoseSetup,
    ) -> None:
        self.config = config
        self._camera_source = camera_source
        self._pose_setup = pose_setup
        extra: dict[str, float] = {}
        if config.protocol == "line":
            # Listen first (an AVR board resets when the port opens), then ask once with HELLO.
            extra = {
                "banner_wait_s": 0.7 * config.banner_timeout_s,
                "hello_wait_s": 0.3 * config.banner_timeout_s,
            }
        self.driver = make_driver(
            config.protocol, config.port, config.pan, config.tilt, baudrate=config.baud, **extra
        )
        self.guarded = GuardedPanTilt(self.driver, self)
        self.lock = threading.RLock()
        self.halted = False
        """A stop was asked for (or a fault ended the run): no motion command passes any more."""
        self.started = False
        """The loop began commanding the servos."""
        self.stopped: str | None = None
        """What was done for the servos once stopped ("servos homing", ...); None while following."""
        self.fault: str | None = None
        self.device: Any = None
        """The simulated board behind a ``sim://`` port (kept after the port closes, for tests)."""
        self.source: FrameSource | None = None
        self.info: SourceInfo | None = None
        self.camera_model: CameraModel | None = None
        self.detail = ""
        """Which calibration and markers (from ``pose_setup``)."""
        self.loop: FollowLoop | None = None
        self._pending: ExitAction | None = None
        self._exchanges = 0
        self._pace_fps: float | None = None

    @property
    def moved(self) -> bool:
        """Motion was commanded: stopping must then leave the servos safe."""
        return self.driver.commanded_deg is not None

    @property
    def exchanging(self) -> bool:
        """An exchange with the board (a command, a read, the stop) is under way."""
        return self._exchanges > 0

    # -- the run ---------------------------------------------------------------------------------
    def open(self) -> SourceInfo:
        """Connect to the board, open the camera, build the pipeline and the loop; returns the camera's mode.

        Raises :class:`Halted` if already stopped, :class:`PanTiltError` for the board, the camera's and
        the calibration's errors; on any error the session is closed.
        """
        with self.lock:
            if self.halted:
                raise Halted
            self.driver.open()
            self.device = self.driver.simulator
        try:
            c = self.config
            riding = c.synthetic_seed is not None
            self.source = self._riding_camera() if riding else self._camera_source(c.camera)
            self.source.open()
            info = self.source.info
            self.camera_model, tags, self.detail = self._pose_setup(self.source, info)
            check_markers(tags, c.follow_id)
            self.loop = FollowLoop(
                self.source,
                PosePipeline(self.camera_model, tags, c.refine),
                self.guarded,  # type: ignore[arg-type]
                FollowController(c.controller, c.pan, c.tilt),
                follow_id=c.follow_id,
                latency_frames=c.sim_latency_frames if riding else 0,
                # The synthetic camera "exposes" when it reads the angles back, just before it renders.
                capture_latency_s=0.0 if riding else c.capture_latency_s,
                relax_when_idle=c.relax_when_idle,
            )
            self.info = info
        except BaseException:
            self.close()
            raise
        return info

    def _riding_camera(self) -> PanTiltCameraSource:
        cam = self.config.camera
        width, height = (cam.width, cam.height) if cam.width and cam.height else (640, 480)
        fps = cam.fps or 30.0
        scene = PanTiltScene(follow_camera(width, height), fps=fps, seed=self.config.synthetic_seed or 0)
        clock = None
        if self.device is not None:
            # A simulated board shares the scene's simulated time: no waiting, the same result every run.
            clock = SimClock()
            self.device.clock = clock
            if self.config.pace_simulated:
                self._pace_fps = fps
        # A board on the wall clock (real or on a pty) must see the frames at the real frame rate.
        realtime = self.device is None if self.config.realtime is None else self.config.realtime
        return PanTiltCameraSource(scene, self.guarded.position, clock=clock, realtime=realtime)

    def steps(self, max_frames: int | None = None) -> Iterator[FollowStep]:
        """Start the loop and yield its steps until ``max_frames``, the camera's end or a stop.

        A fault of the board raises its :class:`PanTiltError` with what could still be done for the
        servos appended (relaxed where the link works); one before the board answered, as it was.
        """
        loop = self.loop
        assert loop is not None, "open() first"
        try:
            if self.halted:
                return
            self.started = True
            start = time.monotonic()
            loop.start()
            for k, step in enumerate(loop.steps(max_frames)):
                if self.halted:
                    return
                if self._pace_fps:
                    delay = start + k / self._pace_fps - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                yield step
        except Halted:
            return
        except PanTiltError as e:
            if not self.driver.is_open:
                raise
            # The fault first, then what could still be done for the servos.
            raise type(e)(f"{e}; {self.after_fault(e)}") from None

    # -- stopping --------------------------------------------------------------------------------
    def stop(self, action: ExitAction | None = None) -> str:
        """Stop following now and leave the servos safe (any thread; idempotent); returns what was done.

        ``action`` (default: the config's exit action) is done once the loop has begun commanding the
        servos; before that nothing is sent.
        """
        action = action or self.config.exit_action
        self.halted = True  # from here on the loop cannot send a motion command
        if not self.lock.acquire(timeout=STOP_WAIT_S):
            self._pending = action  # the loop thread sends it when its exchange ends
            return "stopping: waiting for the board to answer"
        try:
            return self._stop_locked(action)
        finally:
            self.lock.release()

    def request_stop(self, action: ExitAction | None = None) -> None:
        """Ask for the stop without waiting (a signal handler may call it): no motion command passes from
        now on; the stop is sent when the exchange under way ends, else by :meth:`stop` or :meth:`close`."""
        self.halted = True
        if self.stopped is None:
            self._pending = action or self.config.exit_action

    def _stop_locked(self, action: ExitAction) -> str:
        if self.stopped is None:
            if not self.driver.is_open:
                self.stopped = "not connected" if not self.moved else "link closed: servos left as they were"
            elif not self.started:
                self.stopped = "servos never moved"
            else:
                self._exchanges += 1
                try:
                    self.stopped = safe_stop(self.driver, action, self.config.controller.home_rate_dps)
                finally:
                    self._exchanges -= 1
        self._pending = None
        return self.stopped

    def _run_pending_stop(self) -> None:
        if self._pending is not None:
            self._stop_locked(self._pending)

    def after_fault(self, error: PanTiltError) -> str:
        """Leave the servos as safe as the link allows after a fault (relax); returns what was done."""
        self.halted = True
        with self.lock:
            if not error.link_ok or not self.driver.is_open:
                what = "servos left as they were (no link)"
            else:
                what = safe_stop(self.driver, "relax", 0.0)
            self.fault = str(error)
            if self.stopped is None:
                self.stopped = what
            self._pending = None
            return what

    def close(self) -> None:
        """Stop (the exit action, unless already stopped), close the port, then the camera (idempotent)."""
        self.halted = True
        try:
            with self.lock:
                if self.stopped is None and self.driver.is_open:
                    self._stop_locked(self.config.exit_action)
                self.driver.close()
        finally:
            source, self.source = self.source, None
            if source is not None:
                source.close()


STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)
"""The signals that stop a follow run as Ctrl+C does: Ctrl+C itself, a service manager's or ``kill``'s
SIGTERM, and the SIGHUP of a closed terminal or a dropped SSH session."""


@contextmanager
def signals_stop(session: FollowSession) -> Iterator[None]:
    """While inside (main thread), each of :data:`STOP_SIGNALS` asks ``session`` to stop
    (:meth:`FollowSession.request_stop`), SIGTERM and SIGHUP exactly as Ctrl+C; a signal that is
    ignored on entry (``nohup``) stays ignored.

    During an exchange with the board that exchange ends first; the stop follows it and the loop's next
    motion command ends the run (:class:`Halted`). Anywhere else the signal also raises
    :class:`KeyboardInterrupt`, so a wait (the banner, the camera, the frame rate) ends at once.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        session.request_stop()
        if not session.exchanging:
            raise KeyboardInterrupt

    # A signal the caller ignores stays ignored (SIGHUP under nohup: the run is meant to outlive it).
    wanted = [signum for signum in STOP_SIGNALS if signal.getsignal(signum) is not signal.SIG_IGN]
    previous = {signum: signal.signal(signum, handler) for signum in wanted}
    try:
        yield
    finally:
        for signum, before in previous.items():
            signal.signal(signum, signal.SIG_DFL if before is None else before)


# -- the Follow screen's form ----------------------------------------------------------------------

OTHER_PORT = "__other__"
"""The port choice "any other port or URL" (typed in)."""


def serial_ports() -> list[tuple[str, str]]:
    """(device, description) of the serial ports pyserial finds, by device name."""
    import serial.tools.list_ports

    found = []
    for p in serial.tools.list_ports.comports():
        desc = p.description if p.description and p.description != "n/a" else ""
        found.append((p.device, desc))
    return sorted(found)


def port_options(ports: list[tuple[str, str]], saved: str) -> list[tuple[str, str]]:
    """(label, value) of the port choices: the simulated boards, ``ports``, the saved port, any other."""
    options = [(label, url) for url, label in SIMULATED_PORTS]
    devices = {d for d, _ in ports}
    for device, desc in ports:
        options.append((f"{device} · {desc}" if desc else device, device))
    if "://" not in saved and saved not in devices:
        options.append((f"{saved} (not found now)", saved))
    options.append(("Other port or URL ...", OTHER_PORT))
    return options


def read_follow_form(
    targets: tuple[str, str, str], port: str, protocol: str, saved: PanTiltSettings
) -> tuple[PanTiltSettings, str]:
    """The form's target texts (mm), port and protocol choice as pan-tilt settings and the protocol.

    A ``sim://`` port implies its protocol; the saved baud rate stays for the same protocol. Raises
    :class:`~posedetector.errors.PoseDetectorError` saying which field is wrong (the targets' ranges are
    :data:`FOLLOW_SETTINGS`').
    """
    values = []
    for axis, text in zip("XYZ", targets, strict=True):
        try:
            v = float(text.strip())
        except ValueError:
            raise PoseDetectorError(f"Target {axis}: give a number of mm (e.g. 0)") from None
        FOLLOW_SETTINGS[f"controller.target_{axis.lower()}_mm"].check(v, f"Target {axis}")
        values.append(v)
    if not port:
        raise PoseDetectorError("Port: type the board's port (e.g. /dev/ttyUSB0) or choose one")
    protocol = protocol_of(port) or protocol
    if protocol not in PROTOCOLS:
        raise PoseDetectorError(f"Port {port}: a simulated board is sim://maestro or sim://line")
    baud = saved.baud if saved.protocol == protocol else PROTOCOLS[protocol].default_baud
    return PanTiltSettings(port, protocol, baud, (values[0], values[1], values[2])), protocol


def screen_config(pantilt: PanTiltSettings, protocol: str, camera: CameraSettings) -> FollowConfig:
    """The Follow screen's run: default axes and gains, homing on every stop, frames paced to be watched."""
    seed = SourceSpec.parse(camera.source).number if is_synthetic(camera.source) else None
    x, y, z = pantilt.target_offset_mm
    return FollowConfig(
        pantilt.port,
        protocol,
        camera,
        synthetic_seed=seed,
        baud=pantilt.baud,
        controller=controller_config(target_x_mm=x, target_y_mm=y, target_z_mm=z),
        pace_simulated=True,
    )


STATE_WORDS = {
    FollowState.TRACK: "following marker {id}",
    FollowState.HOLD: "marker lost: holding still",
    FollowState.HOME: "marker lost: going home",
    FollowState.IDLE: "waiting for a marker",
}


def degrees(value: float | None) -> str:
    """An angle read back (deg), or "relaxed" for an axis without pulses."""
    return "relaxed" if value is None else f"{value:+7.2f}°"


# -- the TUI's view of the run ---------------------------------------------------------------------


@dataclass
class FollowFrame(Frame):
    """A frame of the follow loop: the one whose detection the controller used, and the step it made."""

    step: FollowStep | None = None


class FollowSource(FrameSource):
    """A session as a frame source: ``open`` opens it, ``frames`` runs its steps, ``close`` closes it.

    So a frame grabber thread does every serial exchange; only :meth:`FollowSession.stop` comes from
    elsewhere.
    """

    def __init__(self, session: FollowSession) -> None:
        self.session = session

    def open(self) -> SourceInfo:
        return self.session.open()

    @property
    def info(self) -> SourceInfo:
        assert self.session.info is not None, "open() first"
        return self.session.info

    def frames(self) -> Iterator[Frame]:
        for step in self.session.steps():
            f = step.result.frame
            yield FollowFrame(f.image, f.index, f.timestamp_s, f.name, f.truth, step)

    def close(self) -> None:
        self.session.close()


# -- the CLI's view of the run ---------------------------------------------------------------------


class FollowConsole:
    """One status line per step, redrawn in place on a terminal (a line per second otherwise)."""

    def __init__(self, stream: TextIO | None = None, title: str = "") -> None:
        self.stream = stream or sys.stdout
        self.title = title
        self.tty = self.stream.isatty()
        self._last = -1.0

    def __call__(self, step: FollowStep) -> None:
        f = step.result.frame
        if not self.tty and f.timestamp_s - self._last < 1.0 and self._last >= 0:
            return
        self._last = f.timestamp_s
        pan, tilt = step.pantilt_deg
        pos = "relaxed" if pan is None or tilt is None else f"pan {pan:+7.2f} tilt {tilt:+7.2f} deg"
        err = step.output.bearing_error_deg
        e = "no marker" if err is None else f"bearing error {err[0]:+6.2f} {err[1]:+6.2f} deg"
        d = step.output.distance_error_mm
        dist = "" if d is None else f"  distance error {d:+7.1f} mm"
        line = (
            f"{self.title}  frame {f.index}  t={f.timestamp_s:7.2f}s  {step.output.state.value.upper():5s}  "
            f"{pos}  {e}{dist}  (Ctrl+C stops)"
        )
        self.stream.write(("\r\x1b[K" + line) if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
