"""The follow loop closed in simulation: the synthetic camera rides a simulated pan-tilt board and
renders from the angles read back over pyserial; 30 fps, detections two frames late, rate-limited
servos, simulated time (deterministic). The truth is the marker's bearing in the true camera frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from follow_doubles import GeometricPipeline
from posedetector.io.settings import TagSettings
from posedetector.pantilt import AxisCalibration, ControllerConfig, FollowController, FollowState, make_driver
from posedetector.pantilt.controller import Observation
from posedetector.pantilt.follow_loop import FollowLoop, FollowStep
from posedetector.pantilt.kinematics import bearing_deg
from posedetector.pantilt.sim.device import SimClock
from posedetector.pantilt.sim.scene import (
    BearingPath,
    MountMechanics,
    PanTiltCameraSource,
    PanTiltScene,
    Waypoint,
)
from posedetector.pipeline import PosePipeline

FPS = 30.0
LATENCY_FRAMES = 2


@dataclass
class Run:
    t: np.ndarray
    """frame time, s"""
    err: np.ndarray
    """(N, 2) true bearing error (pan, tilt) deg of the frame the controller acted on; NaN if hidden"""
    cmd: np.ndarray
    shaft: np.ndarray
    state: list[str]
    seen: np.ndarray
    steps: list[FollowStep]

    def settle_time(self, tol: float = 0.5) -> float:
        e = np.hypot(*self.err.T)
        for i in range(len(e)):
            if np.all(e[i:] < tol):
                return float(self.t[i])
        return float("inf")

    def overshoot(self) -> float:
        """Largest excursion past the target along the initial error, as a fraction of it."""
        u = self.err[0] / np.linalg.norm(self.err[0])
        return max(0.0, -float(np.nanmin(self.err @ u))) / float(np.linalg.norm(self.err[0]))


def run_loop(
    path: BearingPath,
    frames: int,
    *,
    url: str = "sim://maestro",
    protocol: str | None = None,
    render: bool = False,
    realtime: bool = False,
    config: ControllerConfig | None = None,
    mechanics: MountMechanics | None = None,
    latency_frames: int = LATENCY_FRAMES,
    pan: AxisCalibration | None = None,
    processor_wrapper=None,  # noqa: ANN001
    driver_kwargs: dict | None = None,
) -> Run:
    """Follow ``path`` for ``frames`` frames; simulated time unless the board lives on the wall clock."""
    scene = PanTiltScene(path=path, fps=FPS)
    driver = make_driver(protocol or url.split("://")[1].split("?")[0], url, pan, **(driver_kwargs or {}))
    rows = []
    steps = []
    with driver:
        clock = None
        if driver.simulator is not None:
            clock = SimClock()
            driver.simulator.clock = clock
        source = PanTiltCameraSource(scene, driver.position, clock=clock, realtime=realtime, render=render,
                                     mechanics=mechanics or MountMechanics())  # fmt: skip
        if render:
            processor = PosePipeline(scene.camera, TagSettings(scene.dictionary, scene.side_mm))
        else:
            processor = GeometricPipeline(scene.camera, scene.dictionary, scene.side_mm)
        if processor_wrapper is not None:
            processor = processor_wrapper(processor)
        loop = FollowLoop(
            source, processor, driver, FollowController(config, driver.pan, driver.tilt),
            latency_frames=latency_frames,
        )  # fmt: skip
        loop.start()
        with source:
            for step in loop.steps(frames):
                truth = step.result.frame.truth
                b = bearing_deg(truth.markers[7][1]) if truth.markers else (np.nan, np.nan)
                rows.append((step.result.frame.timestamp_s, *b, *step.output.command_deg, *truth.shaft_deg))
                steps.append(step)
    a = np.array(rows)
    return Run(
        a[:, 0], a[:, 1:3], a[:, 3:5], a[:, 5:7], [s.output.state.value for s in steps],
        np.array([bool(s.result.markers) for s in steps]), steps,
    )  # fmt: skip


STILL_15 = BearingPath((Waypoint(0.0, 10.6, -8.0),))


def test_initial_error_is_15_degrees() -> None:
    scene = PanTiltScene(path=STILL_15)
    e = np.hypot(*bearing_deg(scene.marker2cam(0.0, 0.0, 0.0)[1]))
    assert 14.8 < e < 15.2


def check_converges(run: Run, settle_s: float = 2.0) -> None:
    assert 14.8 < np.hypot(*run.err[0]) < 15.2
    assert run.settle_time(0.5) <= settle_s, run.settle_time(0.5)
    assert run.overshoot() <= 0.10, run.overshoot()
    last = run.t >= run.t[-1] - 1.0
    # No sustained oscillation: during the last second the servos are still and on target.
    assert np.ptp(run.cmd[last], axis=0).max() < 0.05
    assert np.all(np.hypot(*run.err[last].T) < 0.5)
    assert set(run.state[10:]) == {"track"}


def test_converges_from_15_deg_with_renderer_and_detector() -> None:
    run = run_loop(STILL_15, 90, render=True)
    check_converges(run)
    assert all(run.seen)
    print(f"settle {run.settle_time():.2f} s, overshoot {100 * run.overshoot():.1f} %")


def test_converges_on_the_line_protocol_board() -> None:
    check_converges(run_loop(STILL_15, 90, url="sim://line"))


@pytest.mark.parametrize("lag_s", [0.045, 0.09])
@pytest.mark.parametrize("latency", [1, 3])
def test_converges_with_mismatched_servo_and_latency(lag_s: float, latency: int) -> None:
    run = run_loop(STILL_15, 90, mechanics=MountMechanics(lag_s=lag_s), latency_frames=latency)
    check_converges(run)


def test_tracks_a_marker_moving_at_10_deg_per_s() -> None:
    path = BearingPath((Waypoint(0.0, -20.0, -5.0), Waypoint(4.0, 20.0, -5.0)))
    run = run_loop(path, 120)
    moving = (run.t > 1.0) & (run.t < 4.0)
    lag = np.abs(run.err[moving, 0])
    assert lag.max() < 0.5, lag.max()
    # Without the feed-forward the same loop lags by several times more: it is doing the work.
    plain = run_loop(path, 120, config=ControllerConfig(feedforward=False))
    assert np.abs(plain.err[moving, 0]).mean() > 3 * lag.mean()
    print(f"lag at 10 deg/s: max {lag.max():.2f} mean {lag.mean():.2f} deg (no feed-forward: "
          f"{np.abs(plain.err[moving, 0]).mean():.2f})")  # fmt: skip


def test_lost_marker_hold_then_slow_home_then_idle_then_reacquire() -> None:
    path = BearingPath(
        (
            Waypoint(0.0, 12.0, -8.0),
            Waypoint(2.0, 12.0, -8.0, visible=False),
            Waypoint(6.0, 6.0, -4.0),
        )
    )
    cfg = ControllerConfig(home_rate_dps=20.0, hold_s=1.0, reacquire_frames=3)
    run = run_loop(path, 240, config=cfg)
    st = run.state
    dt = 1.0 / FPS
    last_seen = max(i for i in range(len(st)) if run.seen[i] and run.t[i] < 3.0)
    first_hold = st.index("hold")
    first_home = st.index("home")
    first_idle = st.index("idle", first_home)
    assert st[first_hold - 1] == "track" and first_hold == last_seen + 1
    assert set(st[first_hold:first_home]) == {"hold"}
    # HOLD lasts hold_s from the last exposure that showed the marker; the controller acts on each
    # frame LATENCY_FRAMES later, so in the frames' own time HOME starts that much earlier.
    assert run.t[first_home] + LATENCY_FRAMES * dt - run.t[last_seen] == pytest.approx(
        cfg.hold_s, abs=1.01 * dt
    )
    # During HOLD the command is frozen (after a short coast); during HOME it moves at the slow rate.
    hold = run.cmd[first_hold + int(0.4 * FPS) : first_home]
    assert np.ptp(hold, axis=0).max() < 1e-9
    speed = np.abs(np.diff(run.cmd[first_home : first_idle + 1], axis=0)).max(axis=1) / dt
    assert speed.max() <= cfg.home_rate_dps + 1e-6
    assert np.median(speed) == pytest.approx(cfg.home_rate_dps, rel=0.05)
    assert np.allclose(run.cmd[first_idle], (0.0, 0.0)) and np.allclose(
        run.shaft[first_idle + 15], 0.0, atol=0.05
    )
    assert set(st[first_idle : first_idle + 5]) == {"idle"}
    # Re-acquire: TRACK on the third consecutive detection, then on target again.
    back = next(i for i in range(first_idle, len(st)) if run.seen[i])
    assert st[back : back + 2] == ["idle", "idle"] and st[back + 2] == "track"
    assert np.all(np.hypot(*run.err[-30:].T) < 0.5)


def test_reacquire_needs_consecutive_detections_and_hold_resumes_at_once() -> None:
    c = FollowController(ControllerConfig(reacquire_frames=3))
    seen = Observation(0.0, np.array([50.0, 0.0, 500.0]))
    t = 0.0
    for k in range(12):  # every other frame: never 3 in a row, so never TRACK
        t += 1 / FPS
        out = c.update(t, Observation(t, seen.p_cam_mm) if k % 2 else None)
        assert out.state == FollowState.IDLE
    for _ in range(3):
        t += 1 / FPS
        out = c.update(t, Observation(t, seen.p_cam_mm))
    assert out.state == FollowState.TRACK
    t += 1 / FPS
    assert c.update(t, None).state == FollowState.HOLD
    t += 1 / FPS
    assert c.update(t, Observation(t, seen.p_cam_mm)).state == FollowState.TRACK


def test_soft_limits_hold_whatever_the_marker_does() -> None:
    pan = AxisCalibration(channel=0, min_deg=-20.0, max_deg=20.0, name="pan")
    path = BearingPath((Waypoint(0.0, 15.0, 0.0), Waypoint(2.0, 35.0, 0.0)))
    run = run_loop(path, 90, pan=pan)
    assert run.cmd[:, 0].max() <= 20.0 + 1e-9
    assert run.cmd[:, 0].max() == pytest.approx(20.0)
    assert all(abs(s.pantilt_deg[0]) <= 20.0 + 1e-9 for s in run.steps)
