"""``posedetector bench`` (filled in below)."""

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark detect+pose against plain OpenCV")
    p.set_defaults(func=lambda a: 0)
