"""Byte-accurate simulated pan-tilt boards: a Pololu Maestro and a line-protocol microcontroller.

Each device eats the bytes a host writes (:meth:`SimDevice.feed`) and returns the bytes it would
answer, with the board's own pulse dynamics (Maestro speed/acceleration in its units and 10 ms
update period; the line firmware's ``S``/``A`` limits in 1 ms steps) evaluated at ``clock()``.
They are reached through pyserial (``sim://maestro``, ``sim://line``; see ``pantilt.sim.protocol_sim``)
or on a pty (``pantilt.sim.pty``), and can inject the faults a real link has: no reply, garbled replies, a
missing banner, an unplug after N commands.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from posedetector.pantilt import line as lp
from posedetector.pantilt import maestro as mp
from posedetector.pantilt.dynamics import Slew


class SimClock:
    """Simulated time in s, set by whoever owns the simulation (the synthetic camera, a test)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def set(self, t: float) -> None:
        self.t = float(t)

    def advance(self, dt: float) -> None:
        self.t += float(dt)


@dataclass
class Faults:
    """Fault injection; ``*_after`` count complete commands received (0: never)."""

    mute: bool = False
    garble: bool = False
    banner: bool = True
    mute_after: int = 0
    garble_after: int = 0
    unplug_after: int = 0


class SimDevice:
    """Common plumbing: the clock, logs of the bytes in and out, fault injection, unplugging."""

    kind = "device"

    def __init__(self, clock: Callable[[], float] | None = None, faults: Faults | None = None) -> None:
        self._clock: Callable[[], float] = clock or time.monotonic
        self.faults = faults or Faults()
        self.rx = bytearray()
        """Every byte the host sent, for tests to compare with published vectors."""
        self.tx = bytearray()
        self.commands = 0
        self.unplugged = False

    @property
    def clock(self) -> Callable[[], float]:
        """Where the device's time (s) comes from; assigning a new clock keeps the device's state."""
        return self._clock

    @clock.setter
    def clock(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._sync_time()

    def _sync_time(self) -> None:
        """Restart the dynamics' time base at the clock's present."""

    def on_open(self) -> bytes:
        """What the device sends when the host opens the port (a banner after the reset)."""
        return b""

    def reset(self) -> None:
        """Power-cycle (the port closed and the board rebooted)."""

    def feed(self, data: bytes) -> bytes:
        self.rx += data
        out = bytearray()
        for b in data:
            out += self._byte(b)
        return self._emit(bytes(out))

    def _counted(self) -> None:
        self.commands += 1
        f = self.faults
        if f.unplug_after and self.commands >= f.unplug_after:
            self.unplugged = True
        if f.mute_after and self.commands >= f.mute_after:
            f.mute = True
        if f.garble_after and self.commands >= f.garble_after:
            f.garble = True

    def _emit(self, out: bytes) -> bytes:
        if not out or self.faults.mute:
            return b""
        if self.faults.garble:
            out = self._garbled(out)
        self.tx += out
        return out

    def _garbled(self, out: bytes) -> bytes:
        return bytes((b ^ 0xA5) | 0x80 for b in out) + b"\xff"

    def _byte(self, b: int) -> bytes:
        raise NotImplementedError

    def pulses_us(self) -> list[float]:
        """The pulse each channel is sending now (µs, 0 = off)."""
        raise NotImplementedError


@dataclass
class _MaestroChannel:
    target: int = 0
    """quarter-µs; 0 = pulses off."""
    slew: Slew = field(default_factory=lambda: Slew(tick_s=0.01))
    speed: int = 0
    accel: int = 0
    min_q: int = 3968
    max_q: int = 8000
    home_q: int = 0


class SimMaestro(SimDevice):
    """A Micro Maestro 6 (or more channels) with its factory settings: 992-2000 µs, home = off."""

    kind = "maestro"
    _ARGS = {mp.SET_TARGET: 3, mp.SET_SPEED: 3, mp.SET_ACCEL: 3, mp.GET_POSITION: 1, mp.GET_MOVING: 0}
    _ARGS |= {mp.GET_ERRORS: 0, mp.GO_HOME: 0}

    def __init__(self, channels: int = 6, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.channels = [_MaestroChannel() for _ in range(channels)]
        self.errors = 0
        self._cmd: int | None = None
        self._args: list[int] = []
        self._t = self.clock()
        self._ticks = 0

    def reset(self) -> None:
        self.channels = [_MaestroChannel() for _ in self.channels]
        self.errors = 0
        self._cmd, self._args = None, []
        self._sync_time()

    def _sync_time(self) -> None:
        self._t = self.clock()

    def _advance(self) -> None:
        # The Maestro updates its pulses every 10 ms: step whole ticks since the last look.
        now = self.clock()
        due = int((now - self._t) / 0.01 + 1e-9)
        if due <= 0:
            return
        self._t += due * 0.01
        for ch in self.channels:
            if ch.target == 0:
                continue
            s = ch.slew
            s.rate, s.accel = ch.speed * 100.0, ch.accel * 1250.0
            if s.pos == ch.target and s.vel == 0:
                continue
            for _ in range(min(due, 100_000)):
                s.advance(ch.target, 0.01)
                if s.pos == ch.target and s.vel == 0:
                    break

    def _byte(self, b: int) -> bytes:
        if b & 0x80:
            if self._cmd is not None:
                self.errors |= 1 << 4  # a command byte interrupted an unfinished command
            self._cmd, self._args = None, []
            if b not in self._ARGS:
                self.errors |= 1 << 4
                return b""
            self._cmd = b
        elif self._cmd is None:
            self.errors |= 1 << 4  # a data byte with no command
            return b""
        else:
            self._args.append(b)
        if len(self._args) < self._ARGS[self._cmd]:
            return b""
        cmd, args = self._cmd, self._args
        self._cmd, self._args = None, []
        self._advance()
        self._counted()
        return self._execute(cmd, args)

    def _execute(self, cmd: int, args: list[int]) -> bytes:
        if cmd in (mp.SET_TARGET, mp.SET_SPEED, mp.SET_ACCEL, mp.GET_POSITION) and args[0] >= len(
            self.channels
        ):
            self.errors |= 1 << 4
            return b""
        if cmd == mp.SET_TARGET:
            ch, v = self.channels[args[0]], args[1] | args[2] << 7
            self._set_target(ch, v)
        elif cmd == mp.SET_SPEED:
            self.channels[args[0]].speed = args[1] | args[2] << 7
        elif cmd == mp.SET_ACCEL:
            self.channels[args[0]].accel = min(args[1] | args[2] << 7, 255)
        elif cmd == mp.GET_POSITION:
            ch = self.channels[args[0]]
            q = round(ch.slew.pos) if ch.target else 0
            return bytes([q & 0xFF, q >> 8 & 0xFF])
        elif cmd == mp.GET_MOVING:
            return bytes([int(any(c.target and c.slew.pos != c.target for c in self.channels))])
        elif cmd == mp.GET_ERRORS:
            e, self.errors = self.errors, 0
            return bytes([e & 0xFF, e >> 8 & 0xFF])
        elif cmd == mp.GO_HOME:
            for ch in self.channels:
                self._set_target(ch, ch.home_q)
        return b""

    @staticmethod
    def _set_target(ch: _MaestroChannel, v: int) -> None:
        if v == 0:
            ch.target = 0
            ch.slew.vel = 0.0
            return
        v = min(max(v, ch.min_q), ch.max_q)
        if ch.target == 0 or (ch.speed == 0 and ch.accel == 0):
            # From "off" there is no previous pulse to slew from, and without limits there is no slew.
            ch.slew.pos, ch.slew.vel = float(v), 0.0
        ch.target = v

    def pulses_us(self) -> list[float]:
        self._advance()
        return [round(c.slew.pos) / 4.0 if c.target else 0.0 for c in self.channels]


@dataclass
class _LineAxis:
    target: int = 0
    slew: Slew = field(default_factory=lambda: Slew(tick_s=0.001))


class SimLine(SimDevice):
    """A board running the line-protocol reference firmware (``firmware/``), reply for reply."""

    kind = "line"
    FIRMWARE = "ptsim"
    VERSION = "1.0.0"
    HOME_US = 1500

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._boot()

    def _boot(self) -> None:
        self.axes = [_LineAxis(), _LineAxis()]
        self._buf = bytearray()
        self._overflow = False
        self._sync_time()

    def reset(self) -> None:
        self._boot()

    def _sync_time(self) -> None:
        self._t_ms = int(self.clock() * 1000)

    @property
    def banner(self) -> bytes:
        return f"{lp.BANNER_PREFIX} {lp.PROTOCOL_VERSION} {self.FIRMWARE} {self.VERSION}\r\n".encode()

    def on_open(self) -> bytes:
        return self._emit(self.banner) if self.faults.banner else b""

    def _advance(self) -> None:
        now_ms = int(self.clock() * 1000)
        due = now_ms - self._t_ms
        if due <= 0:
            return
        self._t_ms = now_ms
        for ax in self.axes:
            if ax.target:
                ax.slew.advance(ax.target, due * 0.001)

    def _byte(self, b: int) -> bytes:
        if b == ord("\r"):
            return b""
        if b != ord("\n"):
            if len(self._buf) >= lp.MAX_LINE:
                self._overflow = True
            else:
                self._buf.append(b)
            return b""
        text, overflow = self._buf.decode("ascii", "replace"), self._overflow
        self._buf, self._overflow = bytearray(), False
        if not text.strip() and not overflow:
            return b""
        self._advance()
        self._counted()
        return (self._handle(text, overflow) + "\r\n").encode("ascii")

    def _handle(self, text: str, overflow: bool) -> str:
        if overflow:
            return "ERR 4 line too long"
        parts = text.split()
        cmd, args = parts[0], parts[1:]
        if cmd == "HELLO" and not args:
            return self.banner.decode().strip() if self.faults.banner else "ERR 1 unknown command"
        if cmd == "?" and not args:
            return "POS " + " ".join(str(self._pulse(ax)) for ax in self.axes)
        if cmd in ("H", "R") and not args:
            for ax in self.axes:
                self._set_target(ax, self.HOME_US if cmd == "H" else 0)
            return "OK"
        if cmd in ("T", "S", "A"):
            values = _ints(args)
            if values is None or len(values) != 2:
                return "ERR 2 bad arguments"
            if cmd == "T":
                if any(v != 0 and not lp.PULSE_RANGE_US[0] <= v <= lp.PULSE_RANGE_US[1] for v in values):
                    return "ERR 3 out of range"
                for ax, v in zip(self.axes, values, strict=True):
                    self._set_target(ax, v)
            else:
                if any(not 0 <= v <= 65535 for v in values):
                    return "ERR 3 out of range"
                for ax, v in zip(self.axes, values, strict=True):
                    if cmd == "S":
                        ax.slew.rate = float(v)
                    else:
                        ax.slew.accel = float(v)
            return "OK"
        if cmd in ("HELLO", "?", "H", "R"):
            return "ERR 2 bad arguments"
        return "ERR 1 unknown command"

    @staticmethod
    def _pulse(ax: _LineAxis) -> int:
        return int(ax.slew.pos + 0.5) if ax.target else 0

    @staticmethod
    def _set_target(ax: _LineAxis, v: int) -> None:
        if v and (not ax.target or (ax.slew.rate == 0 and ax.slew.accel == 0)):
            ax.slew.pos, ax.slew.vel = float(v), 0.0
        if not v:
            ax.slew.vel = 0.0
        ax.target = v

    def pulses_us(self) -> list[float]:
        self._advance()
        return [float(self._pulse(ax)) for ax in self.axes]


def _ints(args: list[str]) -> list[int] | None:
    out = []
    for a in args:
        if not (a.isdigit() and len(a) <= 6):
            return None
        out.append(int(a))
    return out


DEVICES: dict[str, type[SimDevice]] = {"maestro": SimMaestro, "line": SimLine}


def make_device(kind: str, **kwargs: object) -> SimDevice:
    try:
        cls = DEVICES[kind]
    except KeyError:
        raise ValueError(f"unknown simulated device {kind!r}: use {', '.join(DEVICES)}") from None
    return cls(**kwargs)
