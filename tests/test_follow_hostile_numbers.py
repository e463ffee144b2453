"""Hostile numbers for `posedetector follow`: NaN, ±inf, ±1e308, 0, -1 and a tiny value at every numeric flag
that reaches the controller or the board, through the real CLI parser and session on a simulated Maestro
with the synthetic camera riding it.

Each value is either refused in one line naming the flag, before any motion command reached the board, or
the run (the marker tracked, lost, homed after, found again) keeps every pulse the board was told inside
the axis limits and ends with the servos homing at the home rate. The oracle is the bytes the board
received, decoded here, and the pulse limits worked out from the flags (1000..2000 µs over ±90°)."""

from __future__ import annotations

import json
import math

import pytest

from posedetector.app.follow_session import FollowSession
from posedetector.cli import main
from posedetector.pantilt import maestro as mp
from posedetector.pantilt.sim.device import SimMaestro

HOSTILE = ("nan", "inf", "-inf", "1e308", "-1e308", "0", "-1", "1e-300")
INT_FLAGS = {
    "--follow-id",
    "--baud",
    "--sim-latency-frames",
    "--pan-channel",
    "--tilt-channel",
    "--max-frames",
}
FLAGS = {
    # flag: (the hostile values it accepts, what its refusal names)
    "--gain": ({"1e-300"}, "--gain"),
    "--rate": (set(), "--rate"),
    "--accel": (set(), "--accel"),
    "--home-rate": (set(), "--home-rate"),
    "--servo-lag-ms": ({"0", "1e-300"}, "--servo-lag-ms"),
    "--capture-latency-ms": ({"0", "1e-300"}, "--capture-latency-ms"),
    "--target-x": ({"0", "-1", "1e-300"}, "--target-x"),
    "--target-y": ({"0", "-1", "1e-300"}, "--target-y"),
    "--target-z": ({"1e-300"}, "--target-z"),
    "--banner-timeout": ({"1e-300"}, "--banner-timeout"),
    "--fps": (set(), "--fps"),
    "--marker-mm": (set(), "marker side"),
    "--follow-id": ({"0"}, "--follow-id"),
    "--baud": (set(), "--baud"),
    "--sim-latency-frames": ({"0"}, "--sim-latency-frames"),
    "--pan-channel": ({"0"}, "channel"),
    "--tilt-channel": (set(), "channel"),  # 0 is the pan servo's
    "--max-frames": (set(), "--max-frames"),
}
LIST_FLAGS = {
    # flag: (the default list with {} for the hostile value, each place in turn; the values it accepts there)
    "--marker-size": (["7={}"], [set()]),
    "--pan-us": (["{},1500,2000", "1000,{},2000", "1000,1500,{}"], [set(), set(), set()]),
    "--tilt-us": (["{},1500,2000", "1000,{},2000", "1000,1500,{}"], [set(), set(), set()]),
    "--pan-limits": (["{},60", "-60,{}"], [{"0", "-1", "1e-300"}] * 2),
    "--tilt-limits": (["{},45", "-45,{}"], [{"0", "-1", "1e-300"}] * 2),
}
REFUSAL_NAMES = {"--marker-size": "marker side", "--pan-us": "pan axis", "--tilt-us": "tilt axis"}
REFUSAL_NAMES |= {"--pan-limits": "pan axis", "--tilt-limits": "tilt axis"}


def refused_cases() -> list[tuple[str, str, str]]:
    """(flag=value argument, value, what the refusal names) of every hostile value a flag must refuse."""
    cases = []
    for flag, (accepted, name) in FLAGS.items():
        cases += [(f"{flag}={v}", v, name) for v in HOSTILE if v not in accepted]
    for flag, (templates, accepted_at) in LIST_FLAGS.items():
        for template, accepted in zip(templates, accepted_at, strict=True):
            cases += [
                (f"{flag}={template.format(v)}", v, REFUSAL_NAMES[flag]) for v in HOSTILE if v not in accepted
            ]
    return cases


RUNS = {
    # Every accepted hostile value in at least one run (checked below), those of one kind together.
    "zeros, limits from 0": [
        "--servo-lag-ms=0", "--capture-latency-ms=0", "--target-x=0", "--target-y=0",
        "--sim-latency-frames=0", "--pan-channel=0", "--pan-limits=0,60", "--tilt-limits=0,45",
    ],
    "limits to 0": ["--pan-limits=-60,0", "--tilt-limits=-45,0"],
    "minus ones, limits from -1": [
        "--target-x=-1", "--target-y=-1", "--pan-limits=-1,60", "--tilt-limits=-1,45",
    ],
    "limits to -1": ["--pan-limits=-60,-1", "--tilt-limits=-45,-1"],
    "tiny, limits from tiny": [
        "--servo-lag-ms=1e-300", "--capture-latency-ms=1e-300", "--target-x=1e-300", "--target-y=1e-300",
        "--target-z=1e-300", "--banner-timeout=1e-300", "--pan-limits=1e-300,60", "--tilt-limits=1e-300,45",
    ],
    "tiny gain, limits to tiny": ["--gain=1e-300", "--pan-limits=-60,1e-300", "--tilt-limits=-45,1e-300"],
    "an absent marker": ["--follow-id=0"],
}  # fmt: skip
RUN_FRAMES = 490
"""The synthetic scene's marker is tracked from frame 2, lost at 390 (HOLD, then HOME), found again at 482."""
SMALL = ["--resolution", "320x240", "--refine", "none"]
"""The scene at a quarter of the pixels: the same states at the same frames, a third of the time."""


@pytest.fixture
def sessions(monkeypatch: pytest.MonkeyPatch) -> list[FollowSession]:
    """Every FollowSession the CLI builds (its simulated board stays reachable after the run)."""
    made: list[FollowSession] = []
    build = FollowSession.__init__

    def init(self: FollowSession, *args: object, **kwargs: object) -> None:
        build(self, *args, **kwargs)  # type: ignore[arg-type]
        made.append(self)

    monkeypatch.setattr(FollowSession, "__init__", init)
    return made


def commands(rx: bytes) -> list[tuple[int, int, int]]:
    """(command, channel, value) of the set-target and set-speed commands in Maestro bytes ``rx``."""
    out = []
    i = 0
    while i < len(rx):
        n = 1 + SimMaestro._ARGS[rx[i]]
        if rx[i] in (mp.SET_TARGET, mp.SET_SPEED):
            out.append((rx[i], rx[i + 1], rx[i + 2] | rx[i + 3] << 7))
        i += n
    return out


def soft_limits(args: list[str], flag: str) -> tuple[float, float]:
    """The soft limits (deg) the run's flags give an axis (default ±90)."""
    given = [a.split("=", 1)[1] for a in args if a.startswith(flag + "=")]
    if not given:
        return -90.0, 90.0
    lo, hi = (float(x) for x in given[-1].split(","))
    return lo, hi


REFUSED = refused_cases()


@pytest.mark.parametrize(("arg", "value", "name"), REFUSED, ids=[arg for arg, _, _ in REFUSED])
def test_a_hostile_number_is_refused_in_one_line_before_any_motion(
    arg: str, value: str, name: str, sessions: list[FollowSession], capsys: pytest.CaptureFixture
) -> None:
    try:
        code = main(["follow", "--jsonl", "-", "--max-frames", "5", arg])  # last: it wins
    except SystemExit as e:  # argparse: not a whole number
        code = e.code
        flag = arg.split("=", 1)[0]
        assert flag in INT_FLAGS and value not in ("0", "-1"), arg
        assert f"argument {flag}: invalid int value: '{value}'" in capsys.readouterr().err
    else:
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("posedetector: error: "), err
        assert name in lines[0], lines[0]
        assert "Traceback" not in err and out == ""
    assert code == 2
    for session in sessions:  # the board, where it was opened, never got a target or a speed
        assert session.device is None or commands(bytes(session.device.rx)) == [], arg


def test_every_accepted_value_is_run() -> None:
    run_args = {a for args in RUNS.values() for a in args}
    for flag, (accepted, _) in FLAGS.items():
        for v in accepted:
            assert f"{flag}={v}" in run_args, (flag, v)
    for flag, (templates, accepted_at) in LIST_FLAGS.items():
        for template, accepted in zip(templates, accepted_at, strict=True):
            for v in accepted:
                assert f"{flag}={template.format(v)}" in run_args, (flag, template, v)


@pytest.mark.parametrize("run", list(RUNS))
def test_accepted_hostile_numbers_keep_every_pulse_inside_and_home(
    run: str, sessions: list[FollowSession], capsys: pytest.CaptureFixture
) -> None:
    args = RUNS[run]
    code = main(["follow", *args, *SMALL, "--jsonl", "-", "--max-frames", str(RUN_FRAMES)])
    out, err = capsys.readouterr()
    assert code == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert len(lines) == RUN_FRAMES
    for line in lines:
        for v in (
            line["pantilt"]["pan_deg"],
            line["pantilt"]["tilt_deg"],
            *(line["bearing_error_deg"] or []),
        ):
            assert v is None or math.isfinite(v), line
    states = [line["pantilt"]["state"] for line in lines]
    if run != "an absent marker":
        # Tracked, lost (held, then homed), found again.
        lost = states.index("hold")
        assert "track" in states[:lost] and "home" in states[lost:]
        assert "track" in states[states.index("home") :]
    else:
        assert set(states) == {"idle"}
    dev = sessions[-1].device
    sent = commands(bytes(dev.rx))
    assert sent, "the board got no command"
    home_speed = mp.speed_units(20.0 * 500.0 / 90.0)  # the default home rate in the board's units
    for channel, flag in ((0, "--pan-limits"), (1, "--tilt-limits")):
        lo_deg, hi_deg = soft_limits(args, flag)
        lo_us, hi_us = 1500.0 + lo_deg * 500.0 / 90.0, 1500.0 + hi_deg * 500.0 / 90.0
        targets = [v / 4.0 for cmd, ch, v in sent if cmd == mp.SET_TARGET and ch == channel]
        assert targets and all(lo_us - 1e-9 <= t <= hi_us + 1e-9 for t in targets), (flag, lo_us, hi_us)
        home_us = 1500.0 + min(max(0.0, lo_deg), hi_deg) * 500.0 / 90.0
        assert targets[-1] == pytest.approx(home_us, abs=0.25)  # ends at home (to a 0.25 µs step, inwards)
        speeds = [v for cmd, ch, v in sent if cmd == mp.SET_SPEED and ch == channel]
        assert speeds[-1] == home_speed  # at the home rate
