"""Flags shared by every command that reads frames."""

from __future__ import annotations

import argparse

from posedetector.app import resolve
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.markers import dictionaries
from posedetector.sources.base import SceneHints


def add_source_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("frame source")
    g.add_argument(
        "--source",
        default="synthetic",
        help="synthetic (default), a camera index or /dev/videoN, picamera2[:N], a video file or a "
        "folder of images",
    )
    g.add_argument("--resolution", help="480p, 720p, 1080p or WIDTHxHEIGHT (cameras and synthetic)")
    g.add_argument("--fps", type=float, help="frames per second to ask the camera for")
    g.add_argument("--fourcc", default="MJPG", help="pixel format to ask a V4L2 camera for (default MJPG)")
    g.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pace synthetic and file sources at their frame rate (default: on for the live table, "
        "off with --jsonl)",
    )


def camera_settings(args: argparse.Namespace, realtime_default: bool) -> CameraSettings:
    width = height = None
    if args.resolution:
        width, height = CameraSettings.parse_resolution(args.resolution)
    realtime = realtime_default if args.realtime is None else args.realtime
    return CameraSettings(args.source, width, height, args.fps, args.fourcc, realtime)


def add_tag_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("markers")
    g.add_argument(
        "--dict",
        dest="dictionary",
        help="dictionary name as OpenCV spells it, e.g. DICT_6X6_250 (default: the synthetic scene's, "
        "else DICT_6X6_250)",
    )
    g.add_argument("--marker-mm", type=float, help="side of the markers' black square in mm (default 50)")
    g.add_argument(
        "--marker-size",
        action="append",
        default=[],
        metavar="ID=MM",
        help="side of one id's marker in mm; repeat for several ids",
    )


def tag_settings(
    args: argparse.Namespace, hint_dict: str | None, hint_mm: float | None, hint_sizes: dict[int, float]
) -> TagSettings:
    """Flags win; the source's hints fill what the flags leave open (see :func:`resolve.marker_settings`)."""
    dictionary = dictionaries.info(args.dictionary).name if args.dictionary else None
    sizes = dict(TagSettings.parse_marker_size(text) for text in args.marker_size)
    hints = SceneHints(dictionary=hint_dict, marker_mm=hint_mm, marker_sizes_mm=dict(hint_sizes))
    return resolve.marker_settings(hints, dictionary, args.marker_mm, sizes)
