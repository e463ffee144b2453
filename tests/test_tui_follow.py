"""The Follow screen, driven headless with Textual's Pilot: the synthetic camera riding the simulated
pan-tilt, the emergency stop, leaving and quitting (servos home, port closed), faults shown as messages,
and the refusal without a calibration."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
from textual.widgets import Input, Select

from posedetector.app.follow_session import OTHER_PORT
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings, load_settings
from posedetector.tui.screens.follow import FollowScreen
from posedetector.tui.screens.home import HomeScreen
from test_tui_support import make_test_app, real_camera_settings, temp_settings, wait_for, widget_text

SIZE = (80, 24)
# The synthetic camera on the pan-tilt renders and detects every frame: 10 fps keeps the app responsive.
SYNTHETIC_10FPS = Settings(camera=CameraSettings("synthetic", 640, 480, 10.0))
HOME_QUARTER_US = 1500 * 4
"""A Maestro target (quarter-µs) of 1500 µs: the servos' home (0°) with the default calibration."""


@pytest.fixture
def settings_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    return temp_settings(tmp_path, monkeypatch)


def bearing_error(screen: FollowScreen) -> float | None:
    step = screen.last_step
    if step is None or step.output.bearing_error_deg is None:
        return None
    return math.hypot(*step.output.bearing_error_deg)


def converged(screen: FollowScreen) -> bool:
    err = bearing_error(screen)
    return (
        screen.last_step is not None
        and screen.last_step.output.state.value == "track"
        and err is not None
        and err < 1.0
    )


def test_follow_with_the_simulated_pantilt_and_the_emergency_stop(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, _ = make_test_app(settings_path, SYNTHETIC_10FPS)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("5")
            screen = app.screen
            assert isinstance(screen, FollowScreen)
            assert screen.query_one("#port", Select).value == "sim://maestro"
            screen.query_one("#target-z", Input).value = "450"
            screen.query_one("#target-x", Input).focus()
            await pilot.press("enter")  # Enter in the form starts following
            session = screen.session
            assert session is not None and screen.following
            assert app.has_class("-moving")  # the "Space: EMERGENCY STOP" banner shows
            await wait_for(pilot, lambda: converged(screen), timeout_s=20, what="the marker to be centred")
            frames = screen.last_step.result.frame.index
            assert frames <= 30, f"took {frames} frames to come within 1 degree"
            status = widget_text(app, "#follow-status")
            assert "TRACK following marker 7" in status and "Pan" in status and "Tilt" in status
            assert "mm from Z" in status
            assert "STOP" in widget_text(app, "#estop")
            pan, tilt = screen.last_step.pantilt_deg
            assert (
                pan is not None and pan > 5 and tilt is not None and tilt < -5
            )  # it turned toward the marker
            assert load_settings(settings_path).settings.pantilt.target_offset_mm == (0.0, 0.0, 450.0)
            await pilot.press("space")
            assert session.halted and session.stopped == "servos homing"
            assert session.driver.commanded_deg == (0.0, 0.0)
            assert [ch.target for ch in session.device.channels[:2]] == [HOME_QUARTER_US] * 2
            await wait_for(pilot, lambda: not session.driver.is_open, what="the port to close")
            await wait_for(pilot, lambda: not screen.following, what="the screen to say it stopped")
            assert "EMERGENCY STOP: servos homing" in widget_text(app, "#follow-status")
            assert not app.has_class("-moving")
            # Start again, then leave the screen: following stops, the servos home, the port closes.
            screen.query_one("#start-stop").focus()
            await pilot.press("enter")
            second = screen.session
            assert second is not session and screen.following
            await wait_for(
                pilot, lambda: second.moved and screen.last_step is not None, what="following again"
            )
            await pilot.press("escape")
            assert isinstance(app.screen, HomeScreen)
            assert second.stopped == "servos homing" and second.driver.commanded_deg == (0.0, 0.0)
            await wait_for(pilot, lambda: not second.driver.is_open, what="the port to close")
            await wait_for(pilot, lambda: app.sources.open_count == 0, what="the camera to be released")
            assert not app.has_class("-moving") and not app._stoppers

    asyncio.run(main())


def test_quitting_while_following_homes_the_servos_and_closes_the_port(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, _ = make_test_app(settings_path, SYNTHETIC_10FPS)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("5", "enter")
            screen = app.screen
            await wait_for(pilot, lambda: screen.last_step is not None, what="the first step")
            session = screen.session
            await pilot.press("q")
        return app, session

    app, session = asyncio.run(main())
    assert session.stopped == "servos homing" and session.driver.commanded_deg == (0.0, 0.0)
    assert app.close_sources(5.0)
    assert not session.driver.is_open


def test_faults_are_messages_and_the_servos_are_made_safe(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, _ = make_test_app(settings_path, SYNTHETIC_10FPS)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("5")
            screen = app.screen
            for url, words, servos in (
                ("sim://maestro?unplug_after=40", "disconnected (unplugged?)", "servos left as they were"),
                # The board still hears us (it relaxes) but garbles every reply, the acknowledgement too.
                ("sim://line?garble_after=25", "garbled reply", "told the servos to relax, not acknowledged"),
            ):
                screen.query_one("#port", Select).value = OTHER_PORT
                await pilot.pause()
                other = screen.query_one("#port-other", Input)
                assert other.display
                other.value = url
                other.focus()
                before = screen.session
                await pilot.press("enter")
                # Enter started a session for this port. (Not `screen.following`: on a fast run the
                # fault can already have stopped it by the time the key press returns.)
                assert screen.session is not before and screen.session is not None
                assert screen.session.config.port == url
                assert screen.query_one("#protocol", Select).value == url[6:].split("?")[0]
                await wait_for(pilot, lambda: not screen.following, timeout_s=20, what=f"the fault of {url}")
                status = widget_text(app, "#follow-status")
                assert "Stopped by a fault" in status and words in status and servos in status, status
                assert "Stopped by a fault" in widget_text(app, "#hint")
                assert words in screen.preview.message  # the picture gives way to the message
                assert "Traceback" not in status and "unexpected error" not in status
                assert isinstance(app.screen, FollowScreen) and not app.has_class("-moving")
                assert not screen.session.driver.is_open
                if "line" in url:
                    assert screen.session.device.pulses_us() == [0.0, 0.0]  # relaxed: no pulses
            assert app.sources.open_count == 0

    asyncio.run(main())


def test_follow_refuses_without_calibration_and_offers_the_synthetic_camera(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, log = make_test_app(settings_path, real_camera_settings())
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("5")
            screen = app.screen
            assert isinstance(screen, FollowScreen)
            text = widget_text(app, "#follow-needs-text")
            assert "Follow needs a calibrated camera" in text and "no calibration yet" in text
            assert "Calibrate this camera" in widget_text(app, "#follow-needs-options")
            await pilot.press("enter")  # the focused button: Use the synthetic camera
            assert screen.camera is not None and screen.camera.source == "synthetic"
            assert "Start following" in widget_text(app, "#start-stop")
            assert log.requested == []  # nothing was opened before Start
        assert load_settings(settings_path).settings.camera.source == "/dev/video9"

    asyncio.run(main())
