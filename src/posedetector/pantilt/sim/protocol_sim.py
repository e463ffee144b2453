"""pyserial URL handler for the in-process simulated boards: ``sim://maestro`` and ``sim://line``.

Options as a query string: ``channels=N`` (Maestro), ``banner=0`` (a line device that never
announces itself), ``mute=1``, ``garble=1``, ``mute_after=N``, ``garble_after=N``,
``unplug_after=N`` (counted in commands). ``serial_for_url("sim://maestro")`` works once
``posedetector.pantilt`` is imported (it registers the package with pyserial).
"""

from __future__ import annotations

import time
import urllib.parse
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from posedetector.pantilt.sim.device import Faults, SimDevice, make_device

_INT_OPTIONS = ("channels", "mute_after", "garble_after", "unplug_after")
_BOOL_OPTIONS = ("mute", "garble", "banner")


def parse_sim_url(url: str) -> tuple[str, dict[str, Any], Faults]:
    """``sim://KIND?opt=v&...`` → (kind, device kwargs, faults); raises SerialException on a bad URL."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "sim" or not parts.netloc:
        raise SerialException(f"expected sim://maestro or sim://line, got {url!r}")
    kwargs: dict[str, Any] = {}
    faults = Faults()
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        value = values[-1]
        try:
            if key in _INT_OPTIONS:
                n = int(value)
                if key == "channels":
                    kwargs["channels"] = n
                else:
                    setattr(faults, key, n)
            elif key in _BOOL_OPTIONS:
                setattr(faults, key, value.lower() not in ("0", "false", "no", "off"))
            else:
                raise SerialException(f"unknown option {key!r} in {url!r}")
        except ValueError:
            raise SerialException(f"bad value {value!r} for {key} in {url!r}") from None
    return parts.netloc.lower(), kwargs, faults


class Serial(SerialBase):
    """A pyserial port whose other end is a :class:`~posedetector.pantilt.sim.device.SimDevice` here.

    Replies are ready as soon as a command is written; reads wait (wall clock) up to the timeout
    only when the device stays silent, as a real port would.
    """

    def __init__(self, *args: Any, device: SimDevice | None = None, **kwargs: Any) -> None:
        self.device: SimDevice | None = device
        self._rxbuf = bytearray()
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.device is None:
            kind, kwargs, faults = parse_sim_url(self._port)
            try:
                self.device = make_device(kind, faults=faults, **kwargs)
            except (ValueError, TypeError) as e:
                raise SerialException(str(e)) from None
        self.is_open = True
        self._rxbuf = bytearray(self.device.on_open())

    def close(self) -> None:
        self.is_open = False
        super().close()

    def _reconfigure_port(self) -> None:
        pass

    def _check(self) -> SimDevice:
        if not self.is_open or self.device is None:
            raise PortNotOpenError()
        if self.device.unplugged:
            raise SerialException("read failed: [Errno 5] Input/output error (simulated unplug)")
        return self.device

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rxbuf)

    def read(self, size: int = 1) -> bytes:
        self._check()
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        while len(self._rxbuf) < size:
            if deadline is not None and time.monotonic() >= deadline:
                break
            time.sleep(0.001)
            self._check()
        out, self._rxbuf = bytes(self._rxbuf[:size]), self._rxbuf[size:]
        return out

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        self._check()
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        while True:
            i = self._rxbuf.find(expected)
            if i >= 0:
                n = i + len(expected)
                break
            if size is not None and len(self._rxbuf) >= size:
                n = size
                break
            if deadline is not None and time.monotonic() >= deadline:
                n = len(self._rxbuf)
                break
            time.sleep(0.001)
            self._check()
        if size is not None:
            n = min(n, size)
        out, self._rxbuf = bytes(self._rxbuf[:n]), self._rxbuf[n:]
        return out

    def write(self, data: bytes) -> int:
        device = self._check()
        data = bytes(data)
        reply = device.feed(data)
        if device.unplugged:
            raise SerialException("write failed: [Errno 5] Input/output error (simulated unplug)")
        self._rxbuf += reply
        return len(data)

    def reset_input_buffer(self) -> None:
        self._check()
        self._rxbuf.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    def _update_dtr_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
