"""The Calibrate screen, driven headless with Textual's Pilot: capture from the synthetic waving board, solve,
report, save; and calibrate from a folder of views captured before."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest
from textual.widgets import Input, Select, Static

from posedetector.calibration import CaptureSession, PatternSpec, ViewFolder
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings, load_settings
from posedetector.sim.scene import default_camera
from posedetector.sources.synthetic_board import SyntheticBoardSource
from posedetector.tui.screens.calibrate import CalibrateScreen
from posedetector.tui.screens.home import HomeScreen
from posedetector.tui.widgets.path_picker import PathPicker
from test_tui_support import make_test_app, temp_settings, wait_for, widget_text

SIZE = (80, 24)
TRUE_FX = default_camera(640, 480).fx


@pytest.fixture
def settings_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    return temp_settings(tmp_path, monkeypatch)


def test_calibrate_the_synthetic_camera_from_the_waving_board(settings_path: Path) -> None:
    async def main():  # noqa: ANN202
        app, log = make_test_app(settings_path)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("2")
            screen = app.screen
            assert isinstance(screen, CalibrateScreen)
            # The board: a chessboard of 10 x 7 squares (9 x 6 inner corners), 25 mm.
            screen.query_one("#board-kind", Select).value = "chessboard"
            screen.query_one("#squares-x", Input).value = "10"
            screen.query_one("#squares-y", Input).value = "7"
            screen.query_one("#square-mm", Input).value = "25"
            await pilot.pause()
            assert "looks for 9 x 6 inner corners" in widget_text(app, "#board-check")
            assert screen.query_one("#marker-mm", Input).disabled  # ChArUco only
            # The live picture is the synthetic camera's waving board, with the corners drawn.
            await wait_for(
                pilot,
                lambda: (
                    screen.last_view is not None
                    and screen.last_view.spec.kind == "chessboard"
                    and screen.last_view.detection is not None
                ),
                what="the chessboard found in the live picture",
            )
            assert screen.preview.picture is not None
            assert "board found: 54 corners" in str(screen.preview.border_subtitle)
            assert screen.truth is not None and screen.truth.fx == TRUE_FX  # the source's exact model
            screen.query_one("#squares-x", Input).focus()
            await pilot.press("enter")  # Enter on the form starts capturing
            assert screen.mode == "capture"
            board = load_settings(settings_path).settings.board
            assert (board.kind, board.squares_x, board.squares_y, board.square_mm) == (
                "chessboard",
                10,
                7,
                25,
            )
            await wait_for(pilot, lambda: screen.processor.views_kept >= 2, timeout_s=20, what="2 views")
            assert "views kept" in widget_text(app, "#views-count")
            assert "X" in widget_text(app, "#bars") and "Skew" in widget_text(app, "#bars")
            assert "│" in widget_text(app, "#grid")
            last = widget_text(app, "#last-decision")
            assert "kept view" in last or "skipped: " in last, last
            await wait_for(pilot, lambda: screen.processor.views_kept >= 12, timeout_s=30, what="12 views")
            await pilot.press("s")
            await wait_for(pilot, lambda: screen.mode == "report", timeout_s=30, what="the report")
            result = screen.result
            assert result is not None
            assert abs(result.camera.fx - TRUE_FX) / TRUE_FX < 0.01
            assert abs(result.camera.fy - TRUE_FX) / TRUE_FX < 0.01
            summary = widget_text(app, "#report-summary")
            for words in ("Verdict", "RMS", "Held out", "Pose", "true: 457.50"):
                assert words in summary, (words, summary)
            chart = screen.query_one("#report-chart", Static).content.plain
            assert "Error of each view" in chart and f"views 1..{len(result.used)}" in chart
            assert any(block in chart for block in "▁▂▃▄▅▆▇█")
            assert screen.query_one("#report-rejected", Static).content.plain.startswith("Views left out")
            await pilot.press("enter")  # the Save button has the focus
            await wait_for(pilot, lambda: screen.saved_path is not None, what="the file")
            saved = screen.saved_path
            assert saved == (Path("calib_data") / "synthetic.yaml").resolve()
            assert "Saved" in widget_text(app, "#save-result")
            await pilot.press("escape")
            assert isinstance(app.screen, HomeScreen)
            await wait_for(pilot, lambda: app.sources.open_count == 0, what="the source to close")
        return log, saved, result

    log, saved, result = asyncio.run(main())
    model = load_calibration(saved)
    assert model.image_size == (640, 480) and abs(model.fx - result.camera.fx) < 1e-6
    assert load_settings(Path(settings_path)).settings.calibrations == {"synthetic": str(saved)}
    views = sorted(Path("calib_data/views").glob("synthetic-*/view_*.png"))
    assert len(views) >= 12
    assert log.opened >= 1 and log.open_now() == 0


def write_views(folder: Path, spec: PatternSpec, n: int) -> None:
    """Rendered views of the synthetic camera's waving board, kept by the capture core."""
    source = SyntheticBoardSource(CameraSettings("synthetic-board:3", 640, 480, 30.0), spec.geometry())
    with source:
        session = CaptureSession(spec, every=20, max_views=n, sink=ViewFolder(folder, spec, "test", "bench"))
        for _ in session.run(source.frames(), max_frames=4000):
            pass
    assert len(session.kept) == n


def test_calibrate_from_a_folder_registers_it_for_the_camera(settings_path: Path, tmp_path: Path) -> None:
    views = tmp_path / "old views"
    write_views(views, PatternSpec("chessboard", 9, 6, 25.0), 14)
    webcam = Settings(camera=CameraSettings("/dev/video9", 640, 480, 30.0), camera_name="Test Webcam C999")

    async def pick(pilot, app, path: Path) -> None:  # noqa: ANN001
        await pilot.press("f")
        assert isinstance(app.screen, PathPicker)
        app.screen.query_one("#picker-path", Input).value = str(path)
        await pilot.press("enter")

    async def main():  # noqa: ANN202
        app, log = make_test_app(settings_path, webcam)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("2")
            screen = app.screen
            assert isinstance(screen, CalibrateScreen)
            # The webcam is unplugged: the screen says so and points at the folder.
            await wait_for(pilot, lambda: "not connected" in widget_text(app, "#hint"), what="the error")
            assert "Calibrate from a folder" in widget_text(app, "#hint")
            screen.query_one("#from-folder").focus()
            await pilot.press("enter")
            assert isinstance(app.screen, PathPicker)
            app.screen.query_one("#picker-path", Input).value = str(tmp_path / "nowhere")
            await pilot.press("enter")
            await wait_for(pilot, lambda: "does not exist" in widget_text(app, "#hint"))
            screen.query_one("#from-folder").focus()
            await pilot.press("enter")
            app.screen.query_one("#picker-path", Input).value = str(views)
            await pilot.press("enter")
            await wait_for(pilot, lambda: screen.mode == "report", timeout_s=30, what="the report")
            result = screen.result
            assert result is not None and result.viewset.spec.kind == "chessboard"  # from capture.json
            assert abs(result.camera.fx - TRUE_FX) / TRUE_FX < 0.01
            assert "14 of 14 views" in widget_text(app, "#report-summary")
            await pilot.press("s")
            await wait_for(pilot, lambda: screen.saved_path is not None, what="the file")
            first = screen.saved_path
            assert first == (Path("calib_data") / "bench.yaml").resolve()  # the name in capture.json
            assert "calibration of Test Webcam C999" in widget_text(app, "#save-result")
            # Again: the new file replaces the old one, which is kept as a dated backup.
            first.write_text(first.read_text() + "# edited\n")
            await pick(pilot, app, views)
            await wait_for(pilot, lambda: screen.result is not None and screen.mode == "report", timeout_s=30)
            await pilot.press("s")
            await wait_for(pilot, lambda: screen.saved_path is not None, what="the second file")
            saved = widget_text(app, "#save-result")
            assert "The previous file is kept as" in saved, saved
            await pilot.press("escape")
            assert "bench.yaml" in widget_text(app, "#status")  # Home: this camera is calibrated
            assert "Ready" in widget_text(app, "#menu")
        return log, first

    log, first = asyncio.run(main())
    assert load_settings(settings_path).settings.calibrations == {"/dev/video9": str(first)}
    assert load_calibration(first).image_size == (640, 480)
    backups = [p for p in first.parent.glob("bench.*.yaml")]
    assert len(backups) == 1 and "# edited" in backups[0].read_text()
    assert log.open_now() == 0


def test_the_calibrate_screen_imports_no_command() -> None:
    """The screen and its widgets stand on the core and the app layer, never on the CLI's commands."""
    code = (
        "import sys\n"
        "import posedetector.tui.screens.calibrate\n"
        "print(','.join(sorted(m for m in sys.modules if m.startswith('posedetector.commands'))))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "", f"the calibrate screen imports {p.stdout.strip()}"
