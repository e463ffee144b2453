"""The pan-tilt driver interface and the serial transport every protocol shares.

A driver talks to one board over anything :func:`serial.serial_for_url` opens: a port
(``/dev/ttyACM0``, ``COM3``), ``socket://host:port``, or the in-process simulators
(``sim://maestro``, ``sim://line``). All angles pass through the axes' calibration, so no caller
can command a pulse outside the soft limits.
"""

from __future__ import annotations

import abc
import contextlib
import errno
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import serial

from posedetector.pantilt.axes import AxisCalibration, MotionLimits, default_pan, default_tilt
from posedetector.pantilt.errors import (
    DeviceDisconnectedError,
    NoReplyError,
    PanTiltConfigError,
    PanTiltError,
    PortNotFoundError,
    PortPermissionError,
)

SerialFactory = Callable[..., Any]

# The in-process simulators answer to sim://; registering here makes the URL work wherever the
# package is imported (the CLI, tests, a user's script).
if "posedetector.pantilt.sim" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("posedetector.pantilt.sim")


@dataclass(frozen=True)
class Capabilities:
    """What a device can do beyond setting targets."""

    reads_position: bool
    """It reports the pulse it is sending (after its own rate limits)."""
    hw_rate_limit: bool
    """It slews the pulse at a rate we set, so a homing move keeps going after we disconnect."""
    hw_accel_limit: bool
    relax: bool
    """It can stop the pulses (servos go limp)."""
    device_home: bool
    """It has its own "go home" command."""


def open_serial(
    url: str, baudrate: int, timeout_s: float, factory: SerialFactory = serial.serial_for_url
) -> Any:
    """Open ``url`` with pyserial, turning the OS's failures into one-line :class:`PanTiltError` s."""
    local = "://" not in url
    try:
        kwargs: dict[str, Any] = {"baudrate": baudrate, "timeout": timeout_s, "write_timeout": 1.0}
        if local:
            kwargs["exclusive"] = True
        return factory(url, **kwargs)
    except ValueError as e:
        if "protocol" in str(e) and "not known" in str(e):
            raise PanTiltConfigError(
                f"unknown pan-tilt URL {url!r}: use a serial port (/dev/ttyACM0, COM3), "
                "socket://HOST:PORT, sim://maestro or sim://line"
            ) from None
        raise PanTiltConfigError(f"bad pan-tilt port {url!r}: {e}") from None
    except (serial.SerialException, OSError) as e:
        code = getattr(e, "errno", None)
        text = str(e)
        if code == errno.ENOENT or "No such file" in text:
            raise PortNotFoundError(
                f"pan-tilt port {url} not found: is the board plugged in? "
                "(list ports with: python -m serial.tools.list_ports)"
            ) from None
        if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
            raise PortPermissionError(
                f"permission denied opening {url}: add your user to the 'dialout' group "
                "(sudo usermod -aG dialout $USER, then log in again)"
            ) from None
        if code == errno.EBUSY or "Resource temporarily unavailable" in text or "busy" in text.lower():
            raise PortPermissionError(f"pan-tilt port {url} is busy: another program has it open") from None
        raise PanTiltError(f"cannot open pan-tilt port {url}: {text}") from None


class PanTilt(abc.ABC):
    """A two-axis servo pan-tilt unit: angles in deg (pan right +, tilt up +), pulses in µs.

    Use as a context manager, or call :meth:`open` and :meth:`close`. ``move`` clamps every request
    to the axes' soft limits; ``position`` reads back what the board is sending (or the last
    command when the board cannot tell).
    """

    protocol: ClassVar[str]
    capabilities: ClassVar[Capabilities]
    default_baud: ClassVar[int] = 115200
    quantum_us: ClassVar[float] = 1.0
    """Pulse resolution of the protocol (µs)."""

    def __init__(
        self,
        url: str,
        pan: AxisCalibration | None = None,
        tilt: AxisCalibration | None = None,
        *,
        baudrate: int | None = None,
        timeout_s: float = 0.25,
        serial_factory: SerialFactory = serial.serial_for_url,
    ) -> None:
        self.url = url
        self.pan = pan or default_pan()
        self.tilt = tilt or default_tilt()
        if self.pan.channel == self.tilt.channel:
            raise PanTiltConfigError(f"pan and tilt are both on channel {self.pan.channel}")
        self.baudrate = baudrate or self.default_baud
        self.timeout_s = timeout_s
        self._factory = serial_factory
        self._serial: Any = None
        self.commanded_deg: tuple[float, float] | None = None
        """The last angles sent (after clamping and the protocol's rounding), deg."""
        self.last_position_deg: tuple[float | None, float | None] | None = None
        """The last read-back (deg; None for an axis whose pulses are off)."""
        self.relaxed = True

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> PanTilt:
        if self._serial is None:
            self._serial = open_serial(self.url, self.baudrate, self.timeout_s, self._factory)
            try:
                self._handshake()
            except BaseException:
                self._close_port()
                raise
        return self

    def close(self) -> None:
        self._close_port()

    def _close_port(self) -> None:
        s, self._serial = self._serial, None
        if s is not None:
            # Let the last command (a "relax", a "home") leave before the port goes; an unplugged
            # port cannot be flushed or closed cleanly, and is gone either way.
            with contextlib.suppress(Exception):  # termios.error is not an OSError
                s.flush()
            with contextlib.suppress(Exception):
                s.close()

    def __enter__(self) -> PanTilt:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    @property
    def simulator(self) -> Any:
        """The in-process simulated device behind a ``sim://`` URL, else None."""
        return getattr(self._serial, "device", None)

    # -- commands ------------------------------------------------------------------------------
    def move(self, pan_deg: float, tilt_deg: float) -> tuple[float, float]:
        """Command both axes (deg), clamped to the soft limits; returns the angles actually commanded."""
        pan_us = self.pan.deg_to_us(pan_deg, self.quantum_us)
        tilt_us = self.tilt.deg_to_us(tilt_deg, self.quantum_us)
        self._send_targets_us(pan_us, tilt_us)
        self.relaxed = False
        self.commanded_deg = (self.pan.us_to_deg(pan_us), self.tilt.us_to_deg(tilt_us))
        return self.commanded_deg

    def position(self) -> tuple[float | None, float | None]:
        """Read back the angles (deg) the board is sending; None for an axis with its pulses off.

        Without read-back (``capabilities.reads_position`` false) this is the last command.
        """
        if self.capabilities.reads_position:
            pan_us, tilt_us = self._read_us()
            pos = (
                None if pan_us is None else self.pan.us_to_deg(pan_us),
                None if tilt_us is None else self.tilt.us_to_deg(tilt_us),
            )
        elif self.commanded_deg is not None and not self.relaxed:
            pos = self.commanded_deg
        else:
            pos = (None, None)
        self.last_position_deg = pos
        return pos

    def home(self, rate_dps: float | None = None) -> tuple[float, float]:
        """Move to the calibrated home angles; with ``rate_dps`` the board slews there at that rate."""
        if rate_dps and self.capabilities.hw_rate_limit:
            self.set_motion_limits(MotionLimits(rate_dps, 0.0))
        return self.move(self.pan.home_deg, self.tilt.home_deg)

    def relax(self) -> None:
        """Stop the pulses: the servos go limp and hold no position."""
        self._relax()
        self.relaxed = True

    def set_motion_limits(self, limits: MotionLimits) -> None:
        """Hand rate (deg/s) and acceleration (deg/s²) limits to the board, where it can apply them."""
        rate = (limits.rate_dps * self.pan.us_per_deg, limits.rate_dps * self.tilt.us_per_deg)
        accel = (limits.accel_dps2 * self.pan.us_per_deg, limits.accel_dps2 * self.tilt.us_per_deg)
        self._set_limits_us(rate, accel)

    def device_home(self) -> None:
        """The board's own "go home" command (Maestro 0xA2, line protocol ``H``)."""
        raise PanTiltError(f"{self.protocol}: no device home command")

    def resync(self) -> None:  # noqa: B027 (optional hook: most protocols need nothing)
        """After an interrupted exchange: end any half-sent command and drop stale replies."""

    def check(self) -> None:  # noqa: B027 (optional hook: not every board reports errors)
        """Ask the board for its error state; raises :class:`DeviceReportedError` if it has one."""

    # -- protocol hooks --------------------------------------------------------------------------
    @abc.abstractmethod
    def _handshake(self) -> None:
        """Make sure the right kind of device answers (banner, error query)."""

    @abc.abstractmethod
    def _send_targets_us(self, pan_us: float, tilt_us: float) -> None: ...

    @abc.abstractmethod
    def _read_us(self) -> tuple[float | None, float | None]: ...

    @abc.abstractmethod
    def _relax(self) -> None: ...

    @abc.abstractmethod
    def _set_limits_us(self, rate_us_s: tuple[float, float], accel_us_s2: tuple[float, float]) -> None: ...

    # -- byte I/O with the OS's failures mapped ------------------------------------------------
    def _port(self) -> Any:
        if self._serial is None:
            raise PanTiltError(f"pan-tilt on {self.url} is not open")
        return self._serial

    def _write(self, data: bytes) -> None:
        try:
            self._port().write(data)
        except serial.SerialTimeoutException:
            raise NoReplyError(f"pan-tilt on {self.url} stopped accepting data (write timed out)") from None
        except (serial.SerialException, OSError) as e:
            raise self._gone(e) from None

    def _read(self, n: int) -> bytes:
        try:
            return bytes(self._port().read(n))
        except (serial.SerialException, OSError) as e:
            raise self._gone(e) from None

    def _readline(self) -> bytes:
        try:
            return bytes(self._port().read_until(b"\n", 256))
        except (serial.SerialException, OSError) as e:
            raise self._gone(e) from None

    def _pending(self) -> int:
        try:
            return int(self._port().in_waiting)
        except (serial.SerialException, OSError) as e:
            raise self._gone(e) from None

    def _gone(self, e: Exception) -> DeviceDisconnectedError:
        return DeviceDisconnectedError(f"pan-tilt on {self.url} disconnected (unplugged?): {e}")


def finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x
