"""``posedetector detect``: stream 6-DoF marker poses as JSON lines or a live console table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from posedetector.app.sinks import ConsoleTable, JsonlSink
from posedetector.commands.common import (
    add_source_args,
    add_tag_args,
    camera_model,
    camera_settings,
    tag_settings,
)
from posedetector.errors import InputError
from posedetector.markers.detector import REFINEMENTS
from posedetector.pipeline import PosePipeline
from posedetector.pose.filters import PoseFilter
from posedetector.pose.objects import load_object
from posedetector.sources import make_source


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect markers and print their 6-DoF poses",
        description="Detect markers and stream their poses: JSON lines with --jsonl, else a live table. "
        "With --source synthetic no other flag is needed.",
    )
    add_source_args(p)
    p.add_argument(
        "--calib",
        help="calibration file (ROS or OpenCV YAML/XML) or the folder of the original's "
        ".npy pair; the synthetic camera supplies its own",
    )
    add_tag_args(p)
    p.add_argument(
        "--refine",
        choices=list(REFINEMENTS),
        default="edges",
        help="corner refinement: edges (ours, the default), model (ours: the decoded marker fitted to its "
        "pixels, half the scatter of edges or less for 1-2 ms more per marker) or one of OpenCV's",
    )
    p.add_argument(
        "--object",
        action="append",
        default=[],
        metavar="FILE",
        help="a rigid object (GridBoard, ChArUco board or marker set, JSON; see docs/objects.md) whose fused "
        "pose is reported under 'objects'; repeat for several",
    )
    p.add_argument(
        "--tracking",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="search near each marker's last position first, the whole frame every 15 frames "
        "(default: on, except for folders of images)",
    )
    p.add_argument(
        "--filter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="One Euro temporal filter on poses (default: on for the live table, off with --jsonl; "
        "about 1/3 frame of lag at 0.2 m/s)",
    )
    p.add_argument(
        "--jsonl", metavar="PATH|-", help="write one JSON object per frame to PATH, or - for stdout"
    )
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames} must be at least 1")
    source = make_source(camera_settings(args, realtime_default=args.jsonl is None))
    with source:
        info = source.info
        hints = source.hints
        camera = camera_model(args.calib, source)
        tags = tag_settings(args, hints.dictionary, hints.marker_mm, hints.marker_sizes_mm)
        use_filter = args.jsonl is None if args.filter is None else args.filter
        tracking = not Path(args.source).is_dir() if args.tracking is None else args.tracking
        objects = [load_object(f) for f in args.object]
        pipeline = PosePipeline(
            camera, tags, args.refine, PoseFilter() if use_filter else None, tracking, objects
        )
        sink = JsonlSink(args.jsonl) if args.jsonl else ConsoleTable(title=info.description)
        if args.jsonl and args.jsonl != "-":
            print(
                f"posedetector: writing poses from {info.description} ({info.width}x{info.height}) "
                f"to {args.jsonl}",
                file=sys.stderr,
            )
        try:
            for result in pipeline.run(source.frames(), args.max_frames):
                sink(result)
        except KeyboardInterrupt:
            print("\nposedetector: stopped", file=sys.stderr)
        finally:
            sink.close()
    return 0
