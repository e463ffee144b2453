"""Pan-tilt protocols byte for byte: published Maestro vectors, the line protocol, calibration limits,
and the drivers talking to the simulated boards through pyserial (real bytes, real parsing)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import serial

from posedetector.pantilt import AxisCalibration, LinePanTilt, MaestroPanTilt, MotionLimits, make_driver
from posedetector.pantilt import line as lp
from posedetector.pantilt import maestro as mp
from posedetector.pantilt.errors import (
    DeviceDisconnectedError,
    DeviceReportedError,
    NoBannerError,
    NoReplyError,
    PanTiltConfigError,
    PortNotFoundError,
    ProtocolError,
)
from posedetector.pantilt.sim.device import SimClock


@pytest.mark.parametrize(("us", "data"), [(1500, "70 2e"), (1000, "20 1f"), (2000, "40 3e"), (500, "50 0f")])
def test_maestro_set_target_vectors(us: int, data: str) -> None:
    assert mp.set_target_us(3, us).hex(" ") == f"84 03 {data}"


def test_maestro_other_commands() -> None:
    assert mp.set_speed(1, 40).hex(" ") == "87 01 28 00"
    assert mp.set_accel(0, 255).hex(" ") == "89 00 7f 01"
    assert mp.get_position(5).hex(" ") == "90 05"
    assert mp.get_errors() == b"\xa1" and mp.go_home() == b"\xa2"
    assert mp.decode_u16(b"\x70\x17") == 6000
    assert mp.speed_units(1000.0) == 40  # 1000 µs/s = 4000 q/s = 40 q per 10 ms
    assert mp.accel_units(0) == 0 and mp.accel_units(1e9) == 255
    with pytest.raises(ValueError):
        mp.set_target(0, 1 << 14)
    with pytest.raises(ValueError):
        mp.set_accel(0, 256)
    assert "serial protocol error" in mp.describe_errors(0x0010)


def test_line_protocol_encoding_and_parsing() -> None:
    assert lp.encode_targets(1500, 1400) == b"T 1500 1400\n"
    assert lp.encode_targets(0, 0) == b"T 0 0\n"
    with pytest.raises(ValueError):
        lp.encode_targets(2600, 1500)
    assert lp.encode_limits("S", 500.4, 0) == b"S 500 0\n"
    # a tiny positive limit is still a limit: 0 would tell the board "unlimited"
    assert lp.encode_limits("A", 0.3, 0.0) == b"A 1 0\n"
    assert lp.encode_limits("S", 70000, -5) == b"S 65535 0\n"
    assert lp.parse_position("POS 1500 0") == (1500, 0)
    assert lp.parse_error("ERR 3 out of range") == (3, "out of range")
    assert lp.parse_error("OK") is None
    b = lp.parse_banner("PANTILT 1 ptref 1.0.0\r\n")
    assert b is not None and (b.protocol_version, b.firmware, b.version) == (1, "ptref", "1.0.0")
    assert lp.parse_banner("hello") is None


def test_calibration_maps_and_never_leaves_limits() -> None:
    ax = AxisCalibration(
        channel=0, us_min=900, us_centre=1450, us_max=2100, min_deg=-40, max_deg=60, name="pan"
    )
    assert ax.deg_to_us(0) == 1450
    assert ax.deg_to_us(90) == pytest.approx(ax.deg_to_us(60))  # clamped to the soft limit
    assert ax.us_to_deg(ax.deg_to_us(30.0)) == pytest.approx(30.0)
    assert ax.us_to_deg(ax.deg_to_us(-30.0)) == pytest.approx(-30.0)
    inv = AxisCalibration(channel=0, invert=True)
    assert inv.deg_to_us(45) == pytest.approx(1250) and inv.us_to_deg(1250) == pytest.approx(45)
    lo, hi = ax.pulse_range_us
    rng = np.random.default_rng(0)
    for deg in [*rng.uniform(-1e6, 1e6, 200), math.inf, -math.inf, 1e308, -1e308]:
        for q in (0.0, 0.25, 1.0):
            assert lo <= ax.deg_to_us(float(deg), q) <= hi
    with pytest.raises(ValueError):
        ax.deg_to_us(math.nan)
    for bad in (
        {"us_min": 1600},
        {"us_max": 3000},
        {"min_deg": 10, "max_deg": 5},
        {"home_deg": 95},
        {"channel": 30},
    ):
        with pytest.raises(PanTiltConfigError):
            AxisCalibration(channel=bad.pop("channel", 0), **bad)


def test_maestro_driver_bytes_through_pyserial() -> None:
    with MaestroPanTilt("sim://maestro") as d:
        sim = d.simulator
        assert bytes(sim.rx) == b"\xa1"  # the handshake asks for the error bits
        sim.rx.clear()
        d.move(0.0, 0.0)
        assert sim.rx.hex(" ") == "84 00 70 2e 84 01 70 2e"
        sim.rx.clear()
        assert d.position() == (0.0, 0.0)
        assert sim.rx.hex(" ") == "90 00 90 01"
        sim.rx.clear()
        d.move(1e9, -1e9)  # asks for the impossible: gets the soft limits, 2000 and 1000 µs
        assert sim.rx.hex(" ") == "84 00 40 3e 84 01 20 1f"
        assert sim.pulses_us()[:2] == [2000.0, 1000.0]
        sim.rx.clear()
        d.relax()
        assert sim.rx.hex(" ") == "84 00 00 00 84 01 00 00"
        assert d.position() == (None, None)
        sim.rx.clear()
        d.set_motion_limits(MotionLimits(90.0, 400.0))
        # 90 deg/s * 500/90 µs/deg = 500 µs/s -> 20 units; 400 deg/s² -> 2222 µs/s² -> 7 units
        assert sim.rx.hex(" ") == "87 00 14 00 89 00 07 00 87 01 14 00 89 01 07 00"
        sim.rx.clear()
        d.device_home()
        assert bytes(sim.rx) == b"\xa2"
        d.check()


def test_maestro_sim_speed_limit_in_its_units() -> None:
    clock = SimClock()
    with MaestroPanTilt("sim://maestro") as d:
        d.simulator.clock = clock
        d.move(0.0, 0.0)
        d._write(mp.set_speed(0, 40))  # 40 q/10 ms = 1000 µs/s
        d.move(90.0, 0.0)  # 1500 -> 2000 µs
        clock.advance(0.25)
        pan_us = d.pan.deg_to_us(d.position()[0])
        assert pan_us == pytest.approx(1750.0, abs=0.5)
        clock.advance(0.3)
        assert d.position()[0] == pytest.approx(90.0)


def test_maestro_sim_reports_protocol_errors() -> None:
    with MaestroPanTilt("sim://maestro") as d:
        d._write(b"\x84\x00\x70")  # truncated, then a new command byte
        d._write(b"\x84\x00\x70\x2e")
        with pytest.raises(DeviceReportedError, match="serial protocol error"):
            d.check()
        d.check()  # reading cleared the bits


def test_line_driver_bytes_and_replies() -> None:
    with LinePanTilt("sim://line") as d:
        sim = d.simulator
        assert d.banner is not None and d.banner.protocol_version == 1
        sim.rx.clear()
        d.move(0.0, 0.0)
        assert bytes(sim.rx) == b"T 1500 1500\n"
        assert d.position() == (0.0, 0.0)
        d.move(-1e9, 1e9)
        assert sim.pulses_us() == [1000.0, 2000.0]
        sim.rx.clear()
        d.relax()
        assert bytes(sim.rx) == b"R\n" and d.position() == (None, None)
        sim.rx.clear()
        d.set_motion_limits(MotionLimits(90.0, 400.0))
        assert bytes(sim.rx) == b"S 500 500\nA 2222 2222\n"
        with pytest.raises(DeviceReportedError, match="ERR 1"):
            d._expect_ok(b"JUMP\n")
        with pytest.raises(DeviceReportedError, match="ERR 3"):
            d._expect_ok(b"T 3000 1500\n")
        with pytest.raises(DeviceReportedError, match="ERR 4"):
            d._expect_ok(b"T " + b"1" * 80 + b"\n")


def test_line_sim_slew_limits() -> None:
    clock = SimClock()
    with LinePanTilt("sim://line") as d:
        d.simulator.clock = clock
        d.move(0.0, 0.0)
        d._expect_ok(b"S 1000 0\n")
        d._expect_ok(b"T 2000 1500\n")
        clock.advance(0.2)
        assert d._read_us()[0] == pytest.approx(1700.0, abs=1)
        d._expect_ok(b"A 2000 0\n")
        d._expect_ok(b"T 1500 1500\n")  # reverses: the acceleration limit brakes first
        clock.advance(0.1)
        assert d._read_us()[0] > 1700.0


@pytest.mark.parametrize(
    ("url", "protocol", "error", "text"),
    [
        ("/dev/ttyNOPE0", "maestro", PortNotFoundError, "not found"),
        ("nope://x", "line", PanTiltConfigError, "unknown pan-tilt URL"),
        ("sim://maestro?mute=1", "maestro", NoReplyError, "USB Dual Port"),
        ("sim://line?banner=0", "line", NoBannerError, "no banner"),
        ("sim://line?garble=1", "line", NoBannerError, "wrong baud rate"),
        ("sim://line", "maestro", PanTiltConfigError, "does not match"),
    ],
)
def test_open_faults_are_one_line_errors(url: str, protocol: str, error: type, text: str) -> None:
    waits = {"banner_wait_s": 0.1, "hello_wait_s": 0.1} if protocol == "line" else {}
    with pytest.raises(error, match=text) as info:
        d = make_driver(protocol, url, timeout_s=0.05, **waits)
        try:
            d.open()
        finally:
            assert not d.is_open
    assert "\n" not in str(info.value)


def test_faults_mid_run() -> None:
    with MaestroPanTilt("sim://maestro?garble_after=4", timeout_s=0.05) as d:
        d.position()
        with pytest.raises(ProtocolError, match="garbled"):
            d.position()
    with (
        LinePanTilt("sim://line?garble_after=2", timeout_s=0.05) as d,
        pytest.raises(ProtocolError, match="garb"),
    ):
        d.position()
    with (
        LinePanTilt("sim://line?mute_after=2", timeout_s=0.05) as d,
        pytest.raises(NoReplyError, match="no reply"),
    ):
        d.position()
    with MaestroPanTilt("sim://maestro?unplug_after=4", timeout_s=0.05) as d:
        d.move(0, 0)
        with pytest.raises(DeviceDisconnectedError, match="disconnected") as info:
            d.position()
        assert not info.value.link_ok


def test_sim_url_is_a_plain_pyserial_port() -> None:
    import posedetector.pantilt  # noqa: F401  (registers sim://)

    port = serial.serial_for_url("sim://line", timeout=0.1)
    assert port.readline() == b"PANTILT 1 ptsim 1.0.0\r\n"
    port.write(b"?\n")
    assert port.readline() == b"POS 0 0\r\n"
    port.close()
    with pytest.raises(serial.SerialException, match="unknown option"):
        serial.serial_for_url("sim://line?colour=red")
