"""`posedetector follow` as a user runs it: the JSON-lines contract, and every fault as one clear line,
with the servos left safe where the link still works."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import termios
import time
from pathlib import Path

import numpy as np
import pytest

from posedetector.cli import main
from posedetector.pantilt import maestro as mp
from posedetector.pantilt.sim.device import Faults, SimLine, SimMaestro
from posedetector.pantilt.sim.pty import PtySimulator

DETECT_KEYS = {"frame", "timestamp_s", "markers"}
FOLLOW_KEYS = {"pantilt", "bearing_error_deg", "distance_error_mm", "follow_id"}
REPO = Path(__file__).resolve().parents[1]


def run_cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_synthetic_follow_needs_no_flags(capsys: pytest.CaptureFixture) -> None:
    code, out, err = run_cli(["follow", "--jsonl", "-", "--max-frames", "45", "--target-z", "400"], capsys)
    assert code == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert [x["frame"] for x in lines] == list(range(45))
    for x in lines:
        assert set(x) == DETECT_KEYS | FOLLOW_KEYS
        assert set(x["pantilt"]) == {"pan_deg", "tilt_deg", "state"}
        assert x["pantilt"]["state"] in {"track", "hold", "home", "idle"}
        m = x["markers"][0]
        assert x["follow_id"] == m["id"] == 7
        assert x["distance_error_mm"] == pytest.approx(m["tvec_mm"][2] - 400.0, abs=0.002)
    first, last = lines[0], lines[-1]
    assert 10.0 < np.hypot(*first["bearing_error_deg"]) < 20.0  # the default scene starts off axis
    assert first["pantilt"] == {"pan_deg": 0.0, "tilt_deg": 0.0, "state": "idle"}
    assert last["pantilt"]["state"] == "track"
    assert np.hypot(*last["bearing_error_deg"]) < 0.5
    assert last["pantilt"]["pan_deg"] > 5.0 and last["pantilt"]["tilt_deg"] < -5.0


def test_target_offset_on_the_line_board(capsys: pytest.CaptureFixture) -> None:
    code, out, err = run_cli(
        ["follow", "--pantilt", "sim://line", "--target-x", "40", "--target-y", "-20", "--jsonl", "-",
         "--max-frames", "60"],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    last = json.loads(out.splitlines()[-1])
    x, y, _ = last["markers"][0]["tvec_mm"]
    assert x == pytest.approx(40.0, abs=4.0) and y == pytest.approx(-20.0, abs=4.0)


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["--pantilt", "/dev/ttyNOPE0", "--protocol", "maestro"], "pan-tilt port /dev/ttyNOPE0 not found"),
        (["--pantilt", "/dev/ttyNOPE0"], "give --protocol maestro or --protocol line"),
        (["--pantilt", "sim://line?banner=0", "--banner-timeout", "0.3"], "no banner from sim://line"),
        (["--pantilt", "sim://maestro?mute=1"], "no reply from a Maestro"),
        (["--pantilt", "sim://maestro", "--protocol", "line"], "does not match"),
        (["--pan-us", "1000,900,2000"], "pan axis: pulses must satisfy"),
        (["--pantilt", "sim://maestro?garble_after=40"], "garbled reply .*; servos relaxed"),
        (
            ["--pantilt", "sim://line?mute_after=30"],
            "no reply from sim://line.*; told the servos to relax, not ack",
        ),
        (["--pantilt", "sim://maestro?unplug_after=40"], "disconnected .*; servos left as they were"),
    ],
)
def test_faults_are_one_line(args: list[str], text: str, capsys: pytest.CaptureFixture) -> None:
    code, out, err = run_cli(["follow", *args, "--jsonl", "-", "--max-frames", "60"], capsys)
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posedetector: error: "), err
    assert re.search(text, lines[0]), lines[0]


@pytest.mark.parametrize(
    ("faults", "text"),
    [(Faults(garble_after=30), "garbled"), (Faults(mute_after=30), "no reply")],
)
def test_faults_on_a_real_port_leave_the_servos_relaxed(
    faults: Faults, text: str, capsys: pytest.CaptureFixture
) -> None:
    dev = SimMaestro(faults=faults)
    with PtySimulator(dev) as sim:
        code, _, err = run_cli(
            ["follow", "--pantilt", sim.port, "--protocol", "maestro", "--no-realtime", "--jsonl", "-"],
            capsys,
        )
        time.sleep(0.05)
    assert code == 4 and text in err and "servos relaxed" in err
    assert dev.pulses_us()[:2] == [0.0, 0.0]  # the relax command got through the faulty link
    assert dev.rx.endswith(mp.set_target(0, 0) + mp.set_target(1, 0))


def test_unplugged_mid_run_over_a_pty(capsys: pytest.CaptureFixture) -> None:
    with PtySimulator(SimLine(faults=Faults(unplug_after=25))) as sim:
        code, _, err = run_cli(
            ["follow", "--pantilt", sim.port, "--protocol", "line", "--no-realtime", "--jsonl", "-"], capsys
        )
    assert code == 4
    assert err.count("\n") == 1 and "disconnected (unplugged?)" in err and "no link" in err


def _cli(*args: str, prefix: tuple[str, ...] = (), **kwargs: object) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "posedetector", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kwargs,  # type: ignore[arg-type]
    )


def test_permission_denied_without_traceback(tmp_path: Path) -> None:
    with PtySimulator(SimMaestro()) as sim:
        prefix: tuple[str, ...] = ()
        if os.geteuid() == 0:
            # Root opens anything: give the port to another user and drop the capabilities that
            # override file permissions, which leaves the CLI where a user outside 'dialout' is.
            os.chown(sim.port, 65534, -1)
            os.chmod(sim.port, 0o600)
            prefix = ("setpriv", "--inh-caps=-all", "--bounding-set=-dac_override,-dac_read_search")
        else:
            os.chmod(sim.port, 0o000)
        p = _cli("follow", "--pantilt", sim.port, "--protocol", "maestro", "--max-frames", "5",
                 prefix=prefix, cwd=tmp_path)  # fmt: skip
        out, err = p.communicate(timeout=60)
    assert p.returncode == 4, err
    assert err.strip().splitlines() == [
        f"posedetector: error: permission denied opening {sim.port}: add your user to the 'dialout' group "
        "(sudo usermod -aG dialout $USER, then log in again)"
    ]


def follow_until(signum: int) -> tuple[SimMaestro, subprocess.Popen, str]:
    """Run the CLI on a pty Maestro, send it ``signum`` once it follows; (board, process, stderr)."""
    dev = SimMaestro()
    with PtySimulator(dev) as sim:
        p = _cli("follow", "--pantilt", sim.port, "--protocol", "maestro", "--jsonl", "-", "--realtime")
        assert p.stdout is not None
        for _ in range(20):  # the loop is running and has turned the camera
            json.loads(p.stdout.readline())
        p.send_signal(signum)
        out, err = p.communicate(timeout=30)
        time.sleep(0.05)
    return dev, p, err


def test_ctrl_c_stops_cleanly_and_homes_slowly() -> None:
    dev, p, err = follow_until(signal.SIGINT)
    assert p.returncode == 0, err
    assert "Traceback" not in err and err.strip().endswith("stopped; servos homing")
    pan, tilt = dev.channels[0], dev.channels[1]
    assert pan.target == tilt.target == 6000  # 1500 µs: home
    assert pan.speed == tilt.speed == mp.speed_units(20.0 * 500 / 90)  # at the home rate


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_as_ctrl_c_does(signum: int) -> None:
    # A service manager's stop, `timeout`, a closed terminal: before, the CLI died at once and the
    # servos kept their last target.
    dev, p, err = follow_until(signum)
    assert p.returncode == 0, err
    assert "Traceback" not in err and err.strip().endswith("stopped; servos homing")
    pan, tilt = dev.channels[0], dev.channels[1]
    assert pan.target == tilt.target == 6000  # 1500 µs: home
    assert pan.speed == tilt.speed == mp.speed_units(20.0 * 500 / 90)  # at the home rate


def test_under_nohup_a_hang_up_does_not_stop_the_run() -> None:
    """nohup ignores SIGHUP so that the run outlives its terminal; the CLI must not undo that."""
    dev = SimMaestro()
    with PtySimulator(dev) as sim:
        args = ("follow", "--pantilt", sim.port, "--protocol", "maestro", "--jsonl", "-", "--realtime")
        p = _cli(*args, prefix=("nohup",))
        assert p.stdout is not None
        for _ in range(10):
            json.loads(p.stdout.readline())
        p.send_signal(signal.SIGHUP)
        for _ in range(15):  # still following after the hang-up
            json.loads(p.stdout.readline())
        assert p.poll() is None
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        time.sleep(0.05)
    assert p.returncode == 0 and err.strip().endswith("stopped; servos homing"), err
    assert dev.channels[0].target == dev.channels[1].target == 6000


def _controlling_terminal() -> None:
    """In the child: a session of its own, with its stdin (the pty) as the controlling terminal."""
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


def test_closing_its_terminal_homes_the_servos_and_exits_cleanly() -> None:
    """An ssh session dropped: the kernel sends SIGHUP as the terminal goes, so the stop's own
    status output meets EIO; the servos must still home and the run end as on Ctrl+C."""
    dev = SimMaestro()
    master, slave = pty.openpty()
    with PtySimulator(dev) as sim:
        env = dict(os.environ, PYTHONPATH=str(REPO / "src"), TERM="xterm")
        argv = [sys.executable, "-m", "posedetector", "follow", "--pantilt", sim.port, "--protocol"]
        p = subprocess.Popen(
            [*argv, "maestro", "--realtime"], stdin=slave, stdout=slave, stderr=slave, env=env,
            preexec_fn=_controlling_terminal,
        )  # fmt: skip
        os.close(slave)
        seen, deadline = b"", time.monotonic() + 30
        while seen.count(b"TRACK") < 5 and time.monotonic() < deadline:  # following, status lines drawn
            if select.select([master], [], [], 0.2)[0]:
                seen += os.read(master, 65536)
        assert b"TRACK" in seen, seen[-500:]
        os.close(master)  # the hang-up
        code = p.wait(timeout=30)
        time.sleep(0.05)
    assert code == 0
    assert dev.channels[0].target == dev.channels[1].target == 6000  # homed
    assert dev.channels[0].speed == mp.speed_units(20.0 * 500 / 90)
