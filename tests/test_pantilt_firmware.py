"""The reference firmware (firmware/pantilt_ref) compiled for this machine with g++ and driven over a pty
by the real Python driver: the firmware we ship is the firmware we test. Building is part of the
test: without g++ or make this fails, it does not skip."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from posedetector.pantilt import LinePanTilt, MotionLimits
from posedetector.pantilt.errors import DeviceDisconnectedError
from posedetector.pantilt.sim.device import SimLine
from test_follow_closed_loop import STILL_15, check_converges, run_loop

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"


@pytest.fixture(scope="module")
def firmware_binary(tmp_path_factory: pytest.TempPathFactory) -> Path:
    build = tmp_path_factory.mktemp("firmware")
    if shutil.which("make") is None or shutil.which(os.environ.get("CXX", "g++")) is None:
        pytest.fail("building the reference firmware needs make and g++ (apt install build-essential)")
    p = subprocess.run(["make", "-C", str(FIRMWARE), f"BUILD={build}"], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.fail(f"the reference firmware does not build for the host:\n{p.stdout}\n{p.stderr}")
    return build / "pantilt_host"


class Board:
    """The host-compiled firmware serving a pty, like an Arduino on /dev/ttyACM0."""

    def __init__(self, binary: Path, boot_ms: int = 50) -> None:
        self.proc = subprocess.Popen(
            [str(binary), "--pty", "--boot-ms", str(boot_ms)], stdout=subprocess.PIPE, text=True
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().split()
        assert line and line[0] == "PTY", line
        self.port = line[1]

    def unplug(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=5)


@pytest.fixture
def board(firmware_binary: Path) -> Iterator[Board]:
    b = Board(firmware_binary)
    yield b
    b.close()


def test_banner_commands_and_limits(board: Board) -> None:
    t0 = time.monotonic()
    with LinePanTilt(board.port, timeout_s=0.5) as d:
        assert time.monotonic() - t0 < 1.0  # the banner came after the reset, no HELLO needed
        assert d.banner is not None and (d.banner.firmware, d.banner.protocol_version) == ("ptref", 1)
        assert d.position() == (None, None)  # boots relaxed: no pulses until told
        assert d.move(10.0, -10.0) == pytest.approx((10.08, -10.08))
        assert d._read_us() == (1556.0, 1444.0)
        d.set_motion_limits(MotionLimits(90.0, 0.0))  # 500 µs/s in the firmware
        d.move(90.0, -10.0)
        time.sleep(0.3)
        pan_us = d._read_us()[0]
        assert 1556 + 0.2 * 500 < pan_us < 1556 + 0.5 * 500
        d.relax()
        assert d.position() == (None, None)


def test_replies_match_the_simulator_line_for_line(board: Board) -> None:
    script = [
        b"HELLO", b"?", b"T 1500 1500", b"?", b"T 2600 1500", b"T 1500", b"T 15x0 1500", b"T  1600\t1400",
        b"?", b"S 70000 0", b"S 0 0", b"A 100 100", b"JUMP", b"? 1", b"H", b"?", b"R", b"?", b"T 0 1700",
        b"?", b"T 1 2 3 4 5", b"1" * 70, b"\xff\xfe", b"HELLO",
    ]  # fmt: skip
    sim = SimLine()
    sim.FIRMWARE = "ptref"
    with LinePanTilt(board.port, timeout_s=0.5) as d:
        for line in script:
            d._write(line + b"\n")
            got = d._readline()
            want = sim.feed(line + b"\n")
            assert got == want, (line, got, want)


def test_reset_on_every_open(board: Board) -> None:
    with LinePanTilt(board.port) as d:
        d.move(20.0, 20.0)
    time.sleep(0.1)
    t0 = time.monotonic()
    with LinePanTilt(board.port) as d:
        assert time.monotonic() - t0 < 1.0
        assert d.position() == (None, None)  # rebooted: pulses off again


def test_closed_loop_over_the_pty(board: Board) -> None:
    # Wall-clock time here (the firmware runs on its own clock), so the frames are paced at 30 fps.
    # The 2 s settling bound is proven in simulated time (test_follow_closed_loop.py); on the wall
    # clock a busy machine delays frames, so this run only has to converge, within 3 s.
    run = run_loop(STILL_15, 105, url=board.port, protocol="line", realtime=True)
    check_converges(run, settle_s=3.0)


def test_unplugged_mid_run(board: Board) -> None:
    with LinePanTilt(board.port, timeout_s=0.3) as d:
        d.move(0.0, 0.0)
        board.unplug()
        with pytest.raises(DeviceDisconnectedError, match="disconnected") as info:
            d.position()
        assert not info.value.link_ok
