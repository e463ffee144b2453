"""``posedetector bench``: detect+pose speed and accuracy beside plain OpenCV, as tables."""

from __future__ import annotations

import argparse
import sys

from posedetector.errors import InputError
from posedetector.io.settings import RESOLUTIONS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark detect+pose against plain OpenCV on rendered frames")
    p.add_argument("--resolutions", default="480p,720p,1080p", help="comma-separated, from 480p, 720p, 1080p")
    p.add_argument("--frames", type=int, default=20, help="rendered frames per resolution (default 20)")
    p.add_argument("--repeat", type=int, default=5, help="timings per frame per round (default 5)")
    p.add_argument(
        "--markers",
        type=int,
        default=3,
        help="markers per speed frame (default 3; the goal's accuracy frames have 1). Refinement costs "
        "per marker, so the ratio to OpenCV grows with it",
    )
    p.add_argument(
        "--accuracy-frames", type=int, default=48, help="frames for the accuracy table (0 skips it)"
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument("--accuracy", action="store_true", help="only the accuracy tables")
    what.add_argument("--speed", action="store_true", help="only the speed tables")
    what.add_argument(
        "--efficiency",
        action="store_true",
        help="only the precision table: scatter of a still marker over fresh noise against the "
        "Cramér-Rao bound (the least any method can scatter)",
    )
    p.add_argument(
        "--one-core",
        action="store_true",
        help="run on one CPU core (OpenCV one thread, the process pinned to a core), as the goal's "
        "figures were taken; by default OpenCV uses every core for detection",
    )
    p.add_argument(
        "--draws", type=int, default=40, help="noisy frames per view for --efficiency (default 40)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from posedetector.evaluation import bench

    resolutions = [r.strip() for r in args.resolutions.split(",") if r.strip()]
    for r in resolutions:
        if r not in RESOLUTIONS:
            raise InputError(f"unknown resolution {r!r}: choose from {', '.join(RESOLUTIONS)}")
    if args.frames < 1 or args.repeat < 1 or args.accuracy_frames < 0 or args.draws < 2:
        raise InputError(
            "--frames and --repeat must be at least 1, --accuracy-frames at least 0, --draws at least 2"
        )
    if not 1 <= args.markers <= 4:
        raise InputError("--markers must be from 1 to 4 (markers per rendered speed frame)")

    def progress(msg: str) -> None:
        print(f"  {msg}", file=sys.stderr, flush=True)

    cores = bench.use_one_core() if args.one_core else bench.cores_in_use()
    progress(f"running on {cores}")

    if args.efficiency:
        eff = bench.efficiency(args.draws, progress)
        print(
            f"\nPrecision: one still 50 mm marker, {args.draws} frames with fresh noise per view; "
            "standard deviations beside the Cramér-Rao bound for one frame"
        )
        print(bench.format_efficiency(eff))
        if args.accuracy_frames:
            floor = bench.accuracy_floor(args.accuracy_frames, progress)
            print(
                f"\nThe accuracy goals against the bound: {args.accuracy_frames} frames per scenario of "
                "the accuracy table; errors an unbiased method at the Cramér-Rao bound of each view would "
                "make, beside ours"
            )
            print(bench.format_floor(floor))
        return 0
    if not args.accuracy:
        rows = bench.speed(
            resolutions,
            args.frames,
            args.repeat,
            ["none", "subpix", "edges", "model"],
            progress,
            args.markers,
        )
        print(
            f"\nSpeed: median time per frame, detect + pose of every marker ({args.markers} marker"
            f"{'s' if args.markers != 1 else ''} per frame), one process on {cores}"
        )
        print(bench.format_speed(rows))
    if "720p" in resolutions and not args.accuracy:
        progress("tracking: rendering 90 frames of the synthetic camera at 720p")
        t = bench.tracking_speed()
        print("\nTracking: synthetic camera, 3 moving markers, 720p, 90 frames, median ms/frame")
        print(
            "| plain OpenCV | full-frame search | tracking | speed-up | whole-frame searches "
            "| tracking, --refine model |\n|---|---|---|---|---|---|"
        )
        model_ratio = t.tracked_model_ms / t.plain_ms
        print(
            f"| {t.plain_ms:.2f} | {t.full_ms:.2f} | {t.tracked_ms:.2f} | {t.full_ms / t.tracked_ms:.2f}x "
            f"| {t.searches} of 90 | {t.tracked_model_ms:.2f} ({model_ratio:.2f}x plain) |"
        )
    if args.accuracy_frames and not args.speed:
        acc, false = bench.accuracy(args.accuracy_frames, progress)
        print(
            f"\nAccuracy: {args.accuracy_frames} rendered frames per scenario; unless stated, "
            "one 50 mm marker 250-1000 mm away, tilted up to 60 deg, webcam blur and noise, uneven light, "
            "half on clutter"
        )
        print(bench.format_accuracy(acc))
        print(
            "\nFalse detections on 20 marker-free cluttered 720p frames: "
            + ", ".join(f"{k}: {v}" for k, v in false.items())
        )
    return 0
