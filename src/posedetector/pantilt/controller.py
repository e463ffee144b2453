"""The follow controller: keeps a marker at the operator's offset by turning the pan-tilt.

Per frame, in the angle domain (deg):

1. *Latency compensation.* The marker was seen at exposure time ``t_exp``, but the camera has
   moved since. A model of the servos (the board's slew, then the horn's first-order lag) run on
   our own command history says where the camera pointed at ``t_exp``; with that rotation the
   marker's camera-frame position becomes a base-frame direction, and :func:`aim_deg` gives the
   absolute angles that put it at the desired offset (``q*``). Without this, a loop two frames
   behind is stable only for gains below 0.62.
2. *Prediction.* An α-β filter on ``q*`` estimates the marker's angular velocity; the goal is
   ``q*`` carried forward to now plus the servo lag (velocity feed-forward for moving markers).
3. *Command.* Velocity ``v = v_ff + K·(goal − q_cmd)/dt``, capped by the rate limit, by the speed
   from which the acceleration limit can still stop on the goal, and by the acceleration limit;
   a dead-band with hysteresis (enter 0.4°, leave 0.8°) keeps the servos still once on target.

Lost marker: TRACK → HOLD (freeze, coasting on the feed-forward for ``coast_s``) → after
``hold_s`` HOME (slowly, at ``home_rate_dps``) → IDLE. From HOLD one detection resumes TRACK;
from HOME or IDLE it takes ``reacquire_frames`` consecutive ones.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field, fields, replace

import numpy as np

from posedetector.pantilt.axes import AxisCalibration, default_pan, default_tilt
from posedetector.pantilt.dynamics import ServoHorn, Slew
from posedetector.pantilt.errors import PanTiltConfigError
from posedetector.pantilt.kinematics import aim_deg, bearing_error_deg, cam2base_rotation, desired_point_cam


class FollowState(enum.Enum):
    TRACK = "track"
    HOLD = "hold"
    HOME = "home"
    IDLE = "idle"


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits; angles in deg, times in s."""

    gain: float = 0.5
    """Fraction of the remaining error corrected per frame (K)."""
    rate_dps: float = 90.0
    accel_dps2: float = 400.0
    deadband_enter_deg: float = 0.2
    """Stop correcting below this bearing error (norm of pan and tilt)..."""
    deadband_exit_deg: float = 0.4
    """...and start again above this one."""
    servo_lag_s: float = 0.06
    """Model of the servo horn's first-order lag behind its pulse."""
    board_rate_dps: float = 0.0
    """Rate limit the board applies to the pulse (0: none), for the model."""
    board_accel_dps2: float = 0.0
    feedforward: bool = True
    alpha: float = 0.5
    beta: float = 0.1
    hold_s: float = 1.0
    coast_s: float = 0.3
    home_rate_dps: float = 20.0
    reacquire_frames: int = 3
    target_x_mm: float = 0.0
    """Desired marker position in the camera frame: x right, y down (mm)."""
    target_y_mm: float = 0.0
    target_z_mm: float | None = None
    """Desired depth; a pan-tilt cannot reach it, so it is only reported as the distance error."""

    def __post_init__(self) -> None:
        # NaN passes every "<= 0" check and inf every "> 0" one: refuse both first, by name.
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise PanTiltConfigError(f"controller {f.name} {value:g} must be a finite number")
        if self.servo_lag_s < 0 or self.board_rate_dps < 0 or self.board_accel_dps2 < 0:
            raise PanTiltConfigError(
                "the servo lag and the board's rate and acceleration limits must be >= 0"
            )
        if self.target_z_mm is not None and self.target_z_mm <= 0:
            raise PanTiltConfigError(f"controller target_z_mm {self.target_z_mm:g} must be positive")
        if not 0 < self.gain <= 1:
            raise PanTiltConfigError(f"controller gain {self.gain:g} must be in (0, 1]")
        if self.rate_dps <= 0 or self.accel_dps2 <= 0 or self.home_rate_dps <= 0:
            raise PanTiltConfigError("rate, acceleration and home rate limits must be positive")
        if not 0 <= self.deadband_enter_deg <= self.deadband_exit_deg:
            raise PanTiltConfigError("the dead-band must satisfy 0 <= enter <= exit")
        if self.reacquire_frames < 1 or self.hold_s < 0 or self.coast_s < 0:
            raise PanTiltConfigError("reacquire frames must be >= 1 and hold/coast times >= 0")


@dataclass(frozen=True)
class Observation:
    """The followed marker in one frame: its centre in the camera frame (marker2cam translation, mm)."""

    t_exposure_s: float
    p_cam_mm: np.ndarray


@dataclass(frozen=True)
class ControlOutput:
    state: FollowState
    command_deg: tuple[float, float]
    """What to send now (already inside the soft limits)."""
    bearing_error_deg: tuple[float, float] | None
    """Marker bearing minus desired bearing in the frame it was seen in; None without a marker."""
    distance_error_mm: float | None
    aim_deg: tuple[float, float] | None
    """The latency-compensated absolute angles that would centre the marker (q*)."""


@dataclass
class _History:
    """The servo model's horn angle over time, to look up where the camera was at an exposure."""

    t: deque = field(default_factory=lambda: deque(maxlen=256))
    q: deque = field(default_factory=lambda: deque(maxlen=256))

    def add(self, t: float, q: np.ndarray) -> None:
        self.t.append(t)
        self.q.append(q.copy())

    def at(self, t: float) -> np.ndarray:
        ts = self.t
        if t <= ts[0]:
            return self.q[0].copy()
        if t >= ts[-1]:
            return self.q[-1].copy()
        i = int(np.searchsorted(np.asarray(ts), t))
        t0, t1 = ts[i - 1], ts[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return self.q[i - 1] * (1 - w) + self.q[i] * w


class FollowController:
    """Angle-domain controller with latency compensation and the lost-marker state machine."""

    def __init__(
        self,
        config: ControllerConfig | None = None,
        pan: AxisCalibration | None = None,
        tilt: AxisCalibration | None = None,
    ) -> None:
        self.config = config or ControllerConfig()
        self.pan = pan or default_pan()
        self.tilt = tilt or default_tilt()
        self.home_deg = np.array([self.pan.home_deg, self.tilt.home_deg])
        self.reset(self.home_deg)

    def reset(self, q_deg: np.ndarray | tuple[float, float], t_s: float = 0.0) -> None:
        """Start from the camera at rest at ``q_deg`` at time ``t_s``, not tracking."""
        c = self.config
        q = self._clamp(np.asarray(q_deg, dtype=np.float64))
        self.q_cmd = q.copy()
        self.v_cmd = np.zeros(2)
        self._pulse = [Slew(c.board_rate_dps, c.board_accel_dps2, pos=float(x)) for x in q]
        self._horn = [ServoHorn(c.servo_lag_s, 0.0, pos=float(x)) for x in q]
        self._hist = _History()
        self._hist.add(t_s, q)
        self._t = t_s
        self.state = FollowState.IDLE
        self._hits = 0
        self._last_seen: float | None = None
        self._x = q.copy()
        self._v = np.zeros(2)
        self._t_filter: float | None = None
        self._in_deadband = False

    def set_board_limits(self, rate_dps: float, accel_dps2: float) -> None:
        """Tell the servo model the rate (deg/s) and acceleration (deg/s²) limits the board applies."""
        self.config = replace(self.config, board_rate_dps=rate_dps, board_accel_dps2=accel_dps2)
        for s in self._pulse:
            s.rate, s.accel = rate_dps, accel_dps2

    def _clamp(self, q: np.ndarray) -> np.ndarray:
        return np.array([self.pan.clamp_deg(q[0]), self.tilt.clamp_deg(q[1])])

    def model_deg(self, t_s: float) -> np.ndarray:
        """Where the servo model says the camera pointed at ``t_s`` (deg)."""
        return self._hist.at(t_s)

    def _advance_model(self, t_now: float) -> None:
        dt = t_now - self._t
        if dt <= 0:
            return
        for axis in range(2):
            pulse = self._pulse[axis].advance(float(self.q_cmd[axis]), dt)
            self._horn[axis].advance(pulse, dt)
        self._t = t_now
        self._hist.add(t_now, np.array([h.pos for h in self._horn]))

    # -- the per-frame update ----------------------------------------------------------------
    def update(self, t_now: float, obs: Observation | None) -> ControlOutput:
        """One control step at ``t_now`` (s) with this frame's observation of the marker, if any.

        An observation with a non-finite position or time (a degenerate pose solve) counts as no marker:
        NaN would pass every limit below and turn into full-rate motion.
        """
        c = self.config
        seen = None if obs is None else np.asarray(obs.p_cam_mm, dtype=np.float64)
        if obs is not None and not (math.isfinite(obs.t_exposure_s) and np.all(np.isfinite(seen))):
            obs = None
        dt = t_now - self._t
        self._advance_model(t_now)
        err = dist = aim = None
        if obs is not None:
            p_cam = np.asarray(obs.p_cam_mm, dtype=np.float64)
            desired = desired_point_cam(p_cam, c.target_x_mm, c.target_y_mm)
            err = bearing_error_deg(p_cam, desired)
            dist = None if c.target_z_mm is None else float(p_cam[2] - c.target_z_mm)
            q_exp = self.model_deg(obs.t_exposure_s)
            p_base = cam2base_rotation(*q_exp) @ p_cam
            aim = aim_deg(p_base, desired)
            self._observe(obs.t_exposure_s, np.array(aim))
        self._transition(t_now, obs)
        if dt > 0:
            self._command(t_now, dt, obs)
        return ControlOutput(
            self.state,
            (float(self.q_cmd[0]), float(self.q_cmd[1])),
            None if err is None else (float(err[0]), float(err[1])),
            dist,
            aim,
        )

    def _observe(self, t_exp: float, q_star: np.ndarray) -> None:
        c = self.config
        self._hits += 1
        self._last_seen = t_exp
        fresh = self.state != FollowState.TRACK and self.state != FollowState.HOLD
        if self._t_filter is None or fresh:
            self._x, self._v, self._t_filter = q_star.copy(), np.zeros(2), t_exp
            return
        dt = t_exp - self._t_filter
        if dt <= 0:
            return
        pred = self._x + self._v * dt
        r = q_star - pred
        self._x = pred + c.alpha * r
        self._v = np.clip(self._v + c.beta * r / dt, -c.rate_dps, c.rate_dps)
        self._t_filter = t_exp

    def _transition(self, t_now: float, obs: Observation | None) -> None:
        c = self.config
        s = self.state
        if obs is None:
            self._hits = 0
            if s == FollowState.TRACK:
                self.state = FollowState.HOLD
            elif s == FollowState.HOLD and (self._last_seen is None or t_now - self._last_seen >= c.hold_s):
                self.state = FollowState.HOME
            elif s == FollowState.HOME and np.all(np.abs(self.q_cmd - self.home_deg) < 1e-6):
                self.state = FollowState.IDLE
            return
        if s == FollowState.HOLD or (
            s in (FollowState.HOME, FollowState.IDLE) and self._hits >= c.reacquire_frames
        ):
            if s != FollowState.HOLD:
                self._in_deadband = False
            self.state = FollowState.TRACK

    def _command(self, t_now: float, dt: float, obs: Observation | None) -> None:
        c = self.config
        s = self.state
        v_ff = np.zeros(2)
        v_rel = np.zeros(2)
        goal = self.q_cmd.copy()
        rate = c.rate_dps
        if s == FollowState.IDLE:
            self.v_cmd = np.zeros(2)
            return
        if s == FollowState.TRACK and self._t_filter is not None:
            if c.feedforward:
                v_ff = self._v.copy()
            goal = self._x + v_ff * (t_now - self._t_filter + c.servo_lag_s)
            d = goal - self.q_cmd
            # Enter the dead-band only once the camera itself (per the servo model) has arrived,
            # not merely the command: the aim is only exact when the camera is still.
            horn = np.array([h.pos for h in self._horn])
            if self._in_deadband:
                self._in_deadband = float(np.hypot(*d)) <= c.deadband_exit_deg
            else:
                self._in_deadband = (
                    max(float(np.hypot(*d)), float(np.hypot(*(goal - horn)))) < c.deadband_enter_deg
                )
            if self._in_deadband:
                v_rel = np.zeros(2)
                # A still marker inside the dead-band must not be chased by feed-forward noise.
                v_ff = np.where(np.abs(v_ff) < 1.0, 0.0, v_ff)
            else:
                v_rel = c.gain * d / dt
        elif s == FollowState.HOLD:
            coasting = self._last_seen is not None and t_now - self._last_seen <= c.coast_s
            if coasting and c.feedforward:
                v_ff = self._v.copy()
            goal = self.q_cmd + v_ff * dt
        elif s == FollowState.HOME:
            goal = self.home_deg.copy()
            rate = c.home_rate_dps
            v_rel = (goal - self.q_cmd) / dt
        v = self._limit(v_ff, v_rel, goal, rate, dt)
        q = self.q_cmd + v * dt
        if s == FollowState.HOME:
            # Arrive exactly: the last step lands on home instead of creeping up on it.
            q = np.where(np.abs(goal - self.q_cmd) <= rate * dt, goal, q)
        q_new = self._clamp(q)
        self.v_cmd = (q_new - self.q_cmd) / dt
        self.q_cmd = q_new

    def _limit(
        self, v_ff: np.ndarray, v_rel: np.ndarray, goal: np.ndarray, rate: float, dt: float
    ) -> np.ndarray:
        """Velocity (deg/s) under the rate limit, the braking speed toward the goal and the accel limit."""
        c = self.config
        out = np.zeros(2)
        for axis in range(2):
            d = goal[axis] - self.q_cmd[axis]
            rel = float(v_rel[axis])
            # Relative to the (moving) goal: the fastest approach from which the acceleration
            # limit still stops on it, with a margin for the frame-rate discretisation.
            brake = math.sqrt(2.0 * 0.8 * c.accel_dps2 * abs(d))
            if rel * d > 0:
                rel = math.copysign(min(abs(rel), brake), rel)
            v = max(-rate, min(rate, float(v_ff[axis]) + rel))
            dv = max(-c.accel_dps2 * dt, min(c.accel_dps2 * dt, v - self.v_cmd[axis]))
            out[axis] = self.v_cmd[axis] + dv
        return out
