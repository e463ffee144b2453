"""The half-block preview, the frame grabber and the recorder, without running the app."""

from __future__ import annotations

import asyncio
import io
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from rich.text import Text
from textual.app import App, ComposeResult

from posedetector.app.live import FrameGrabber, RateMeter, SourceRegistry
from posedetector.app.recording import CSV_COLUMNS, PoseRecorder, RecordingSlot
from posedetector.errors import SourceError
from posedetector.pipeline import FrameResult
from posedetector.pose.single import MarkerPose
from posedetector.sources.base import Frame, FrameSource, SourceInfo
from posedetector.tui.widgets.preview import HALF_BLOCK, Overlay, Preview, fit_cells, make_picture


def cells(picture) -> list[list[tuple[tuple[int, int, int], tuple[int, int, int], str]]]:  # noqa: ANN001
    """(top colour, bottom colour, character) of every cell."""
    out = []
    for strip in picture.strips:
        row = []
        for seg in strip:
            top, bottom = seg.style.color.get_truecolor(), seg.style.bgcolor.get_truecolor()
            row += [(tuple(top), tuple(bottom), ch) for ch in seg.text]
        out.append(row)
    return out


def test_fit_keeps_the_aspect_ratio_with_square_pixels() -> None:
    assert fit_cells(640, 480, 80, 30) == (80, 30)  # 80 x 60 px: 4:3
    assert fit_cells(1280, 720, 80, 30) == (80, 22)  # 16:9 in 80 columns
    assert fit_cells(640, 480, 40, 100) == (40, 15)
    assert fit_cells(640, 480, 0, 10) == (0, 0)


def test_each_cell_is_two_pixels_top_as_foreground_bottom_as_background() -> None:
    image = np.zeros((4, 2, 3), np.uint8)  # BGR
    image[0] = (0, 0, 255)  # row 0 red
    image[1] = (0, 255, 0)  # row 1 green
    image[2] = (255, 0, 0)  # row 2 blue
    image[3] = (255, 255, 255)
    pic = make_picture(image, 2, 2, interpolation=0)
    grid = cells(pic)
    assert (pic.width, pic.height) == (2, 2)
    assert grid[0][0] == ((248, 8, 8), (8, 248, 8), HALF_BLOCK)  # 4-bit quantized, centred in its bin
    assert grid[1][1] == ((8, 8, 248), (248, 248, 248), HALF_BLOCK)
    # Equal neighbours share one segment: two cells, one run per row.
    assert [len(list(s)) for s in pic.strips] == [1, 1]


def test_overlay_lines_are_drawn_at_preview_resolution_and_labels_are_text() -> None:
    image = np.full((480, 640, 3), 128, np.uint8)
    overlay = Overlay(
        lines=[(np.array([[100.0, 100.0], [540.0, 100.0]]), (0, 255, 0), False)],
        dots=[(320.0, 400.0, (0, 0, 255))],
        labels=[(100.0, 200.0, " 42 ")],
    )
    pic = make_picture(image, 64, 24, overlay=overlay)  # 64 x 48 px: 1 px per 10 px
    grid = cells(pic)
    green = (8, 248, 8)
    assert all(grid[5][c][0] == green for c in range(10, 54))  # y=100 -> pixel row 10: top of cell row 5
    assert grid[20][32][0] == (248, 8, 8) or grid[20][32][1] == (248, 8, 8)
    row = "".join(c[2] for c in grid[9])  # the label sits on the row above y=200 (pixel row 20)
    assert row[10:14] == " 42 " and pic.labels == ((10, 9, " 42 "),)


def test_strips_degrade_to_256_colours() -> None:
    rng = np.random.default_rng(0)
    pic = make_picture(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8), 80, 30)
    out = io.StringIO()
    console = Console(file=out, color_system="256", force_terminal=True, width=80)
    for strip in pic.strips:
        console.print(Text.assemble(*((seg.text, seg.style) for seg in strip)))
    text = out.getvalue()
    assert "38;5;" in text and "48;5;" in text and "38;2;" not in text


class ListSource(FrameSource):
    """Frames from a list, optionally failing after them; records the thread that opened and closed it."""

    def __init__(self, n: int, fail: bool = False, delay_s: float = 0.0) -> None:
        self.n, self.fail, self.delay_s = n, fail, delay_s
        self.threads: list[str] = []
        self.closed = False

    def open(self) -> SourceInfo:
        self.threads.append(threading.current_thread().name)
        return SourceInfo("list", 8, 8)

    @property
    def info(self) -> SourceInfo:
        return SourceInfo("list", 8, 8)

    def frames(self) -> Iterator[Frame]:
        for i in range(self.n):
            time.sleep(self.delay_s)
            yield Frame(np.zeros((8, 8, 3), np.uint8), i, i / 10)
        if self.fail:
            raise SourceError("camera unplugged")

    def close(self) -> None:
        self.threads.append(threading.current_thread().name)
        self.closed = True


def test_grabber_keeps_only_the_newest_frame_and_closes_in_its_thread() -> None:
    source = ListSource(50)
    grabber = FrameGrabber(source, "list").start()
    assert grabber.wait_open(lambda: False) is not None
    deadline = time.monotonic() + 5
    while not grabber.closed and time.monotonic() < deadline:
        time.sleep(0.01)
    last = grabber.next_frame(0.5)
    assert last is not None and last.frame.index == 49  # the backlog was dropped
    assert grabber.next_frame(0.05) is None and grabber.finished
    assert source.closed and source.threads[0] == source.threads[1] == "grab-list"


def test_grabber_stop_releases_a_running_source_and_reports_errors() -> None:
    source = ListSource(10_000, delay_s=0.005)
    registry = SourceRegistry()
    grabber = FrameGrabber(source).start()
    registry.add(grabber)
    grabber.wait_open(lambda: False)
    assert registry.open_count == 1
    assert grabber.stop(2.0) and source.closed and registry.open_count == 0
    failing = FrameGrabber(ListSource(2, fail=True)).start()
    failing.wait_open(lambda: False)
    deadline = time.monotonic() + 5
    while not failing.closed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert isinstance(failing.error, SourceError) and failing.finished is False  # 1 frame still to take


def test_rate_meter() -> None:
    meter = RateMeter(window_s=2.0)
    for i in range(21):
        meter.tick(100.0 + i * 0.1)
    assert meter.rate() == pytest.approx(10.0)


def result(index: int) -> FrameResult:
    pose = MarkerPose(
        7,
        "DICT_6X6_250",
        50.0,
        np.zeros((4, 2)),
        np.array([np.pi, 0, 0]),
        np.array([10.0, -20.0, 400.0]),
        0.05,
    )
    return FrameResult(Frame(np.zeros((2, 2), np.uint8), index, index / 30), [pose], 3.0)


def test_recorder_writes_the_jsonl_contract_and_a_csv_row_per_marker(tmp_path: Path) -> None:
    rec = PoseRecorder(tmp_path / "rec", "run")
    rec(result(0))
    rec(result(1))
    summary = rec.close()
    lines = [json.loads(s) for s in summary.jsonl.read_text().splitlines()]
    assert [x["frame"] for x in lines] == [0, 1] and lines[0]["markers"][0]["tvec_mm"] == [10.0, -20.0, 400.0]
    rows = summary.csv.read_text().splitlines()
    assert rows[0].split(",") == list(CSV_COLUMNS) and len(rows) == 3
    assert rows[1].split(",")[6:9] == ["10.000", "-20.000", "400.000"]
    assert (summary.frames, summary.rows) == (2, 2)


def test_two_recordings_started_in_the_same_second_keep_both(tmp_path: Path) -> None:
    first = PoseRecorder(tmp_path)
    first(result(0))
    first.close()
    second = PoseRecorder(tmp_path)  # the same second, or a clock set back: never over the first
    second(result(1))
    second.close()
    assert first.jsonl_path != second.jsonl_path and first.csv_path != second.csv_path
    assert json.loads(first.jsonl_path.read_text())["frame"] == 0
    assert json.loads(second.jsonl_path.read_text())["frame"] == 1
    assert len(list(tmp_path.glob("*.jsonl"))) == 2 and len(list(tmp_path.glob("*.csv"))) == 2


def test_recording_slot_ignores_writes_when_stopped(tmp_path: Path) -> None:
    slot = RecordingSlot()
    slot.write(result(0))  # nothing recording: no error
    rec = slot.start(tmp_path)
    slot.write(result(1))
    summary = slot.stop()
    assert summary is not None and summary.frames == 1 and rec.jsonl_path.exists()
    assert slot.stop() is None


async def _preview_app_run(image: np.ndarray) -> list[tuple]:
    class One(App):
        CSS = "Preview { border: round white; width: 42; height: 100%; }"

        def compose(self) -> ComposeResult:
            yield Preview(id="p")

    seen = []
    app = One()
    async with app.run_test(size=(60, 24)) as pilot:
        preview = app.query_one(Preview)
        await pilot.pause()
        preview.show_image(image)
        for size in ((60, 24), (60, 14)):
            await pilot.resize_terminal(*size)
            await pilot.pause()
            await pilot.pause()
            pic = preview.picture
            top = (preview.size.height - pic.height) // 2
            last = preview.render_line(top + pic.height - 1)
            colours = {seg.style.bgcolor.get_truecolor() for seg in last if seg.style and seg.style.bgcolor}
            seen.append((tuple(preview.size), pic.area, pic.width, pic.height, colours))
    return seen


def test_the_picture_fits_inside_the_preview_border_and_refits_on_resize() -> None:
    # A 4:3 frame whose bottom rows are red: the whole picture, red row included, is drawn inside
    # the border (it was once made for the outer size, and lost its last rows and columns).
    image = np.zeros((480, 640, 3), np.uint8)
    image[-24:] = (0, 0, 255)
    seen = asyncio.run(_preview_app_run(image))
    for size, area, width, height, colours in seen:
        assert area == size and width <= size[0] and height <= size[1]
        assert any(c[0] > 200 and c[2] < 50 for c in colours), colours
    assert [s for s, *_ in seen] == [(40, 22), (40, 12)]  # inside the border; then it shrank
