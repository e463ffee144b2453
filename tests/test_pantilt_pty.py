"""The real serial path end to end: pyserial opens a pty whose other side is a simulated board."""

from __future__ import annotations

import time

import pytest

from posedetector.pantilt import LinePanTilt, MaestroPanTilt
from posedetector.pantilt.errors import DeviceDisconnectedError
from posedetector.pantilt.sim.device import SimLine, SimMaestro
from posedetector.pantilt.sim.pty import PtySimulator


def test_maestro_on_a_pty() -> None:
    dev = SimMaestro()
    with PtySimulator(dev) as sim, MaestroPanTilt(sim.port) as d:
        dev.rx.clear()
        d.move(0.0, 45.0)
        assert d.position() == (0.0, 45.0)
        assert dev.rx.hex(" ") == "84 00 70 2e 84 01 58 36 90 00 90 01"  # 1750 µs = 7000 q = 58 36


def test_line_board_resets_when_the_port_opens() -> None:
    dev = SimLine()
    with PtySimulator(dev) as sim:
        with LinePanTilt(sim.port) as d:
            d.move(30.0, 0.0)
            assert dev.pulses_us() == [1667.0, 1500.0]
        time.sleep(0.05)
        t0 = time.monotonic()
        with LinePanTilt(sim.port) as d:
            assert time.monotonic() - t0 < 1.0
            assert d.position() == (None, None)
        assert sim.opens == 2


def test_unplug_is_a_disconnect() -> None:
    with PtySimulator(SimMaestro()) as sim, MaestroPanTilt(sim.port, timeout_s=0.2) as d:
        d.move(0.0, 0.0)
        sim.unplug()
        with pytest.raises(DeviceDisconnectedError, match="disconnected"):
            d.position()
