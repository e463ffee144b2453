"""Our ASCII line protocol (spec: docs/pantilt.md) and the :class:`LinePanTilt` driver.

115200 8N1, one command per line, one reply line per command; the device announces itself
with ``PANTILT 1 <firmware> <version>`` after a reset. Pulses are whole µs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from posedetector.pantilt.base import Capabilities, PanTilt
from posedetector.pantilt.errors import (
    DeviceReportedError,
    NoBannerError,
    NoReplyError,
    PanTiltConfigError,
    ProtocolError,
)

PROTOCOL_VERSION = 1
BANNER_PREFIX = "PANTILT"
PULSE_RANGE_US = (500, 2500)
"""Pulses a line-protocol device must accept; 0 means "pulses off" for that axis."""
MAX_LINE = 63
ERROR_CODES = {1: "unknown command", 2: "bad arguments", 3: "out of range", 4: "line too long"}


@dataclass(frozen=True)
class Banner:
    protocol_version: int
    firmware: str
    version: str

    def __str__(self) -> str:
        return f"{BANNER_PREFIX} {self.protocol_version} {self.firmware} {self.version}"


def parse_banner(line: str) -> Banner | None:
    """The banner in a line, or None if the line is not one."""
    parts = line.strip().split()
    if len(parts) < 2 or parts[0] != BANNER_PREFIX:
        return None
    try:
        version = int(parts[1])
    except ValueError:
        return None
    return Banner(version, parts[2] if len(parts) > 2 else "?", parts[3] if len(parts) > 3 else "?")


def encode_targets(pan_us: int, tilt_us: int) -> bytes:
    """``T <pan> <tilt>\\n``: both targets in µs (0 turns that axis's pulses off)."""
    for us in (pan_us, tilt_us):
        if us != 0 and not PULSE_RANGE_US[0] <= us <= PULSE_RANGE_US[1]:
            raise ValueError(f"pulse {us} µs is outside {PULSE_RANGE_US[0]}..{PULSE_RANGE_US[1]}")
    return f"T {int(pan_us)} {int(tilt_us)}\n".encode("ascii")


def encode_limits(kind: str, pan: int, tilt: int) -> bytes:
    """``S <pan> <tilt>`` (µs/s) or ``A <pan> <tilt>`` (µs/s²); 0 is unlimited; each 0..65535.

    A positive limit is sent as at least 1, never rounded to 0 (which the board reads as no limit).
    """
    if kind not in ("S", "A"):
        raise ValueError(kind)
    pan, tilt = (min(max(1 if v > 0 else 0, int(round(v))), 65535) for v in (pan, tilt))
    return f"{kind} {pan} {tilt}\n".encode("ascii")


QUERY = b"?\n"
HOME = b"H\n"
RELAX = b"R\n"
HELLO = b"HELLO\n"


def parse_position(line: str) -> tuple[int, int]:
    """``POS <pan> <tilt>`` → (pan µs, tilt µs); raises ValueError on anything else."""
    parts = line.split()
    if len(parts) != 3 or parts[0] != "POS":
        raise ValueError(f"not a POS reply: {line!r}")
    return int(parts[1]), int(parts[2])


def parse_error(line: str) -> tuple[int, str] | None:
    """``ERR <code> <text>`` → (code, text), or None if the line is not an error reply."""
    parts = line.split(maxsplit=2)
    if len(parts) < 2 or parts[0] != "ERR":
        return None
    try:
        code = int(parts[1])
    except ValueError:
        return None
    return code, parts[2] if len(parts) > 2 else ERROR_CODES.get(code, "error")


class LinePanTilt(PanTilt):
    """Any microcontroller running the line protocol (the reference firmware is in ``firmware/``).

    ``banner_wait_s``: how long to listen for the banner after opening (AVR boards reset when the
    port opens and boot for 0.5-2 s); then ``HELLO`` is sent once, for boards that do not reset,
    and ``hello_wait_s`` more is allowed.
    """

    protocol = "line"
    capabilities = Capabilities(
        reads_position=True, hw_rate_limit=True, hw_accel_limit=True, relax=True, device_home=True
    )
    default_baud = 115200
    quantum_us = 1.0

    def __init__(
        self, *args: object, banner_wait_s: float = 2.5, hello_wait_s: float = 1.0, **kwargs: object
    ):
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        for name, axis in (("pan", self.pan), ("tilt", self.tilt)):
            lo, hi = axis.pulse_range_us
            if lo < PULSE_RANGE_US[0] or hi > PULSE_RANGE_US[1]:
                raise PanTiltConfigError(
                    f"{name} pulses reach {lo:.0f}..{hi:.0f} µs, but the line protocol carries "
                    f"{PULSE_RANGE_US[0]}..{PULSE_RANGE_US[1]} µs: narrow --{name}-us or --{name}-limits"
                )
        self.banner_wait_s = banner_wait_s
        self.hello_wait_s = hello_wait_s
        self.banner: Banner | None = None

    def _handshake(self) -> None:
        noise: list[bytes] = []
        banner = self._listen_for_banner(self.banner_wait_s, noise)
        if banner is None:
            self._write(HELLO)
            banner = self._listen_for_banner(self.hello_wait_s, noise)
        if banner is None:
            heard = (
                f"; heard {len(noise)} other line(s), e.g. {noise[0][:32]!r} (wrong baud rate?)"
                if noise
                else ""
            )
            raise NoBannerError(
                f"no banner from {self.url} within {self.banner_wait_s + self.hello_wait_s:g} s{heard}: "
                "is the line-protocol firmware (firmware/) flashed, and is --protocol line right?"
            )
        if banner.protocol_version != PROTOCOL_VERSION:
            raise PanTiltConfigError(
                f"{self.url} speaks line protocol {banner.protocol_version}, this posedetector speaks "
                f"{PROTOCOL_VERSION}: update the firmware or posedetector"
            )
        self.banner = banner
        # Whatever follows the banner (a boot message, a second banner answering our HELLO, late)
        # is not a reply: ask once and skip lines up to the first real answer.
        self._write(QUERY)
        deadline = time.monotonic() + max(1.0, 4 * self.timeout_s)
        while time.monotonic() < deadline:
            raw = self._readline()
            if raw.startswith(b"POS "):
                return
        raise NoReplyError(f"{self.url} sent its banner but did not answer '?'")

    def _listen_for_banner(self, wait_s: float, noise: list[bytes]) -> Banner | None:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            raw = self._readline()
            if not raw:
                continue
            banner = parse_banner(raw.decode("ascii", "replace"))
            if banner is not None:
                return banner
            if raw.strip():
                noise.append(raw)
        return None

    def resync(self) -> None:
        # A bare newline ends a half-written line (the device answers it, or ignores it if empty).
        self._write(b"\n")
        time.sleep(0.05)
        while self._pending():
            self._read(self._pending())

    def _command(self, request: bytes) -> str:
        """Send one command line and return its reply line (stripped); ``ERR`` replies raise."""
        self._write(request)
        raw = self._readline()
        what = request.decode("ascii").strip()
        if not raw.endswith(b"\n"):
            if raw:
                raise ProtocolError(
                    f"garbled reply from {self.url} to {what!r}: {raw[:32]!r} (no end of line)"
                )
            raise NoReplyError(f"no reply from {self.url} to {what!r} within {self.timeout_s:g} s")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise ProtocolError(f"garbled reply from {self.url} to {what!r}: {raw[:32]!r}") from None
        err = parse_error(line)
        if err is not None:
            raise DeviceReportedError(f"{self.url} rejected {what!r}: ERR {err[0]} {err[1]}")
        if parse_banner(line) is not None:
            raise ProtocolError(
                f"{self.url} restarted mid-run (sent its banner instead of a reply to {what!r}): "
                "power dip from the servos, or a reset?"
            )
        return line

    def _expect_ok(self, request: bytes) -> None:
        line = self._command(request)
        if line != "OK":
            raise ProtocolError(
                f"garbled reply from {self.url} to {request.decode().strip()!r}: {line[:32]!r}"
            )

    def _send_targets_us(self, pan_us: float, tilt_us: float) -> None:
        self._expect_ok(encode_targets(round(pan_us), round(tilt_us)))

    def _read_us(self) -> tuple[float | None, float | None]:
        line = self._command(QUERY)
        try:
            pan, tilt = parse_position(line)
        except ValueError:
            raise ProtocolError(f"garbled reply from {self.url} to '?': {line[:32]!r}") from None
        for us in (pan, tilt):
            if us != 0 and not PULSE_RANGE_US[0] <= us <= PULSE_RANGE_US[1]:
                raise ProtocolError(f"garbled reply from {self.url} to '?': {line[:32]!r}")
        return (float(pan) if pan else None), (float(tilt) if tilt else None)

    def _relax(self) -> None:
        self._expect_ok(RELAX)

    def _set_limits_us(self, rate_us_s: tuple[float, float], accel_us_s2: tuple[float, float]) -> None:
        self._expect_ok(encode_limits("S", *rate_us_s))
        self._expect_ok(encode_limits("A", *accel_us_s2))

    def device_home(self) -> None:
        self._expect_ok(HOME)
