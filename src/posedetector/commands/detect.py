"""``posedetector detect``: stream 6-DoF marker poses as JSON lines or a live console table."""

from __future__ import annotations

import argparse
import sys

from posedetector.app import resolve
from posedetector.app.sinks import ConsoleTable, CsvSink, JsonlSink, Sink, check_writable
from posedetector.commands.common import add_source_args, add_tag_args, camera_settings, tag_settings
from posedetector.errors import InputError
from posedetector.io.files import refuse_outputs_over_inputs
from posedetector.markers.detector import REFINEMENTS
from posedetector.pipeline import PosePipeline
from posedetector.pose.filters import PoseFilter
from posedetector.pose.objects import load_object
from posedetector.sources import SourceSpec, make_source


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
        help="One Euro temporal filter on poses (default: on for the live table, off when poses are "
        "written with --jsonl or --csv; "
        "about 1/3 frame of lag at 0.2 m/s)",
    )
    p.add_argument(
        "--jsonl", metavar="PATH|-", help="write one JSON object per frame to PATH, or - for stdout"
    )
    p.add_argument(
        "--csv",
        metavar="PATH|-",
        help="write a CSV row per marker per frame to PATH, or - for stdout (the JSON line's values and "
        "their sigma; the live table still shows unless --jsonl is given)",
    )
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames} must be at least 1")
    if args.csv == "-" and (args.jsonl is None or args.jsonl == "-"):
        raise InputError(
            "--csv - needs --jsonl PATH: stdout carries one stream (the live table or JSON lines)"
        )
    spec = SourceSpec.parse(args.source)
    refuse_outputs_over_inputs(
        [("--jsonl", args.jsonl), ("--csv", args.csv)],
        [("--calib", args.calib), ("--source", spec.file), *(("--object", f) for f in args.object)],
    )
    source = make_source(camera_settings(args, realtime_default=args.jsonl is None))
    with source:
        info = source.info
        hints = source.hints
        camera = resolve.camera_model(args.calib, source)
        tags = tag_settings(args, hints.dictionary, hints.marker_mm, hints.marker_sizes_mm)
        writing = args.jsonl is not None or args.csv is not None
        use_filter = not writing if args.filter is None else args.filter
        tracking = spec.kind != "images" if args.tracking is None else args.tracking
        objects = [load_object(f) for f in args.object]
        pipeline = PosePipeline(
            camera, tags, args.refine, PoseFilter() if use_filter else None, tracking, objects
        )
        sinks = _open_sinks(args, info.description)
        files = [path for path in (args.jsonl, args.csv) if path and path != "-"]
        if files:
            print(
                f"posedetector: writing poses from {info.description} ({info.width}x{info.height}) "
                f"to {' and '.join(files)}",
                file=sys.stderr,
            )
        try:
            for result in pipeline.run(source.frames(), args.max_frames):
                for sink in sinks:
                    sink(result)
        except KeyboardInterrupt:
            print("\nposedetector: stopped", file=sys.stderr)
        finally:
            for sink in sinks:
                sink.close()
    return 0


def _open_sinks(args: argparse.Namespace, title: str) -> list[Sink]:
    """JSON lines (``--jsonl``) or the live table, and the CSV (``--csv``); closes what opened on an error."""
    for path, flag in ((args.jsonl, "--jsonl"), (args.csv, "--csv")):
        if path:
            check_writable(path, flag)  # before either file is emptied
    sinks: list[Sink] = [JsonlSink(args.jsonl) if args.jsonl else ConsoleTable(title=title)]
    if args.csv:
        try:
            sinks.append(CsvSink(args.csv))
        except InputError:
            sinks[0].close()
            raise
    return sinks
