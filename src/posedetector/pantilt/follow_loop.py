"""The follow loop (eye-in-hand): source → detector/pose → controller → pan-tilt, one step per frame.

Each step reads a frame, finds the followed marker, updates the :class:`FollowController` and
sends its command to the :class:`PanTilt`. Its JSON line is the detect contract (docs/jsonl.md)
plus ``pantilt`` (read-back angles and the controller's state), ``bearing_error_deg``,
``distance_error_mm`` and ``follow_id`` (docs/pantilt.md).

Time: with a source in simulated time (the synthetic camera on a simulated board) the frame's
timestamp is the clock; otherwise the wall clock is, and the exposure is the frame's own time
when the source maps it onto ``time.monotonic()`` (``monotonic_origin_s``), else
``capture_latency_s`` before the frame arrived. ``latency_frames`` holds every detection back
by whole frames before it reaches the controller, as a capture → detect → command pipeline
running behind would (the synthetic camera renders and detects faster than a real one).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, Protocol

from posedetector.pantilt.axes import MotionLimits
from posedetector.pantilt.base import PanTilt
from posedetector.pantilt.controller import ControlOutput, FollowController, FollowState, Observation
from posedetector.pantilt.errors import DeviceReportedError, NoReplyError, PanTiltError, ProtocolError
from posedetector.pipeline import FrameResult
from posedetector.pose.single import MarkerPose
from posedetector.sources.base import Frame, FrameSource

ExitAction = Literal["home", "relax", "hold"]
HW_BACKSTOP = 1.5
"""The board's own rate/acceleration limits are set this much above the controller's: a backstop."""


class Processor(Protocol):
    def process(self, frame: Frame) -> FrameResult: ...


@dataclass
class FollowStep:
    """One frame through the loop."""

    result: FrameResult
    output: ControlOutput
    pantilt_deg: tuple[float | None, float | None]
    """Read back from the board (the last command if it cannot tell), deg."""
    follow_id: int | None
    frame_to_command_ms: float
    """Wall-clock time from the frame arriving to its command written to the port."""
    detect_ms: float
    control_ms: float
    io_ms: float

    def to_json(self) -> dict:
        out = self.result.to_json()
        pan, tilt = self.pantilt_deg
        out["pantilt"] = {
            "pan_deg": None if pan is None else round(pan, 3),
            "tilt_deg": None if tilt is None else round(tilt, 3),
            "state": self.output.state.value,
        }
        err = self.output.bearing_error_deg
        out["bearing_error_deg"] = None if err is None else [round(err[0], 3), round(err[1], 3)]
        dist = self.output.distance_error_mm
        out["distance_error_mm"] = None if dist is None else round(dist, 3)
        out["follow_id"] = self.follow_id
        return out


class FollowLoop:
    """Runs the loop; call :meth:`start` once the driver is open, then iterate :meth:`steps`."""

    def __init__(
        self,
        source: FrameSource,
        processor: Processor,
        driver: PanTilt,
        controller: FollowController,
        *,
        follow_id: int | None = None,
        latency_frames: int = 0,
        capture_latency_s: float = 0.0,
        relax_when_idle: bool = False,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source = source
        self.processor = processor
        self.driver = driver
        self.controller = controller
        self.follow_id = follow_id
        self._locked: int | None = follow_id
        self.simulated = bool(getattr(source, "simulated_time", False))
        self.latency_frames = latency_frames
        self.capture_latency_s = capture_latency_s
        self.relax_when_idle = relax_when_idle
        self._wall = wall_clock
        self._t0 = wall_clock()
        self._reads_pantilt = bool(getattr(source, "reads_pantilt", False))
        self._last_sent: tuple[float, float] | None = None

    def start(self) -> None:
        """Hand the board its backstop limits, find where it is (homing it if it is relaxed)."""
        c = self.controller.config
        d = self.driver
        if d.capabilities.hw_rate_limit:
            d.set_motion_limits(MotionLimits(c.rate_dps * HW_BACKSTOP, c.accel_dps2 * HW_BACKSTOP))
            accel = c.accel_dps2 * HW_BACKSTOP if d.capabilities.hw_accel_limit else 0.0
            self.controller.set_board_limits(c.rate_dps * HW_BACKSTOP, accel)
        pan, tilt = d.position()
        if pan is None or tilt is None:
            pan, tilt = d.home()
        self._last_sent = d.commanded_deg
        self.controller.reset((pan, tilt), 0.0 if self.simulated else self._now(None))

    def _now(self, frame: Frame | None) -> float:
        if self.simulated and frame is not None:
            return frame.timestamp_s
        return self._wall() - self._t0

    def _exposure(self, frame: Frame, t_arrival: float) -> float:
        """When the frame was exposed, on the controller's clock (s)."""
        if self.simulated:
            return frame.timestamp_s
        origin = getattr(self.source, "monotonic_origin_s", None)
        if origin is not None and self._wall is time.monotonic:
            # The source stamps frames on the wall clock itself: better than guessing the latency.
            return frame.timestamp_s + origin - self._t0
        return t_arrival - self.capture_latency_s

    def _pick(self, markers: list[MarkerPose]) -> MarkerPose | None:
        if not markers:
            return None
        if self.follow_id is not None:
            return next((m for m in markers if m.marker_id == self.follow_id), None)
        chosen = next((m for m in markers if m.marker_id == self._locked), None) or markers[0]
        self._locked = chosen.marker_id
        return chosen

    def steps(self, max_frames: int | None = None) -> Iterator[FollowStep]:
        """Yield one :class:`FollowStep` per processed frame; PanTiltError ends it. Leaving the servos
        safe afterwards is the caller's (:func:`safe_stop`)."""
        queue: deque[tuple[FrameResult, float, float]] = deque()
        emitted = 0
        for frame in self.source.frames():
            if max_frames is not None and emitted >= max_frames:
                return
            arrived = self._wall()
            t_arrival = self._now(frame)
            if not self._reads_pantilt:
                self.driver.position()
            t_exp = self._exposure(frame, t_arrival)
            result = self.processor.process(frame)
            queue.append((result, t_exp, arrived))
            if len(queue) <= self.latency_frames:
                continue
            result, t_exp, arrived = queue.popleft()
            yield self._control(result, t_exp, arrived, self._now(frame))
            emitted += 1

    def _control(self, result: FrameResult, t_exp: float, arrived: float, t_now: float) -> FollowStep:
        t1 = self._wall()
        marker = self._pick(result.markers)
        obs = None if marker is None else Observation(t_exp, marker.tvec_mm)
        before = self.controller.state
        out = self.controller.update(t_now, obs)
        t2 = self._wall()
        cmd = out.command_deg
        if out.state == FollowState.IDLE and self.relax_when_idle and before != FollowState.IDLE:
            self.driver.relax()
            self._last_sent = None
        elif not (out.state == FollowState.IDLE and self.relax_when_idle) and cmd != self._last_sent:
            self.driver.move(*cmd)
            self._last_sent = cmd
        t3 = self._wall()
        pos = self.driver.last_position_deg or (None, None)
        return FollowStep(
            result,
            out,
            pos,
            None if marker is None else marker.marker_id,
            (t3 - arrived) * 1000.0,
            result.latency_ms,
            (t2 - t1) * 1000.0,
            (t3 - t2) * 1000.0,
        )


def safe_stop(driver: PanTilt, action: ExitAction, home_rate_dps: float) -> str:
    """Put the servos in a safe state if the link still works: ``home`` (slewing at ``home_rate_dps``
    deg/s where the board can), ``relax`` or ``hold``. Never raises; returns what was done, for the user."""
    if not driver.is_open:
        return "link closed: servos left as they were"
    if action == "hold":
        return "servos holding"
    try:
        driver.resync()
        if action == "home":
            driver.home(rate_dps=home_rate_dps)
            return "servos homing"
        driver.relax()
        return "servos relaxed"
    except (NoReplyError, ProtocolError, DeviceReportedError):
        # The bytes went out; only the acknowledgement is missing or garbled.
        return f"told the servos to {action}, not acknowledged"
    except PanTiltError:
        return "link lost: servos left as they were"
    except ValueError:
        return "servos left as they were"
