"""The Follow screen's pan-tilt run as a frame source: connect, follow, stop the servos safely (no Textual).

:class:`FollowSource` wraps the wiring of ``posedetector follow`` (``commands/follow.py``): the driver from
:func:`~posedetector.pantilt.make_driver`, the synthetic camera riding the pan-tilt
(:class:`~posedetector.sim.pantilt_scene.PanTiltCameraSource`, sharing simulated time with a simulated
board) or a real camera, the pose pipeline and :class:`~posedetector.follow.FollowLoop`. The screen's
frame grabber thread owns it: ``open`` connects to the board and the camera, ``frames`` runs the loop and
yields one :class:`FollowFrame` per step, ``close`` leaves the servos safe (homing, as ``--on-exit home``)
and closes the port and the camera. So every serial exchange happens in that one thread, never in the UI.

The exception is the stop (:meth:`PanTiltSession.stop`: Space, leaving the screen, quitting), which must
work even while the loop thread is busy: it first marks the session halted, so the loop can send no
further motion command (:class:`GuardedPanTilt` refuses them), then takes the driver's lock (held by the
loop thread for one exchange at most) and sends the stop itself. If the lock does not come within
``STOP_WAIT_S`` (a board timing out), the loop thread sends it as soon as its exchange ends.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from posedetector.geometry.camera_model import CameraModel
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings
from posedetector.pantilt import make_driver
from posedetector.pantilt.axes import AxisCalibration, default_pan, default_tilt
from posedetector.pantilt.base import PanTilt
from posedetector.pantilt.controller import ControllerConfig, FollowController
from posedetector.pantilt.errors import PanTiltError
from posedetector.pantilt.follow_loop import ExitAction, FollowLoop, FollowStep, safe_stop
from posedetector.pantilt.sim.device import SimClock
from posedetector.pipeline import PosePipeline
from posedetector.sim.pantilt_scene import PanTiltCameraSource, PanTiltScene, follow_camera
from posedetector.sources.base import Frame, FrameSource, SourceInfo

STOP_WAIT_S = 1.0
"""How long a stop waits for the loop thread's exchange with the board before leaving it to that thread."""
SIM_LATENCY_FRAMES = 2
"""As ``posedetector follow --sim-latency-frames``: the synthetic camera detects faster than a real one."""
CAPTURE_LATENCY_S = 0.030
"""As ``posedetector follow --capture-latency-ms``: exposure to frame arrival for a real camera."""
REFINE = "subpix"
"""As ``posedetector follow --refine``."""

SIMULATED_PORTS = (
    ("sim://maestro", "simulated pan-tilt (sim://maestro)"),
    ("sim://line", "simulated line board (sim://line)"),
)


def protocol_of(url: str) -> str | None:
    """The protocol a ``sim://`` URL implies (``sim://line?mute=1`` -> line), else None."""
    if url.startswith("sim://"):
        kind = url[len("sim://") :].split("?", 1)[0]
        return kind or None
    return None


class Halted(Exception):
    """The session was stopped: the loop must not command the servos any more."""


class GuardedPanTilt:
    """The driver behind a lock, refusing motion once the session is halted (what the loop is given).

    Reads (``position``) and everything else pass through, one caller at a time.
    """

    MOTION = frozenset({"move", "home", "set_motion_limits", "device_home"})

    def __init__(self, driver: PanTilt, session: PanTiltSession) -> None:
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
                    raise Halted
                try:
                    return attr(*args, **kwargs)
                finally:
                    session._run_pending_stop()

        return call


@dataclass(frozen=True)
class FollowConfig:
    """What the Follow screen's form and settings chose."""

    port: str
    protocol: str
    baud: int | None
    target_mm: tuple[float, float, float]
    camera: CameraSettings
    settings: Settings
    """For the calibration of a real camera and the markers to follow."""


class PanTiltSession:
    """One connection to the pan-tilt unit while the Follow screen follows, and how it was stopped."""

    def __init__(self, config: FollowConfig) -> None:
        self.config = config
        self.pan: AxisCalibration = default_pan()
        self.tilt: AxisCalibration = default_tilt()
        x, y, z = config.target_mm
        self.controller_config = ControllerConfig(target_x_mm=x, target_y_mm=y, target_z_mm=z)
        extra: dict[str, float] = {}
        if config.protocol == "line":
            # As posedetector follow's --banner-timeout 3.5: listen for the reset banner, then ask HELLO.
            extra = {"banner_wait_s": 0.7 * 3.5, "hello_wait_s": 0.3 * 3.5}
        self.driver = make_driver(
            config.protocol, config.port, self.pan, self.tilt, baudrate=config.baud, **extra
        )
        self.guarded = GuardedPanTilt(self.driver, self)
        self.lock = threading.RLock()
        self.halted = False
        self.stopped: str | None = None
        """What was done for the servos once stopped ("servos homing", ...); None while following."""
        self.fault: str | None = None
        self.device: Any = None
        """The simulated board behind a ``sim://`` port (kept after the port closes, for tests)."""
        self._pending: ExitAction | None = None

    @property
    def moved(self) -> bool:
        """Motion was commanded: stopping must then leave the servos safe."""
        return self.driver.commanded_deg is not None

    @property
    def home_rate_dps(self) -> float:
        return self.controller_config.home_rate_dps

    def open(self) -> None:
        with self.lock:
            if self.halted:
                raise Halted
            self.driver.open()
            self.device = self.driver.simulator

    def stop(self, action: ExitAction = "home") -> str:
        """Stop following now and leave the servos safe (any thread; idempotent). Returns what was done."""
        self.halted = True  # from here on the loop cannot send a motion command
        if not self.lock.acquire(timeout=STOP_WAIT_S):
            self._pending = action  # the loop thread sends it when its exchange ends
            return "stopping: waiting for the board to answer"
        try:
            return self._stop_locked(action)
        finally:
            self.lock.release()

    def _stop_locked(self, action: ExitAction) -> str:
        if self.stopped is None:
            if not self.driver.is_open:
                self.stopped = "not connected" if not self.moved else "link closed: servos left as they were"
            elif not self.moved and self.driver.relaxed:
                self.stopped = "servos never moved"
            else:
                self.stopped = safe_stop(self.driver, action, self.home_rate_dps)
        self._pending = None
        return self.stopped

    def _run_pending_stop(self) -> None:
        if self._pending is not None:
            self._stop_locked(self._pending)

    def after_fault(self, error: PanTiltError) -> str:
        """Leave the servos as safe as the link allows after a fault (as ``posedetector follow``)."""
        self.halted = True
        with self.lock:
            if not error.link_ok or not self.driver.is_open:
                what = "servos left as they were (no link)"
            else:
                what = safe_stop(self.driver, "relax", 0.0)
            self.fault = str(error)
            if self.stopped is None:
                self.stopped = what
            return what

    def close(self) -> None:
        """Stop (homing, unless already stopped) and close the port."""
        with self.lock:
            if self.stopped is None and self.driver.is_open:
                self._stop_locked("home")
            self.driver.close()


@dataclass
class FollowFrame(Frame):
    """A frame of the follow loop: the one whose detection the controller used, and the step it made."""

    step: FollowStep | None = None


class FollowSource(FrameSource):
    """The follow loop as a frame source (see the module docstring), run by the screen's frame grabber."""

    def __init__(
        self,
        session: PanTiltSession,
        camera_source: Callable[[CameraSettings], FrameSource],
        camera_and_tags: Callable[..., tuple[CameraModel, Any, str]],
    ) -> None:
        self.session = session
        self._make_camera_source = camera_source
        self._camera_and_tags = camera_and_tags
        self.inner: FrameSource | None = None
        self.loop: FollowLoop | None = None
        self.camera_model: CameraModel | None = None
        self.detail = ""
        self.synthetic = session.config.camera.source.strip().startswith("synthetic")
        self._pace_fps: float | None = None
        self._info: SourceInfo | None = None

    # -- FrameSource -----------------------------------------------------------------------------
    def open(self) -> SourceInfo:
        session = self.session
        cam = session.config.camera
        session.open()
        try:
            if self.synthetic:
                width, height = (cam.width, cam.height) if cam.width and cam.height else (640, 480)
                seed = 0
                if ":" in cam.source:
                    seed = int(cam.source.split(":", 1)[1])
                fps = cam.fps or 30.0
                scene = PanTiltScene(follow_camera(width, height), fps=fps, seed=seed)
                clock = None
                if session.device is not None:
                    # A simulated board shares the scene's simulated time (as posedetector follow); here
                    # the frames are also paced at the frame rate, to be watched.
                    clock = SimClock()
                    session.device.clock = clock
                    self._pace_fps = fps
                self.inner = PanTiltCameraSource(
                    scene, session.guarded.position, clock=clock, realtime=session.device is None
                )
            else:
                self.inner = self._make_camera_source(cam)
            self.inner.open()
            info = self.inner.info
            model, tags, detail = self._camera_and_tags(session.config.settings, cam, self.inner, info)
            self.camera_model, self.detail = model, detail
            pipeline = PosePipeline(model, tags, REFINE)
            self.loop = FollowLoop(
                self.inner,
                pipeline,
                session.guarded,  # type: ignore[arg-type]
                FollowController(session.controller_config, session.pan, session.tilt),
                latency_frames=SIM_LATENCY_FRAMES if isinstance(self.inner, PanTiltCameraSource) else 0,
                # The synthetic camera "exposes" when it reads the angles back, just before it renders.
                capture_latency_s=0.0 if self.synthetic else CAPTURE_LATENCY_S,
            )
            self._info = info
        except BaseException:
            self._close_all()
            raise
        return info

    @property
    def info(self) -> SourceInfo:
        assert self._info is not None, "open() first"
        return self._info

    def frames(self) -> Iterator[Frame]:
        loop, session = self.loop, self.session
        assert loop is not None, "open() first"
        start = time.monotonic()
        try:
            if session.halted:
                return
            loop.start()
            for k, step in enumerate(loop.steps()):
                if session.halted:
                    return
                if self._pace_fps:
                    delay = start + k / self._pace_fps - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                f = step.result.frame
                yield FollowFrame(f.image, f.index, f.timestamp_s, f.name, f.truth, step)
        except Halted:
            return
        except PanTiltError as e:
            if not self.session.driver.is_open:
                raise
            # The fault first, then what could still be done for the servos (as posedetector follow).
            raise type(e)(f"{e}; {session.after_fault(e)}") from None

    def close(self) -> None:
        self._close_all()

    def _close_all(self) -> None:
        try:
            self.session.close()
        finally:
            inner, self.inner = self.inner, None
            if inner is not None:
                inner.close()
