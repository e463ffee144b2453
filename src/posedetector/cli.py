"""The ``posedetector`` command line. Each subcommand lives in ``posedetector.commands``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

import posedetector.commands
from posedetector import __version__
from posedetector.errors import PoseDetectorError


def command_modules() -> list:
    """Every module in ``posedetector.commands`` with ``register(subparsers)``, in ``ORDER`` (then name).

    ``register`` adds a parser whose ``func(args) -> int`` runs the command.
    """
    mods = []
    for info in pkgutil.iter_modules(posedetector.commands.__path__):
        mod = importlib.import_module(f"posedetector.commands.{info.name}")
        if hasattr(mod, "register"):
            mods.append(mod)
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.__name__))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="posedetector",
        description="6-DoF pose of ArUco / AprilTag markers from a camera "
        "(or the built-in synthetic camera).",
    )
    parser.add_argument("--version", action="version", version=f"posedetector {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in command_modules():
        mod.register(sub)
    return parser


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    print(f"posedetector: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    warnings.showwarning = _warning_line
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        # No subcommand: the operator's TUI when it is there, else the help.
        try:
            from posedetector.commands.tui import default as func
        except ImportError:
            parser.print_help()
            return 0
    try:
        return int(func(args) or 0)
    except PoseDetectorError as e:
        print(f"posedetector: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # Reader went away (e.g. `| head`); not an error for a streaming command.
        sys.stderr.close()
        return 0
