"""Servo dynamics shared by the simulated devices, the simulated camera mount and the controller's model.

Two stages, as on real hardware: the *board* slews the pulse toward the target under its rate
and acceleration limits (what a Maestro's speed/acceleration settings do, and what its
"get position" reports); the *servo* horn then follows the pulse with a first-order lag and
its own top speed. Units are whatever the caller uses consistently (µs or deg, per second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def slew_step(
    pos: float, vel: float, target: float, rate: float, accel: float, dt: float
) -> tuple[float, float]:
    """Advance (position, signed velocity) toward ``target`` by ``dt`` s; rate/accel of 0 are unlimited.

    With an acceleration limit the speed also respects the braking distance, so the motion stops
    at the target instead of overshooting it.
    """
    d = target - pos
    if d == 0.0 and vel == 0.0:
        return pos, 0.0
    if rate <= 0 and accel <= 0:
        return target, 0.0
    if accel <= 0:
        step = min(abs(d), rate * dt)
        return pos + math.copysign(step, d), math.copysign(step / dt, d) if dt > 0 else 0.0
    v_cap = math.sqrt(2.0 * accel * abs(d))
    if rate > 0:
        v_cap = min(v_cap, rate)
    v_des = math.copysign(v_cap, d)
    dv = max(-accel * dt, min(accel * dt, v_des - vel))
    vel += dv
    new = pos + vel * dt
    if (target - new) * d <= 0.0:
        # Reached or crossed the target within this step: stop on it.
        return target, 0.0
    return new, vel


@dataclass
class Slew:
    """A rate- and acceleration-limited follower (the board's pulse generator), stepped in ``tick_s``."""

    rate: float = 0.0
    accel: float = 0.0
    pos: float = 0.0
    vel: float = 0.0
    tick_s: float = 0.001

    def advance(self, target: float, dt: float) -> float:
        n = max(1, round(dt / self.tick_s)) if dt > 0 else 0
        h = dt / n if n else 0.0
        for _ in range(n):
            self.pos, self.vel = slew_step(self.pos, self.vel, target, self.rate, self.accel, h)
        return self.pos


@dataclass
class ServoHorn:
    """Servo output shaft: first-order lag ``lag_s`` behind the pulse, top speed ``max_rate`` (0: none)."""

    lag_s: float = 0.05
    max_rate: float = 0.0
    pos: float = 0.0
    tick_s: float = 0.001

    def advance(self, pulse: float, dt: float) -> float:
        n = max(1, round(dt / self.tick_s)) if dt > 0 else 0
        if n == 0:
            return self.pos
        h = dt / n
        k = 1.0 - math.exp(-h / self.lag_s) if self.lag_s > 0 else 1.0
        cap = self.max_rate * h if self.max_rate > 0 else math.inf
        for _ in range(n):
            step = (pulse - self.pos) * k
            self.pos += max(-cap, min(cap, step))
        return self.pos
