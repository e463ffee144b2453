"""One snapshot per screen at 80x24, compared with the files in tests/snapshots/.

Each snapshot is kept twice: ``NAME.txt``, the screen as plain text, always compared; and ``NAME.svg``,
Textual's screenshot with colours, compared when the installed Textual is the version that made it
(``snapshots/TEXTUAL_VERSION``): other versions draw the same screen with slightly different styles.
The live screens read a one-frame synthetic source, so the picture, the table and the text are fixed.

After a deliberate change: ``POSEDETECTOR_UPDATE_SNAPSHOTS=1 pytest tests/test_tui_snapshots.py``, then
look at the new files (``git diff tests/snapshots``) before committing them.
"""

from __future__ import annotations

import asyncio
import dataclasses
import difflib
import os
import re
from pathlib import Path

import pytest
import textual
from textual.widgets import Input

from posedetector.io.settings_file import GenerateSettings, Settings
from posedetector.sources.discovery import synthetic_camera
from posedetector.tui.screens.base import LiveScreen
from posedetector.tui.widgets.preview import Preview
from test_tui_support import FAKE_CAMERA, make_test_app, real_camera_settings, screen_text, wait_for

SNAPSHOTS = Path(__file__).parent / "snapshots"
UPDATE = os.environ.get("POSEDETECTOR_UPDATE_SNAPSHOTS") == "1"
VERSION_FILE = SNAPSHOTS / "TEXTUAL_VERSION"


def normalize_svg(svg: str) -> str:
    """Drop the random ids Rich puts in every export."""
    return re.sub(r"\bterminal-\d+-([\w-]+)", r"terminal-\1", svg)


def check_snapshot(name: str, text: str, svg: str, tmp_path: Path) -> None:
    txt_path, svg_path = SNAPSHOTS / f"{name}.txt", SNAPSHOTS / f"{name}.svg"
    svg = normalize_svg(svg)
    if UPDATE:
        SNAPSHOTS.mkdir(exist_ok=True)
        txt_path.write_text(text)
        svg_path.write_text(svg)
        VERSION_FILE.write_text(textual.__version__ + "\n")
        return
    assert txt_path.exists(), f"no snapshot {txt_path}: make it with POSEDETECTOR_UPDATE_SNAPSHOTS=1"
    expected = txt_path.read_text()
    if text != expected:
        diff = "\n".join(difflib.unified_diff(expected.splitlines(), text.splitlines(), "expected", "actual"))
        raise AssertionError(f"screen {name} changed:\n{diff}")
    if VERSION_FILE.read_text().strip() == textual.__version__:
        actual = tmp_path / f"{name}.svg"
        actual.write_text(svg)
        assert svg == svg_path.read_text(), (
            f"colours or styles of {name} changed: compare {actual} with {svg_path}"
        )


async def settle(pilot, app) -> None:  # noqa: ANN001
    """Wait for the one-frame stream to end and every worker to finish; stop cursor blinking."""
    screen = app.screen
    if isinstance(screen, LiveScreen) and screen.query("#preview"):
        await wait_for(
            pilot,
            lambda: not screen.streaming and (screen.last_frame is not None or screen.source_info is None),
            what="the frame",
        )
    await app.workers.wait_for_complete()
    for box in screen.query(Input):
        box.cursor_blink = False
    await pilot.pause()
    await pilot.pause()
    # The table fills after the first frame and the preview shrinks; its picture is refitted when
    # the resize is handled, which under load can come later: wait until it fits, twice running.
    previews = list(screen.query(Preview))

    def fitted() -> bool:
        return all(p.picture is None or p.picture.area == (p.size.width, p.size.height) for p in previews)

    for _ in range(2):
        await wait_for(pilot, fitted, what="the picture to fit its preview")
        await asyncio.sleep(0.05)
        await pilot.pause()
    await wait_for(pilot, fitted, what="the picture to fit its preview")


@pytest.mark.parametrize(
    ("name", "keys", "settings"),
    [
        ("home", "", None),
        ("home_uncalibrated", "", real_camera_settings()),
        ("camera", "1", None),
        ("calibrate", "2", None),
        ("generate_tags", "3", None),
        ("detect", "4", None),
        ("detect_needs_calibration", "4", real_camera_settings()),
        ("follow", "5", None),
    ],
)
def test_screen_snapshot(
    name: str, keys: str, settings: Settings | None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # the Home screen shows the settings path: keep it short and fixed
    # Generate tags shows where it will write: a fixed absolute folder (nothing is written).
    settings = dataclasses.replace(settings or Settings(), generate=GenerateSettings(out_dir="/work/tags"))

    async def main() -> tuple[str, str]:
        app, _ = make_test_app(
            Path("settings.json"), settings, max_frames=1, cameras=[FAKE_CAMERA, synthetic_camera()]
        )
        async with app.run_test(size=(80, 24)) as pilot:
            if keys:
                await pilot.press(*keys)
            await settle(pilot, app)
            return screen_text(app), app.export_screenshot(title=name)

    text, svg = asyncio.run(main())
    check_snapshot(name, text, svg, tmp_path)
