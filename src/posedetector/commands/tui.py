"""``posedetector tui`` / ``posedetector demo`` (and ``posedetector`` alone): the operator's Textual app.

Textual is imported inside the functions only: the core, this module included, must import without it.
"""

from __future__ import annotations

import argparse
import sys

from posedetector.io.settings_file import SETTINGS_ENV

ORDER = 5


def register(subparsers: argparse._SubParsersAction) -> None:
    settings_help = (
        f"settings file (default: ${SETTINGS_ENV}, else $XDG_CONFIG_HOME/posedetector/settings.json, "
        "i.e. ~/.config/posedetector/settings.json)"
    )
    p = subparsers.add_parser(
        "tui",
        help="the operator's app: camera, calibration, tags, detection (also: posedetector with no command)",
        description="Menus for every task, with a live picture inside the terminal. Works in 80x24, "
        "in tmux and over ssh. Your choices are saved in the settings file.",
    )
    p.add_argument("--settings", metavar="PATH", help=settings_help)
    p.set_defaults(func=run)
    d = subparsers.add_parser(
        "demo",
        help="the operator's app on the synthetic camera (no camera needed)",
        description="The operator's app, starting on the built-in synthetic camera; your saved camera is "
        "kept unless you choose another one in the app.",
    )
    d.add_argument("--settings", metavar="PATH", help=settings_help)
    d.set_defaults(func=run_demo)


def _run_app(settings_path: str | None, demo: bool) -> int:
    if not sys.stdin.isatty() or not sys.stdout.isatty():
        print(
            "posedetector: the app needs a terminal; for scripts use 'posedetector detect' (see --help)",
            file=sys.stderr,
        )
        return 2
    from posedetector.tui.app import make_app

    app = make_app(settings_path, demo=demo)
    try:
        code = app.run()
    finally:
        if not app.close_sources():
            print("posedetector: warning: a camera did not close within 5 s", file=sys.stderr)
    if app.return_code not in (None, 0):
        return int(app.return_code)
    return int(code or 0)


def run(args: argparse.Namespace) -> int:
    return _run_app(getattr(args, "settings", None), demo=False)


def run_demo(args: argparse.Namespace) -> int:
    return _run_app(getattr(args, "settings", None), demo=True)


def default(args: argparse.Namespace) -> int:
    """``posedetector`` with no command: the app (``--help`` lists the commands)."""
    return run(args)
