"""``posedetector calibrate``: solve a camera from a folder of board views, report its quality, save it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from posedetector.calibration import (
    CHARUCO,
    CHESSBOARD,
    DEFAULT_MAX_BLUR_PX,
    MODELS,
    ModelOptions,
    PatternSpec,
    calibrate,
    detect_folder,
    read_capture_meta,
)
from posedetector.calibration.report import DEFAULT_POSE_DISTANCE_MM, DEFAULT_POSE_MARKER_MM
from posedetector.errors import InputError
from posedetector.io.calibration_files import (
    NPY_FILES,
    NPY_MANIFEST,
    ROS,
    WRITE_FORMATS,
    safe_name,
    save_calibration,
    save_npy_pair,
    write_atomic,
)
from posedetector.io.files import check_output_file, special_kind

DEFAULT_DIR = Path("calib_data")


# ------------------------------------------------------------------------------- shared with capture


def add_pattern_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "calibration board",
        "chessboard: --cols/--rows count INNER corners (a board of 10x7 squares is --cols 9 --rows 6); "
        "charuco: they count SQUARES, as OpenCV's CharucoBoard",
    )
    g.add_argument("--pattern", choices=[CHESSBOARD, CHARUCO], help="board type (default chessboard)")
    g.add_argument("--cols", type=int, help="chessboard: inner corners across; ChArUco: squares across")
    g.add_argument("--rows", type=int, help="chessboard: inner corners down; ChArUco: squares down")
    g.add_argument("--square-mm", type=float, help="side of one square in mm, measured on the print")
    g.add_argument("--marker-mm", type=float, help="ChArUco: side of the markers' black square in mm")
    g.add_argument("--dict", dest="dictionary", help="ChArUco: marker dictionary (default DICT_6X6_250)")
    g.add_argument(
        "--legacy",
        action="store_true",
        default=None,
        help="ChArUco: the board was made with OpenCV < 4.6 (or a generator using its layout)",
    )


def pattern_spec(args: argparse.Namespace, fallback: dict[str, Any] | None = None) -> PatternSpec:
    """The board from the flags; missing flags come from ``fallback`` (a capture's capture.json)."""
    fb = dict(fallback or {})
    kind = args.pattern or fb.get("pattern") or CHESSBOARD
    if fb.get("pattern") not in (None, kind):
        fb = {}  # the flags describe another board: nothing to borrow
    values = {
        "cols": args.cols if args.cols is not None else fb.get("cols"),
        "rows": args.rows if args.rows is not None else fb.get("rows"),
        "square_mm": args.square_mm if args.square_mm is not None else fb.get("square_mm"),
    }
    missing = [f"--{k.replace('_', '-')}" for k, v in values.items() if v is None]
    if missing:
        counted = "INNER corners" if kind == CHESSBOARD else "squares"
        raise InputError(f"give {', '.join(missing)} for the {kind} ({kind} --cols/--rows count {counted})")
    try:
        cols, rows, square = int(values["cols"]), int(values["rows"]), float(values["square_mm"])
    except (TypeError, ValueError):
        raise InputError(f"bad board size in capture.json or flags: {values}") from None
    return PatternSpec(
        kind,
        cols,
        rows,
        square,
        args.marker_mm if args.marker_mm is not None else fb.get("marker_mm"),
        args.dictionary or fb.get("dictionary") or "DICT_6X6_250",
        bool(args.legacy) if args.legacy is not None else bool(fb.get("legacy", False)),
    )


def pattern_flags(spec: PatternSpec) -> str:
    """The flags that describe ``spec`` again (for 'next, run ...' hints)."""
    s = f"--pattern {spec.kind} --cols {spec.cols} --rows {spec.rows} --square-mm {spec.square_mm:g}"
    if spec.kind == CHARUCO:
        s += f" --marker-mm {spec.marker_mm:g} --dict {spec.dictionary}" + (
            " --legacy" if spec.legacy else ""
        )
    return s


def stderr_progress(stage: str, done: int, total: int) -> None:
    """Progress on a terminal's stderr (nothing when it is redirected)."""
    if sys.stderr.isatty():
        end = "\n" if stage == "validate" and done == total else ""
        print(f"\r{stage} {done}/{total}   ", end=end, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------- command


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate a camera from a folder of board views and report how far to trust it",
        description="Detect the board in every image of --images, solve the camera (outlying views are "
        "dropped and named), validate it on views left out of the fit, print a verdict and save it: ROS "
        "camera_info YAML by default, at calib_data/<camera-name>.yaml; an existing file is kept as a dated "
        "backup. Board flags left out are taken from the folder's capture.json.",
    )
    p.add_argument(
        "--images", required=True, metavar="DIR", help="folder of views (e.g. from 'posedetector capture')"
    )
    add_pattern_args(p)
    g = p.add_argument_group("output")
    g.add_argument("--name", help="camera name (default: from capture.json, else the folder's name)")
    g.add_argument("--out", metavar="FILE", help="calibration file (default calib_data/<name>.yaml)")
    g.add_argument(
        "--format", choices=WRITE_FORMATS, default=ROS, help="ros (camera_info YAML, default) or opencv"
    )
    g.add_argument(
        "--npy",
        metavar="DIR",
        help="also write the original's calibration_matrix.npy + distortion_coefficients.npy",
    )
    g.add_argument("--report", metavar="FILE.json", help="also write the full report as JSON")
    m = p.add_argument_group("model")
    m.add_argument(
        "--model",
        choices=MODELS,
        default="plumb_bob",
        help="plumb_bob (5 coefficients, default) or rational (8)",
    )
    m.add_argument("--fix-k3", action="store_true", help="keep k3 at 0 (narrow lenses, few views)")
    m.add_argument("--zero-tangent", action="store_true", help="keep p1, p2 at 0")
    m.add_argument("--fix-aspect", action="store_true", help="fx = fy")
    m.add_argument("--fix-principal-point", action="store_true", help="principal point at the image centre")
    m.add_argument("--keep-outliers", action="store_true", help="do not drop views with outlying errors")
    m.add_argument(
        "--max-blur-px",
        type=float,
        default=DEFAULT_MAX_BLUR_PX,
        help=f"leave out views whose edges are wider than this (default {DEFAULT_MAX_BLUR_PX:g} px)",
    )
    q = p.add_argument_group("expected pose error")
    q.add_argument(
        "--pose-marker-mm", type=float, default=DEFAULT_POSE_MARKER_MM, help="marker side (default 50)"
    )
    q.add_argument(
        "--pose-distance-mm",
        type=float,
        default=DEFAULT_POSE_DISTANCE_MM,
        help="distance (default 500, and twice it)",
    )
    p.set_defaults(func=run)


def _check_outputs(out: Path, npy: Path | None, report: Path | None) -> None:
    """Fail before the long work when an output cannot be written there (a folder, a device, a FIFO)."""
    for what, path in (("--out", out), ("--report", report)):
        if path is not None:
            check_output_file(path, what, make_parents=True)
    if npy is not None and npy.exists():
        if not npy.is_dir():
            kind = special_kind(npy) or "a file"
            raise InputError(f"--npy {npy} is {kind}: give a folder for the two .npy files")
        for name in (*NPY_FILES, NPY_MANIFEST):
            check_output_file(npy / name, "--npy")


def run(args: argparse.Namespace) -> int:
    folder = Path(args.images).expanduser()
    if not folder.is_dir():
        raise InputError(f"--images {folder} does not exist or is not a folder")
    meta = read_capture_meta(folder)
    pattern = (meta or {}).get("pattern")
    spec = pattern_spec(args, pattern if isinstance(pattern, dict) else None)
    options = ModelOptions(
        args.model, args.fix_k3, args.zero_tangent, args.fix_aspect, args.fix_principal_point
    )
    for flag, v in (("--pose-marker-mm", args.pose_marker_mm), ("--pose-distance-mm", args.pose_distance_mm)):
        if not v > 0:
            raise InputError(f"{flag} {v:g} must be positive")
    if not args.max_blur_px > 0:
        raise InputError(f"--max-blur-px {args.max_blur_px:g} must be positive")
    name = safe_name(args.name or (meta or {}).get("camera_name") or folder.resolve().name)
    out = Path(args.out).expanduser() if args.out else DEFAULT_DIR / f"{name}.yaml"
    npy = Path(args.npy).expanduser() if args.npy else None
    report = Path(args.report).expanduser() if args.report else None
    _check_outputs(out, npy, report)

    views = detect_folder(folder, spec, args.max_blur_px, stderr_progress)
    result = calibrate(
        views,
        options,
        name,
        reject_outliers=not args.keep_outliers,
        pose_marker_mm=args.pose_marker_mm,
        pose_distances_mm=(args.pose_distance_mm, 2 * args.pose_distance_mm),
        progress=stderr_progress,
    )
    print("\n".join(result.report_lines()))

    saved = save_calibration(result.camera, out, args.format, result.file_keys())
    kind = "ROS camera_info YAML" if args.format == ROS else "OpenCV FileStorage"
    lines = [f"wrote {saved.path} ({kind})" + _backup_note(saved.backup)]
    if npy is not None:
        for s in save_npy_pair(result.camera, npy):
            lines.append(f"wrote {s.path}" + _backup_note(s.backup))
    if report is not None:
        write_atomic(report, (json.dumps(result.to_dict(), indent=2) + "\n").encode(), keep_backup=False)
        lines.append(f"wrote {report} (full report, JSON)")
    print("\n".join(lines))
    if result.verdict.level == "redo":
        print(
            "posedetector: warning: the verdict is REDO: capture more varied views before relying on it",
            file=sys.stderr,
        )
    return 0


def _backup_note(backup: Path | None) -> str:
    return f"; the previous one is kept as {backup}" if backup is not None else ""
