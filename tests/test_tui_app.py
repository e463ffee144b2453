"""The operator's app, driven headless through its screens with Textual's Pilot (no mocks of the app)."""

from __future__ import annotations

import asyncio
import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from textual.widgets import Checkbox, ContentSwitcher, DataTable, Input, RadioButton, Select

from calibration_helpers import pinhole_calibration
from posedetector.app.recording import CSV_COLUMNS
from posedetector.geometry.transforms import euler_zyx_deg, rvec_to_matrix
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings, load_settings
from posedetector.sources.discovery import synthetic_camera
from posedetector.tui.screens.camera import CameraScreen
from posedetector.tui.screens.detect import DetectScreen
from posedetector.tui.screens.home import HomeScreen
from posedetector.tui.screens.tags import TagsScreen
from posedetector.tui.widgets.path_picker import PathPicker
from test_tui_support import (
    FAKE_CAMERA,
    make_test_app,
    real_camera_settings,
    screen_text,
    temp_settings,
    wait_for,
    widget_text,
)

SIZE = (80, 24)


@pytest.fixture
def settings_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    return temp_settings(tmp_path, monkeypatch)


def run(coro) -> None:  # noqa: ANN001
    asyncio.run(coro)


def row_values(table: DataTable, key: str) -> list[float]:
    return [float(str(cell)) for cell in table.get_row(key)]


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


# ---------------------------------------------------------------------------------------------- Home


def test_home_says_what_each_item_needs(settings_path: Path) -> None:
    async def main() -> None:
        app, log = make_test_app(settings_path, real_camera_settings())
        async with app.run_test(size=SIZE) as pilot:
            assert isinstance(app.screen, HomeScreen)
            menu = widget_text(app, "#menu")
            assert "4 Detect pose (eye-to-hand) Calibrate first: no calibration for this camera" in menu
            assert "Needed before Detect and Follow" in menu
            status = widget_text(app, "#status")
            assert "Test Webcam C999" in status and "1280x720 @ 30 fps" in status
            assert "missing: this camera has no calibration yet" in status
            assert str(settings_path) in status.replace(" ", "")
            await pilot.press("escape")  # Escape on Home does not quit, it says how
            assert isinstance(app.screen, HomeScreen) and "q quits" in widget_text(app, "#hint")
        assert log.opened == 0

    run(main())


def test_demo_uses_the_synthetic_camera_without_changing_the_saved_one(settings_path: Path) -> None:
    from posedetector.io.settings import CameraSettings

    async def main() -> None:
        app, _ = make_test_app(
            settings_path, real_camera_settings(), session_camera=CameraSettings("synthetic", 640, 480, 30.0)
        )
        async with app.run_test(size=SIZE):
            assert "Ready: the synthetic scene's markers" in widget_text(app, "#menu")
            app.update_settings(recordings_dir="elsewhere")
        saved = load_settings(settings_path).settings
        assert saved.camera.source == "/dev/video9" and saved.recordings_dir == "elsewhere"

    run(main())


# ---------------------------------------------------------------------------------------------- Camera


def test_camera_screen_lists_by_name_previews_and_saves_the_choice(settings_path: Path) -> None:
    async def main() -> None:
        app, log = make_test_app(
            settings_path, real_camera_settings(), cameras=[FAKE_CAMERA, synthetic_camera()]
        )
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("1")
            screen = app.screen
            assert isinstance(screen, CameraScreen)
            # The saved webcam is unplugged: the screen says so instead of failing later.
            await wait_for(pilot, lambda: "not connected" in widget_text(app, "#hint"), what="the open error")
            await wait_for(pilot, lambda: len(screen.cameras) == 2, what="the camera list")
            listing = widget_text(app, "#cameras")
            assert "Test Webcam C999 /dev/video9 · MJPG 1280x720@30" in listing
            assert "Synthetic camera" in listing
            # Ask for 480p, then pick the synthetic camera with the keyboard.
            screen.query(RadioButton).first().value = True
            await pilot.pause()
            await pilot.press("down", "enter")
            await wait_for(pilot, lambda: screen.source_info is not None, what="the synthetic camera to open")
            await wait_for(pilot, lambda: screen.preview.frames_shown >= 2, what="live frames")
            assert screen.preview.picture is not None and screen.preview.picture.width > 10
            obtained = widget_text(app, "#obtained")
            assert "Obtained 640x480 @ 6 fps" in obtained and "asked 640x480 @ 30 fps" in obtained
            assert "Saved as your camera: Synthetic camera" in widget_text(app, "#hint")
            assert "Synthetic camera (built-in renderer) (in use)" in widget_text(app, "#cameras")
            saved = load_settings(settings_path).settings
            assert (saved.camera.source, saved.camera.width, saved.camera.height) == ("synthetic", 640, 480)
            assert saved.camera_name == "Synthetic camera (built-in renderer)"
            await pilot.press("escape")
            assert isinstance(app.screen, HomeScreen)
            await wait_for(pilot, lambda: log.open_now() == 0, what="the source to close")
            assert "Ready: the synthetic scene's markers" in widget_text(app, "#menu")
        assert log.opened >= 1 and log.open_now() == 0 and app.sources.open_count == 0

    run(main())


def test_camera_errors_say_the_apps_way_out_not_the_command_lines(
    settings_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The core's errors carry a hint worded for the command line and for the app: the app shows its own."""
    from posedetector.sources import camera as camera_mod

    class Silent:
        """A camera that opens and never delivers a frame."""

        def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
            return True

        def set(self, prop: int, value: float) -> bool:
            return True

        def read(self) -> tuple[bool, None]:
            return False, None

        def release(self) -> None:
            pass

    gone = Settings(camera=CameraSettings("/dev/video77", 640, 480, 30.0), camera_name="Gone Webcam")

    async def main() -> None:
        app, log = make_test_app(settings_path, gone, real_cameras=True)
        async with app.run_test(size=(200, 30)) as pilot:
            await pilot.press("1")
            await wait_for(pilot, lambda: "not found" in widget_text(app, "#hint"), what="the open error")
            assert widget_text(app, "#hint").startswith(
                "camera /dev/video77 not found. Choose another camera (the synthetic one always works)."
            )
            monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
            monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: Silent())
            await pilot.press("escape", "1")
            await wait_for(pilot, lambda: "no frame" in widget_text(app, "#hint"), what="the no-frame error")
            assert widget_text(app, "#hint").startswith(
                "camera /dev/video77 opened but delivered no frame: is it used by another program? Otherwise "
                "try another mode (a lower resolution) or choose another camera. Choose another camera"
            )
            shown = screen_text(app)
            assert "posedetector cameras" not in shown and "--fourcc" not in shown and "--source" not in shown
        assert log.open_now() == 0

    run(main())


# ---------------------------------------------------------------------------------------------- Tags


def test_generate_a_tag_and_the_file_decodes_to_its_id(settings_path: Path, tmp_path: Path) -> None:
    async def main() -> None:
        app, log = make_test_app(settings_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("3")
            screen = app.screen
            assert isinstance(screen, TagsScreen)
            screen.query_one("#dictionary", Select).value = "DICT_4X4_50"
            screen.query_one("#ids", Input).value = "60"
            await pilot.pause()
            assert "id 60 is out of range for DICT_4X4_50: valid ids are 0..49" in widget_text(app, "#check")
            screen.query_one("#ids", Input).value = "7"
            screen.query_one("#size-px", Input).value = "240"
            screen.query_one("#marker-mm", Input).value = "40"
            screen.query_one("#fmt-svg", Checkbox).value = False
            screen.query_one("#fmt-pdf", Checkbox).value = False
            screen.query_one("#out-dir", Input).value = str(tmp_path / "printed")
            await pilot.pause()
            assert "1 PNG file (1 marker)" in widget_text(app, "#check")
            assert screen.preview.picture is not None  # the marker is previewed before writing
            screen.query_one("#ids", Input).focus()
            await pilot.press("enter")
            await wait_for(pilot, lambda: "Done" in widget_text(app, "#hint"), what="the files")
            png = tmp_path / "printed" / "DICT_4X4_50_id7.png"
            assert str(png) in widget_text(app, "#written").replace(" ", "")
        image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
        assert image is not None and image.shape == (240 + 2 * 40, 240 + 2 * 40)
        detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
        _, ids, _ = detector.detectMarkers(
            cv2.copyMakeBorder(image, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
        )
        assert ids is not None and ids.ravel().tolist() == [7]
        saved = load_settings(settings_path).settings
        assert (saved.tags.dictionary, saved.tags.marker_mm) == ("DICT_4X4_50", 40.0)
        assert (saved.generate.ids, saved.generate.size_px, saved.generate.formats) == ("7", 240, ("png",))
        assert log.opened == 0

    run(main())


# ---------------------------------------------------------------------------------------------- Detect


def test_detect_shows_the_rendered_markers_pose_and_records_it(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, log = make_test_app(settings_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("4")
            screen = app.screen
            assert isinstance(screen, DetectScreen)

            def seen(marker_id: int) -> bool:
                r = screen.last_result
                return r is not None and marker_id in [m.marker_id for m in r.markers]

            await wait_for(pilot, lambda: seen(7) and seen(23), what="markers 7 and 23")
            await pilot.press("p")  # freeze the table on one frame
            result = screen.last_result
            assert result is not None and result.frame.truth is not None
            table = screen.query_one("#poses", DataTable)
            for marker_id in (7, 23):
                rvec, tvec = result.frame.truth[marker_id]
                values = row_values(table, str(marker_id))
                assert values[0] == marker_id
                assert np.allclose(values[1:4], tvec, atol=0.01 * tvec[2]), (values, tvec)
                r = rvec_to_matrix(rvec)
                for shown, true in zip(values[4:7], euler_zyx_deg(r.T), strict=True):
                    assert angle_diff(shown, true) < 2.0
                assert 0 <= values[7] < 0.5
            info = widget_text(app, "#detect-info")
            assert "fps shown" in info and "ms detect+pose" in info and "calibration: exact" in info
            # c: x, y, z of the camera in the marker frame, as the original showed.
            await pilot.press("c")
            rvec, tvec = result.frame.truth[7]
            shown = next(m for m in result.markers if m.marker_id == 7)
            # The table shows the (filtered) pose's own −Rᵀt; against the truth it is off by the
            # filter's lag times the ~0.5 m lever arm, so compare with the truth loosely.
            assert np.allclose(row_values(table, "7")[1:4], shown.cam2marker_mm, atol=0.06)
            assert np.allclose(shown.cam2marker_mm, -rvec_to_matrix(rvec).T @ tvec, atol=0.02 * tvec[2])
            assert "camera in marker" in str(table.border_title)
            # m: the model fit for the next frames, and back.
            assert "corners: edge fit" in widget_text(app, "#detect-info")
            await pilot.press("p", "m")
            assert screen.processor is not None and screen.processor.pipeline.detector.refine == "model"
            assert "corners: model fit" in widget_text(app, "#detect-info")
            shown_before = screen.last_result
            await wait_for(pilot, lambda: screen.last_result is not shown_before, what="a model-fit frame")
            await pilot.press("m", "p")
            assert screen.processor.pipeline.detector.refine == "edges"
            # r records the stream to JSON lines and CSV.
            await pilot.press("p", "r")
            await wait_for(pilot, lambda: (screen.recording.active and screen.recording.active.frames) >= 3)
            await pilot.press("r")
            assert screen.recording.active is None
            await pilot.press("s")
            await wait_for(pilot, lambda: "Saved the picture" in widget_text(app, "#hint"))
        jsonl = sorted(Path("recordings").glob("poses-*.jsonl"))
        rows = [json.loads(line) for line in jsonl[0].read_text().splitlines()]
        assert len(rows) >= 3 and {m["id"] for m in rows[0]["markers"]} >= {7, 23}
        assert rows[0]["markers"][0]["tvec_mm"] and "euler_deg" in rows[0]["markers"][0]
        with open(jsonl[0].with_suffix(".csv"), newline="") as f:
            table_rows = list(csv.reader(f))
        assert tuple(table_rows[0]) == CSV_COLUMNS and len(table_rows) > 3
        assert {int(r[3]) for r in table_rows[1:]} >= {7, 23}
        picture = cv2.imread(str(sorted(Path("recordings").glob("frame-*.png"))[0]))
        assert picture.shape == (480, 640, 3)
        return log

    log = asyncio.run(main())
    assert log.open_now() == 0  # released once the app's threads have finished


def test_detect_refuses_without_calibration_and_offers_the_synthetic_camera(settings_path: Path) -> None:
    async def main() -> None:
        app, log = make_test_app(settings_path, real_camera_settings())
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("4")
            screen = app.screen
            assert isinstance(screen, DetectScreen)
            assert screen.query_one("#detect-switcher", ContentSwitcher).current == "needs-calibration"
            text = widget_text(app, "#needs-text")
            assert "Detect needs a calibrated camera" in text and "This camera has no calibration yet" in text
            options = widget_text(app, "#needs-options")
            assert "Calibrate this camera" in options and "Load a calibration file" in options
            assert log.requested == [] and app.sources.opened == 0  # nothing was opened
            await pilot.press("enter")  # the focused button: Use the synthetic camera
            await wait_for(pilot, lambda: screen.last_result is not None, what="synthetic detection")
            assert log.requested[-1].source == "synthetic"
        assert load_settings(settings_path).settings.camera.source == "/dev/video9"  # not changed by that

    run(main())


def test_detect_loads_an_existing_calibration_file(settings_path: Path, tmp_path: Path) -> None:
    calib = pinhole_calibration(tmp_path / "webcam.yaml", 1280, 720, focal_px=900.0)

    async def main() -> None:
        app, log = make_test_app(settings_path, real_camera_settings())
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("4")
            screen = app.screen
            screen.query_one("#load-calibration").focus()
            await pilot.press("enter")
            assert isinstance(app.screen, PathPicker)
            app.screen.query_one("#picker-path", Input).value = str(tmp_path / "missing.yaml")
            await pilot.press("enter")
            await wait_for(pilot, lambda: "Not loaded" in widget_text(app, "#hint"))
            screen.query_one("#load-calibration").focus()
            await pilot.press("enter")
            app.screen.query_one("#picker-path", Input).value = str(calib)
            await pilot.press("enter")
            # Now it tries the (unplugged) webcam with that calibration and says what went wrong.
            await wait_for(pilot, lambda: "not connected" in widget_text(app, "#hint"), what="the open error")
            assert log.requested[-1].source == "/dev/video9"
            await pilot.press("escape")
            assert "webcam.yaml" in widget_text(app, "#status")
            assert "Ready: DICT_6X6_250" in widget_text(app, "#menu")
        assert load_settings(settings_path).settings.calibrations == {"/dev/video9": str(calib)}

    run(main())


# ---------------------------------------------------------------------------------------------- keys


def test_escape_goes_back_and_q_quits_but_is_typed_in_a_box(settings_path: Path) -> None:
    async def main() -> None:
        app, _ = make_test_app(settings_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("3")
            assert isinstance(app.screen, TagsScreen) and isinstance(app.focused, Input)
            await pilot.press("q")
            assert app.is_running and app.screen.query_one("#ids", Input).value == "q"  # typed, not quit
            await pilot.press("f1")
            assert "Write markers to print" in screen_text(app)
            await pilot.press("escape")
            assert isinstance(app.screen, TagsScreen)
            await pilot.press("escape")
            assert isinstance(app.screen, HomeScreen)
            await pilot.press("5")
            assert "Keep the marker at" in screen_text(app)
            await pilot.press("q")
        assert app.return_code == 0

    run(main())


def test_quitting_while_detecting_closes_the_source(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, log = make_test_app(settings_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("4")
            await wait_for(pilot, lambda: app.screen.last_result is not None)
            assert log.open_now() == 1
            await pilot.press("q")
        return log

    log = asyncio.run(main())
    assert log.opened == 1 and log.open_now() == 0


def test_space_is_the_emergency_stop_everywhere_once_something_moves(settings_path: Path) -> None:
    async def main() -> None:
        app, _ = make_test_app(settings_path)
        stops: list[str] = []
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("3", "space")  # nothing moves: Space is just typed into the box
            assert app.screen.query_one("#ids", Input).value == " "
            remove = app.add_stopper("pan-tilt", lambda: stops.append("stop"))
            await pilot.press("space")  # priority over the text box
            assert stops == ["stop"] and app.screen.query_one("#ids", Input).value == " "
            await pilot.press("escape", "space")
            assert stops == ["stop", "stop"]
            remove()
            await pilot.press("q")
        assert stops == ["stop", "stop"]  # removed before quitting: not called again

    run(main())


@pytest.mark.parametrize("size", [(80, 24), (120, 40)])
def test_every_screen_fits_the_terminal(settings_path: Path, size: tuple[int, int]) -> None:
    async def main() -> None:
        app, _ = make_test_app(settings_path, max_frames=1)
        async with app.run_test(size=size) as pilot:
            for key, words in (("1", "Resolution"), ("2", "Calibrat"), ("3", "Folder"), ("4", "err px")):
                await pilot.press(key)
                await pilot.pause()
                text = screen_text(app)
                assert words in text, text
                assert "esc Back" in text.splitlines()[-1]  # the footer is on screen
                await pilot.press("escape")
        assert math.isclose(app.return_code or 0, 0)

    run(main())


HANGUP_CHILD = """
import sys
sys.path.insert(0, {tests!r})
from pathlib import Path
import test_tui_support as s

original = s.LoggedSource.close


def close(self):
    original(self)
    Path({closed!r}).write_text("closed")


s.LoggedSource.close = close
app, _ = s.make_test_app(Path({settings!r}))
app.run()
"""


def test_a_dropped_terminal_releases_the_source_and_exits(tmp_path: Path) -> None:
    """An ssh session that drops hangs the terminal up: the app must not linger with the camera open."""
    import os
    import pty
    import re
    import select
    import sys
    import time

    closed = tmp_path / "closed"
    script = tmp_path / "child.py"
    script.write_text(
        HANGUP_CHILD.format(
            tests=str(Path(__file__).parent), closed=str(closed), settings=str(tmp_path / "settings.json")
        )
    )
    pid, fd = pty.fork()
    if pid == 0:
        os.environ.update(TERM="xterm-256color")
        os.execv(sys.executable, [sys.executable, str(script)])
    seen = b""

    def read_until(text: bytes, timeout_s: float) -> bool:
        nonlocal seen
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if select.select([fd], [], [], 0.05)[0]:
                try:
                    seen = (seen + os.read(fd, 65536))[-20000:]
                except OSError:
                    return False
                if text in re.sub(rb"\x1b\[[0-9;?<>=]*[ -/]*[@-~]", b"", seen):
                    return True
        return False

    try:
        assert read_until(b"What do you want to do?", 30.0), "the app did not start"
        os.write(fd, b"4")
        assert read_until(b"fps shown", 30.0), "detection did not start"
    finally:
        os.close(fd)  # the terminal goes away: the kernel sends SIGHUP
    deadline = time.monotonic() + 15
    status = None
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        raise AssertionError("the app was still running 15 s after its terminal hung up")
    assert closed.read_text() == "closed"
    assert os.waitstatus_to_exitcode(status) == 129
