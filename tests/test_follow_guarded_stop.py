"""Ctrl+C stops `posedetector follow` through the guarded stop: the real CLI in a subprocess follows with a
simulated Maestro on a pty, which sends the CLI SIGINT while the CLI waits for its answer to a position
read (the middle of an exchange). The oracle is the bytes the board received after that moment."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from posedetector.pantilt import maestro as mp
from posedetector.pantilt.sim.device import SimMaestro
from posedetector.pantilt.sim.pty import PtySimulator

REPO = Path(__file__).resolve().parents[1]
MOTION = (mp.SET_TARGET, mp.SET_SPEED, mp.SET_ACCEL, mp.GO_HOME)
HOME_QUARTER_US = 1500 * 4
HOME_SPEED = mp.speed_units(20.0 * 500 / 90)
"""The default home rate, 20 deg/s, in Maestro units with the default 1000..2000 µs over ±90°."""
HOME_BYTES = (
    mp.set_speed(0, HOME_SPEED) + mp.set_accel(0, 0) + mp.set_speed(1, HOME_SPEED) + mp.set_accel(1, 0)
    + mp.set_target(0, HOME_QUARTER_US) + mp.set_target(1, HOME_QUARTER_US)
)  # fmt: skip
"""The guarded stop's home: the home rate as the board's speed limit, then both servos to 1500 µs."""
BYPASS = (
    "import sys\n"
    "import posedetector.app.follow_session as session\n"
    "session.GuardedPanTilt.MOTION = frozenset()\n"
    "from posedetector.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)
"""The CLI with its guard bypassed: every motion command passes, also after a stop was asked for."""


class InterruptingMaestro(SimMaestro):
    """A Maestro that sends ``signum`` (SIGINT) to ``pid`` when asked for the pan position the ``nth``
    time, and answers only once the signal had time to arrive; ``stop_at`` is the byte of ``rx`` it had
    reached."""

    def __init__(self, nth: int, signum: int = signal.SIGINT) -> None:
        super().__init__()
        self.nth = nth
        self.signum = signum
        self.pid: int | None = None
        self.pan_reads = 0
        self.stop_at: int | None = None
        self._bytes_seen = 0

    def _byte(self, b: int) -> bytes:
        self._bytes_seen += 1
        return super()._byte(b)

    def _execute(self, cmd: int, args: list[int]) -> bytes:
        if cmd == mp.GET_POSITION and args[0] == 0 and self.pid is not None:
            self.pan_reads += 1
            if self.pan_reads == self.nth:
                self.stop_at = self._bytes_seen
                os.kill(self.pid, self.signum)
                time.sleep(0.05)
        return super()._execute(cmd, args)


def motion_bytes(data: bytes) -> bytes:
    """The motion commands (targets, speed and acceleration limits, go home) in Maestro bytes ``data``."""
    out = b""
    i = 0
    while i < len(data):
        n = 1 + SimMaestro._ARGS[data[i]]
        if data[i] in MOTION:
            out += data[i : i + n]
        i += n
    return out


def follow_interrupted(
    *prefix: str, nth: int = 12, signum: int = signal.SIGINT
) -> tuple[InterruptingMaestro, bytes, str, int]:
    """Run the CLI on a pty Maestro until the board interrupts it (with ``signum``); (board, motion after
    the stop request, stderr, exit code)."""
    dev = InterruptingMaestro(nth, signum)
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    with PtySimulator(dev) as sim:
        args = ["follow", "--pantilt", sim.port, "--protocol", "maestro", "--jsonl", "-", "--realtime"]
        p = subprocess.Popen(
            [sys.executable, *(prefix or ("-m", "posedetector")), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        dev.pid = p.pid
        try:
            _, err = p.communicate(timeout=60)
        finally:
            p.kill()
        time.sleep(0.05)  # the last bytes reach the board
    assert dev.stop_at is not None, f"the CLI ended before the board interrupted it: {err}"
    return dev, motion_bytes(bytes(dev.rx[dev.stop_at :])), err, p.returncode


def test_ctrl_c_mid_exchange_homes_through_the_guarded_stop() -> None:
    dev, after, err, code = follow_interrupted()
    assert code == 0, err
    assert "Traceback" not in err and err.strip().endswith("stopped; servos homing")
    # It was following (the camera had turned) when the stop was asked for ...
    assert motion_bytes(bytes(dev.rx[: dev.stop_at])).count(mp.SET_TARGET) > 4
    # ... and after it the read under way was finished, then the board got the home and nothing else.
    assert bytes(dev.rx[dev.stop_at :]) == mp.get_position(1) + HOME_BYTES, dev.rx[dev.stop_at :].hex(" ")
    assert after == HOME_BYTES
    assert [ch.target for ch in dev.channels[:2]] == [HOME_QUARTER_US] * 2
    assert [ch.speed for ch in dev.channels[:2]] == [HOME_SPEED] * 2


def test_the_same_run_without_the_guard_moves_after_the_stop() -> None:
    # The oracle of the test above catches a loop that keeps commanding the servos after the stop.
    dev, after, err, code = follow_interrupted("-c", BYPASS)
    assert code == 0, err
    assert after.startswith(HOME_BYTES) and after != HOME_BYTES, after.hex(" ")
    assert [ch.target for ch in dev.channels[:2]] != [HOME_QUARTER_US] * 2


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_mid_exchange_stop_as_ctrl_c_does(signum: int) -> None:
    dev, after, err, code = follow_interrupted(signum=signum)
    assert code == 0, err
    assert "Traceback" not in err and err.strip().endswith("stopped; servos homing")
    assert bytes(dev.rx[dev.stop_at :]) == mp.get_position(1) + HOME_BYTES, dev.rx[dev.stop_at :].hex(" ")
    assert [ch.target for ch in dev.channels[:2]] == [HOME_QUARTER_US] * 2
