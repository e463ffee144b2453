"""``posedetector cameras``: list the cameras usable with ``--source``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from posedetector.sources.discovery import CameraInfo, list_cameras, summarize_modes


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "cameras",
        help="list cameras (V4L2, Raspberry Pi, synthetic) and their modes",
        description="List the cameras usable with --source: USB/V4L2 devices with their formats, sizes and "
        "frame rates, Raspberry Pi cameras (with Picamera2) and the built-in synthetic camera.",
    )
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    p.set_defaults(func=run)


def format_table(cams: list[CameraInfo]) -> str:
    """The human-readable listing (what ``posedetector cameras`` prints)."""
    rows = [("INDEX", "DEVICE", "NAME", "MODES")]
    for c in cams:
        modes = summarize_modes(c.modes) or ("any" if c.device == "synthetic" else "-")
        rows.append(("-" if c.index is None else str(c.index), c.device, c.name, modes))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = []
    for row, cam in zip(rows, [None, *cams], strict=True):
        cells = [cell.ljust(w) for cell, w in zip(row[:3], widths, strict=True)]
        lines.append("  ".join([*cells, row[3]]))
        if cam is not None and cam.note:
            lines.append(" " * (widths[0] + 2) + f"note: {cam.note}")
    if all(c.device == "synthetic" for c in cams):
        lines.append("")
        lines.append(
            "No cameras found. Use --source synthetic (the built-in renderer), "
            "a video file or a folder of images."
        )
    else:
        lines.append("")
        lines.append("Use one with --source DEVICE (e.g. --source 0, /dev/video0, picamera2, synthetic).")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cams = list_cameras()
    if args.json:
        print(json.dumps([c.to_json() for c in cams], indent=2))
    else:
        print(format_table(cams))
    return 0
