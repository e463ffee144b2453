"""What bounds every pulse and every number of a follow run, below the CLI: the axis calibration's pulse map
for any float angle, the controller's refusal of non-finite settings and sightings, and the app layer's one
table of ranges as the Follow screen's form and the settings file reach it."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from posedetector.app.follow_session import (
    FOLLOW_SETTINGS,
    FollowConfig,
    controller_config,
    read_follow_form,
    screen_config,
)
from posedetector.errors import InputError, PoseDetectorError
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import PanTiltSettings
from posedetector.pantilt.axes import PULSE_SANE_US, AxisCalibration, MotionLimits
from posedetector.pantilt.controller import ControllerConfig, FollowController, FollowState, Observation
from posedetector.pantilt.errors import PanTiltConfigError

NON_FINITE = (math.nan, math.inf, -math.inf)
ANGLES = (
    math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 0.0, -0.0, 1e-300,
    89.999999, 90.0, 90.000001, -90.0, -90.000001, 180.0, -1000.0, 12.3456789,
)  # fmt: skip
CALIBRATIONS = (
    AxisCalibration(channel=0, name="default"),
    AxisCalibration(channel=0, invert=True, name="inverted"),
    AxisCalibration(channel=0, us_min=600.0, us_centre=1380.3, us_max=2400.0, name="off-centre"),
    AxisCalibration(channel=0, min_deg=-45.0, max_deg=-44.5, home_deg=-45.0, name="narrow"),
    AxisCalibration(channel=0, us_min=400.0, us_centre=401.0, us_max=2700.0, invert=True, name="skewed"),
    AxisCalibration(channel=0, min_deg=1e-300, max_deg=60.0, home_deg=1e-300, name="tiny limit"),
)


@pytest.mark.parametrize("axis", CALIBRATIONS, ids=[a.name for a in CALIBRATIONS])
@pytest.mark.parametrize("quantum_us", [0.0, 0.25, 1.0])
def test_no_angle_gives_a_pulse_outside_the_limits(axis: AxisCalibration, quantum_us: float) -> None:
    # The limits' pulses from the calibration's three points, worked out here.
    def raw(deg: float) -> float:
        s = -deg if axis.invert else deg
        span = axis.us_max - axis.us_centre if s >= 0 else axis.us_centre - axis.us_min
        return axis.us_centre + s / 90.0 * span

    lo, hi = sorted((raw(axis.min_deg), raw(axis.max_deg)))
    for deg in ANGLES:
        if math.isnan(deg):
            with pytest.raises(ValueError, match="NaN"):
                axis.deg_to_us(deg, quantum_us)
            continue
        us = axis.deg_to_us(deg, quantum_us)
        assert math.isfinite(us) and lo - 1e-9 <= us <= hi + 1e-9, (deg, us, lo, hi)
        assert PULSE_SANE_US[0] <= us <= PULSE_SANE_US[1]
        if quantum_us:
            assert us / quantum_us == round(us / quantum_us)  # a step the protocol can send


def test_limits_narrower_than_a_pulse_step_are_refused() -> None:
    # 0.01..0.1 deg is 1500.06..1500.56 µs: no whole µs lies inside, the line protocol could only leave them.
    with pytest.raises(PanTiltConfigError, match="less than one 1 µs pulse step"):
        AxisCalibration(channel=0, min_deg=0.01, max_deg=0.1, home_deg=0.05, name="pan")


@pytest.mark.parametrize("bad", NON_FINITE)
def test_calibrations_and_motion_limits_refuse_non_finite_numbers(bad: float) -> None:
    for field in ("us_min", "us_centre", "us_max", "min_deg", "max_deg", "home_deg"):
        with pytest.raises(PanTiltConfigError):
            AxisCalibration(channel=0, name="pan", **{field: bad})
    for field in ("rate_dps", "accel_dps2"):
        with pytest.raises(PanTiltConfigError):
            MotionLimits(**{field: bad})


@pytest.mark.parametrize("bad", NON_FINITE)
@pytest.mark.parametrize(
    "field", ["gain", "rate_dps", "accel_dps2", "home_rate_dps", "servo_lag_s", "hold_s", "coast_s",
              "target_x_mm", "target_y_mm", "target_z_mm", "board_rate_dps", "alpha"],
)  # fmt: skip
def test_the_controller_refuses_non_finite_settings(field: str, bad: float) -> None:
    with pytest.raises(PanTiltConfigError, match=field):
        ControllerConfig(**{field: bad})


def test_a_pose_without_numbers_is_no_sighting() -> None:
    # One NaN pose mid-track must do what a missed detection does: before, it stuck in the filter and
    # drove the servos at the full rate toward a limit.
    runs = []
    for nan_pose in (False, True):
        c = FollowController(ControllerConfig())
        t, commands = 0.0, []
        for k in range(60):
            t += 1 / 30
            p = np.array([60.0, -30.0, 500.0])
            obs: Observation | None = Observation(t, p)
            if k == 20:
                obs = Observation(t, np.full(3, np.nan)) if nan_pose else None
            out = c.update(t, obs)
            commands.append(out.command_deg)
            if k == 20:
                assert out.state == FollowState.HOLD and out.bearing_error_deg is None
        runs.append(np.array(commands))
    assert np.array_equal(runs[0], runs[1])
    assert np.all(np.isfinite(runs[1]))


@pytest.mark.parametrize("path", list(FOLLOW_SETTINGS))
def test_every_number_of_a_run_must_be_finite(path: str) -> None:
    setting = FOLLOW_SETTINGS[path]
    for bad in NON_FINITE:
        with pytest.raises(InputError, match=f"{setting.label} \\({setting.flag}\\)"):
            if path == "marker_mm":
                setting.check(bad)
            elif path.startswith("controller."):
                controller_config(**{path.split(".", 1)[1]: bad})
            elif path == "camera.fps":
                camera = CameraSettings("synthetic", fps=30.0)
                object.__setattr__(camera, "fps", bad)  # past the camera's own check, to reach this one
                FollowConfig("sim://maestro", "maestro", camera)
            else:
                FollowConfig("sim://maestro", "maestro", CameraSettings(), **{path: bad})


def test_a_camera_frame_rate_too_slow_to_follow_is_refused() -> None:
    with pytest.raises(InputError, match=r"frame rate \(--fps\) must be in 1..1000 frames/s, got 0.5"):
        FollowConfig("sim://maestro", "maestro", CameraSettings("synthetic", fps=0.5))


@pytest.mark.parametrize(
    ("texts", "message"),
    [
        (("nan", "0", "300"), "Target X must be in -10000..10000 mm, got nan"),
        (("0", "-inf", "300"), "Target Y must be in -10000..10000 mm, got -inf"),
        (("0", "0", "1e308"), "Target Z must be in (0, 10000] mm, got 1e+308"),
        (("0", "0", "0"), "Target Z must be in (0, 10000] mm, got 0"),
        (("0", "0", "-5"), "Target Z must be in (0, 10000] mm, got -5"),
        (("x", "0", "300"), "Target X: give a number of mm (e.g. 0)"),
    ],
)
def test_the_follow_form_uses_the_same_ranges(texts: tuple[str, str, str], message: str) -> None:
    with pytest.raises(PoseDetectorError) as e:
        read_follow_form(texts, "sim://maestro", "maestro", PanTiltSettings())
    assert str(e.value) == message


def test_the_follow_screen_refuses_a_settings_file_target_it_cannot_follow() -> None:
    # The settings file may hold what the form would refuse (TOML has nan and inf).
    for target, name in (((math.nan, 0.0, 300.0), "target X"), ((0.0, 0.0, math.inf), "target Z")):
        pantilt = PanTiltSettings("sim://maestro", "maestro", 9600, target)
        with pytest.raises(InputError, match=name):
            screen_config(pantilt, "maestro", CameraSettings())
    assert screen_config(PanTiltSettings(), "maestro", CameraSettings()).controller.target_z_mm == 300.0


def test_in_range_numbers_pass_unchanged() -> None:
    c = controller_config(gain=1.0, rate_dps=1000.0, home_rate_dps=1.0, servo_lag_s=2.0, target_z_mm=1e4)
    assert (c.gain, c.rate_dps, c.home_rate_dps, c.servo_lag_s, c.target_z_mm) == (1.0, 1000.0, 1.0, 2.0, 1e4)
    ok = FollowConfig("sim://line", "line", CameraSettings(), baud=300, follow_id=0, banner_timeout_s=60.0)
    assert (ok.baud, ok.follow_id, ok.banner_timeout_s) == (300, 0, 60.0)
    for name, value in itertools.product(("baud", "sim_latency_frames", "follow_id"), (1.5, True)):
        with pytest.raises(InputError, match="a whole number"):
            FollowConfig("sim://line", "line", CameraSettings(), **{name: value})
