"""``posedetector capture``: keep the calibration views worth keeping from a camera (or any source)."""

from __future__ import annotations

import argparse
from pathlib import Path

from posedetector.calibration import (
    DEFAULT_MAX_BLUR_PX,
    CalibrationError,
    CaptureProgress,
    CaptureSession,
    PatternSpec,
    ViewFolder,
    format_bars,
    format_grid,
)
from posedetector.calibration.capture import KEPT, NOT_FOUND
from posedetector.commands.calibrate import add_pattern_args, pattern_flags, pattern_spec
from posedetector.commands.common import add_source_args, camera_settings
from posedetector.errors import InputError
from posedetector.io.calibration_files import safe_name
from posedetector.io.settings import CameraSettings
from posedetector.sources import FrameSource, make_source
from posedetector.sources.spec import SYNTHETIC_BOARD, SourceSpec
from posedetector.sources.synthetic_board import SyntheticBoardSource

GRID_EVERY = 5
"""Print the coverage grid after every this many kept views."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "capture",
        help="capture calibration views: keeps sharp, varied views of the board and shows the coverage",
        description="Look at one frame in --every; keep it as a view when the board is found, sharp and "
        "different enough from the views already kept (ROS camera_calibration's X / Y / Size / Skew). "
        "Views go to a new folder (never over old files). Wave the board slowly: across the whole "
        "image, into the corners, near and far, tilted up to about 45 degrees. Ctrl+C stops.",
    )
    add_source_args(p)
    p.set_defaults(source=SYNTHETIC_BOARD)
    src = p._option_string_actions["--source"]
    src.help = (
        f"{SYNTHETIC_BOARD}[:SEED] (default: a synthetic board waved in front of the synthetic camera, "
        "showing the board of the flags below), a camera index or /dev/videoN, picamera2[:N], a video file "
        "or a folder"
    )
    p._option_string_actions[
        "--realtime"
    ].help = "pace synthetic and file sources at their frame rate (default off)"
    add_pattern_args(p)
    p.add_argument("--out", required=True, metavar="DIR", help="new (or empty) folder for the views")
    p.add_argument("--every", type=int, default=30, help="look at one frame in N (default 30)")
    p.add_argument("--max-views", type=int, default=40, help="stop after keeping N views (default 40)")
    p.add_argument("--max-frames", type=int, help="stop after N frames from the source")
    p.add_argument(
        "--max-blur-px",
        type=float,
        default=DEFAULT_MAX_BLUR_PX,
        help=f"skip frames whose edges are wider than this (default {DEFAULT_MAX_BLUR_PX:g} px)",
    )
    p.add_argument("--name", help="camera name recorded for 'calibrate' (default: from the source)")
    p.set_defaults(func=run)


SYNTHETIC_CHESSBOARD = {"pattern": "chessboard", "cols": 9, "rows": 6, "square_mm": 25.0}
SYNTHETIC_CHARUCO = {"pattern": "charuco", "cols": 5, "rows": 7, "square_mm": 40.0, "marker_mm": 20.0}


def open_source(settings: CameraSettings, spec: PatternSpec) -> FrameSource:
    """The synthetic waving board shows the board being captured; anything else is ``make_source``."""
    if SourceSpec.parse(settings.source).kind == SYNTHETIC_BOARD:
        return SyntheticBoardSource(settings, spec.geometry())
    return make_source(settings)


def _camera_name(settings: CameraSettings, extra: dict) -> str:
    """A name for calib_data/<name>.yaml: the Pi camera model, video0 for /dev/video0 or 0, a file stem."""
    if extra.get("camera_name") or extra.get("model"):
        return safe_name(str(extra.get("camera_name") or extra["model"]))
    source = SourceSpec.parse(settings.source)
    if source.kind == "camera":
        return f"video{source.number}"
    return safe_name(Path(str(source)).name.split(".")[0] or "camera")


def run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames} must be at least 1")
    if not args.max_blur_px > 0:
        raise InputError(f"--max-blur-px {args.max_blur_px:g} must be positive")
    settings = camera_settings(args, realtime_default=False)
    # The synthetic waving board shows whatever board is asked for: with no board flags, a
    # common one, so `posedetector capture` works on a machine without camera or board.
    board_defaults = None
    if SourceSpec.parse(settings.source).kind == SYNTHETIC_BOARD:
        board_defaults = SYNTHETIC_CHARUCO if args.pattern == "charuco" else SYNTHETIC_CHESSBOARD
    spec = pattern_spec(args, board_defaults)
    source = open_source(settings, spec)
    folder_arg = args.out
    with source:
        info = source.info
        name = safe_name(args.name) if args.name else _camera_name(settings, info.extra)
        folder = ViewFolder(folder_arg, spec, info.description, name)
        session = CaptureSession(spec, args.every, args.max_views, args.max_blur_px, sink=folder)
        print(
            f"capturing {spec.describe()} from {info.description} ({info.width}x{info.height}) "
            f"into {folder.path}"
        )
        print(f"looking at one frame in {args.every}; stops at {args.max_views} views (Ctrl+C stops earlier)")
        last: CaptureProgress | None = None
        found = 0
        try:
            for progress in session.run(source.frames(), args.max_frames):
                last = progress
                found += progress.last.outcome != NOT_FOUND
                _print_step(progress)
        except KeyboardInterrupt:
            print("stopped")
    if last is None or last.views_kept == 0:
        seen = session.frames_examined
        if found == 0:
            inner = (
                "check that --cols/--rows count the INNER corners"
                if spec.kind == "chessboard"
                else "check --cols/--rows (squares), --dict and --legacy"
            )
            raise CalibrationError(
                f"the {spec.describe()} was not seen in any of {seen} frames looked at: {inner}"
            )
        raise CalibrationError(
            f"no view kept from {seen} frames looked at (the board was seen but never usable)"
        )
    folder.write_meta(
        frames_seen=session.frames_seen,
        coverage={b.name: round(b.progress, 3) for b in last.bars},
    )
    _print_summary(last, folder.path, spec)
    return 0


def _print_step(p: CaptureProgress) -> None:
    d = p.last
    if d.outcome == KEPT:
        print(f"frame {d.frame_index:6d}  {d.reason:<38}  {format_bars(p.bars)}")
        if p.views_kept % GRID_EVERY == 0 and not p.done:
            _print_grid(p)
    else:
        print(f"frame {d.frame_index:6d}  skipped: {d.reason}")


def _print_grid(p: CaptureProgress) -> None:
    for line in format_grid(p.grid):
        print(f"              {line}")


def _print_summary(p: CaptureProgress, folder: Path, spec: PatternSpec) -> None:
    state = "complete" if p.bars_complete else "incomplete: keep going for better coverage"
    print(
        f"{p.views_kept} views kept from {p.frames_examined} frames looked at ({p.frames_seen} frames); "
        f"coverage {state}"
    )
    print(f"  {format_bars(p.bars)}")
    print("  views reaching each part of the image:")
    _print_grid(p)
    print(f"next: posedetector calibrate --images {folder} {pattern_flags(spec)}")
