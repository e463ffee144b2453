"""Pololu Maestro compact protocol: byte encoders and decoders, and the :class:`MaestroPanTilt` driver.

Data bytes carry 7 bits (``lo = v & 0x7F, hi = (v >> 7) & 0x7F``); targets are in quarter-µs, so
1500 µs → 6000 → ``84 ch 70 2E``. Replies are 8-bit little-endian. Put the Maestro in
"USB Dual Port" mode and use its command port (``/dev/ttyACM0``); the baud rate is then ignored.
"""

from __future__ import annotations

from posedetector.pantilt.base import Capabilities, PanTilt
from posedetector.pantilt.errors import DeviceReportedError, NoReplyError, ProtocolError

SET_TARGET = 0x84
SET_SPEED = 0x87
SET_ACCEL = 0x89
GET_POSITION = 0x90
GET_MOVING = 0x93
GET_ERRORS = 0xA1
GO_HOME = 0xA2

ERROR_BITS: dict[int, str] = {
    0: "serial signal error",
    1: "serial overrun error",
    2: "serial buffer full",
    3: "serial CRC error",
    4: "serial protocol error",
    5: "serial timeout",
    6: "script stack error",
    7: "script call stack error",
    8: "script program counter error",
}

PLAUSIBLE_QUARTER_US = (4 * 400, 4 * 2700)
"""A position reply outside this (and not 0) is garbage, not a servo pulse."""


def _14bit(value: int) -> bytes:
    if not 0 <= value < 1 << 14:
        raise ValueError(f"Maestro data value {value} does not fit in 14 bits")
    return bytes([value & 0x7F, (value >> 7) & 0x7F])


def _channel(channel: int) -> int:
    if not 0 <= channel <= 23:
        raise ValueError(f"Maestro channel {channel} is out of range (0..23)")
    return channel


def set_target(channel: int, quarter_us: int) -> bytes:
    """``84 ch lo hi``: target in quarter-µs; 0 stops the pulses."""
    return bytes([SET_TARGET, _channel(channel)]) + _14bit(quarter_us)


def set_target_us(channel: int, us: float) -> bytes:
    return set_target(channel, round(us * 4))


def set_speed(channel: int, units: int) -> bytes:
    """``87 ch lo hi``: speed limit in (0.25 µs)/(10 ms); 0 is unlimited."""
    return bytes([SET_SPEED, _channel(channel)]) + _14bit(units)


def set_accel(channel: int, units: int) -> bytes:
    """``89 ch lo hi``: acceleration limit in (0.25 µs)/(10 ms)/(80 ms), 0..255; 0 is unlimited."""
    if not 0 <= units <= 255:
        raise ValueError(f"Maestro acceleration {units} is out of range (0..255)")
    return bytes([SET_ACCEL, _channel(channel)]) + _14bit(units)


def get_position(channel: int) -> bytes:
    """``90 ch``; the reply is the pulse being sent (after speed/accel limits), 2 bytes LE, quarter-µs."""
    return bytes([GET_POSITION, _channel(channel)])


def get_moving_state() -> bytes:
    return bytes([GET_MOVING])


def get_errors() -> bytes:
    """``A1``; the reply is the error bits, 2 bytes LE (reading clears them)."""
    return bytes([GET_ERRORS])


def go_home() -> bytes:
    """``A2``: every channel to its configured home (by default: pulses off)."""
    return bytes([GO_HOME])


def decode_u16(reply: bytes) -> int:
    if len(reply) != 2:
        raise ValueError(f"expected a 2-byte reply, got {len(reply)}")
    return reply[0] | reply[1] << 8


def speed_units(us_per_s: float) -> int:
    """µs/s → Maestro speed units (0.25 µs per 10 ms), at least 1 unless unlimited (0)."""
    if us_per_s <= 0:
        return 0
    return min(max(1, round(us_per_s * 4 * 0.01)), (1 << 14) - 1)


def accel_units(us_per_s2: float) -> int:
    """µs/s² → Maestro acceleration units (0.25 µs per 10 ms per 80 ms), 1..255 unless unlimited (0)."""
    if us_per_s2 <= 0:
        return 0
    return min(max(1, round(us_per_s2 * 4 * 0.01 * 0.08)), 255)


def describe_errors(bits: int) -> str:
    names = [name for b, name in ERROR_BITS.items() if bits & (1 << b)]
    unknown = bits & ~((1 << len(ERROR_BITS)) - 1)
    if unknown:
        names.append(f"unknown bits 0x{unknown:04x}")
    return ", ".join(names)


class MaestroPanTilt(PanTilt):
    """A Pololu Maestro (Micro 6, Mini 12/18/24) driving the pan and tilt servos."""

    protocol = "maestro"
    capabilities = Capabilities(
        reads_position=True, hw_rate_limit=True, hw_accel_limit=True, relax=True, device_home=True
    )
    default_baud = 9600
    quantum_us = 0.25

    def _handshake(self) -> None:
        try:
            self._ask(get_errors(), 2, "get errors")
        except NoReplyError:
            raise NoReplyError(
                f"no reply from a Maestro on {self.url}: is it in USB Dual Port mode, is this its command "
                "port (the first ttyACM of the pair), and is --protocol right?"
            ) from None
        # Errors latched before we connected (e.g. from another program) are not ours: reading cleared them.

    def _ask(self, request: bytes, n: int, what: str) -> bytes:
        self._write(request)
        reply = self._read(n)
        if len(reply) < n:
            raise NoReplyError(
                f"no reply from the Maestro on {self.url} to {what} "
                f"(got {len(reply)} of {n} bytes within {self.timeout_s:g} s)"
            )
        if self._pending():
            extra = self._read(self._pending())
            raise ProtocolError(
                f"garbled reply from the Maestro on {self.url} to {what}: {reply.hex(' ')} then "
                f"{extra[:16].hex(' ')}"
            )
        return reply

    def _send_targets_us(self, pan_us: float, tilt_us: float) -> None:
        self._write(set_target_us(self.pan.channel, pan_us) + set_target_us(self.tilt.channel, tilt_us))

    def _read_one(self, channel: int) -> float | None:
        reply = self._ask(get_position(channel), 2, f"get position of channel {channel}")
        q = decode_u16(reply)
        if q == 0:
            return None
        lo, hi = PLAUSIBLE_QUARTER_US
        if not lo <= q <= hi:
            raise ProtocolError(
                f"garbled reply from the Maestro on {self.url}: channel {channel} position {q / 4:g} µs "
                f"(bytes {reply.hex(' ')})"
            )
        return q / 4.0

    def _read_us(self) -> tuple[float | None, float | None]:
        return self._read_one(self.pan.channel), self._read_one(self.tilt.channel)

    def _relax(self) -> None:
        self._write(set_target(self.pan.channel, 0) + set_target(self.tilt.channel, 0))

    def _set_limits_us(self, rate_us_s: tuple[float, float], accel_us_s2: tuple[float, float]) -> None:
        out = b""
        for ch, r, a in zip((self.pan.channel, self.tilt.channel), rate_us_s, accel_us_s2, strict=True):
            out += set_speed(ch, speed_units(r)) + set_accel(ch, accel_units(a))
        self._write(out)

    def device_home(self) -> None:
        self._write(go_home())

    def check(self) -> None:
        bits = decode_u16(self._ask(get_errors(), 2, "get errors"))
        if bits:
            raise DeviceReportedError(
                f"the Maestro on {self.url} reports: {describe_errors(bits)} (0x{bits:04x})"
            )
