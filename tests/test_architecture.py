"""The core never imports Textual: the CLI, tests and benchmarks run on it without a UI."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import posedetector


def core_modules() -> list[str]:
    names = [m.name for m in pkgutil.walk_packages(posedetector.__path__, "posedetector.")]
    return [n for n in names if not n.startswith("posedetector.tui") and n != "posedetector.__main__"]


def test_core_modules_do_not_import_textual() -> None:
    mods = core_modules()
    assert "posedetector.pose.single" in mods and "posedetector.sim.renderer" in mods
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in mods)
        + (
            "bad = sorted(m for m in sys.modules if m == 'textual' or m.startswith('textual.'))\n"
            "print(','.join(bad))\n"
        )
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "", f"core imports textual: {p.stdout.strip()}"
