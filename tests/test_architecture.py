"""The package's layers: what a module may import, checked on every module's source.

Layers, top to bottom; a module may import its own layer and those below it, never one above:

====  ==========================================================================================
 0    ``cli``, ``__main__``: the entry point
 1    ``commands``: argparse and printing only
 2    ``tui``: Textual screens and widgets
 3    ``app`` (sessions, resolution, recording, status) and ``evaluation`` (scoring renders)
 4    ``pipeline`` and ``pantilt.follow_loop``: a frame in, poses (and servo commands) out
 5    ``markers`` (detector, refinements), ``pose``, ``calibration``, ``pantilt``, ``tags``,
      ``io.settings_file`` (it remembers the tag generator's form)
 6    ``sources`` and ``sim`` (the renderer behind the synthetic sources)
 7    ``io`` (files, settings, calibration files), ``markers.dictionaries`` and ``markers.boards``
      (what a marker and a board are: the simulator draws them, pose and calibration measure them)
 8    ``geometry``
 9    ``errors`` and the package itself (its version)
====  ==========================================================================================

Beside the layers: Textual only under ``tui``; ``sim`` only from ``sim`` itself, the synthetic
sources, ``pantilt.sim`` (the simulated head and its camera) and ``evaluation``.
Imports inside functions count: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import posedetector

LAYERS: list[list[str]] = [
    ["cli", "__main__"],
    ["commands"],
    ["tui"],
    ["app", "evaluation"],
    ["pipeline", "pantilt.follow_loop"],
    ["markers", "pose", "calibration", "pantilt", "tags", "io.settings_file"],
    ["sources", "sim"],
    ["io", "markers.dictionaries", "markers.boards"],
    ["geometry"],
    ["errors", ""],
]
SIM_ALLOWED = ["sim", "sources.synthetic", "sources.synthetic_board", "pantilt.sim", "evaluation"]
PACKAGE = Path(posedetector.__file__).parent


def _within(module: str, prefix: str) -> bool:
    return prefix == "" and module == "" or module == prefix or module.startswith(prefix + ".")


def layer_of(module: str) -> int:
    """The layer of ``module`` (dotted, without ``posedetector.``): its longest matching prefix's."""
    best, depth = len(LAYERS) - 1, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if _within(module, p) and len(p) > depth:
                best, depth = i, len(p)
    return best


def all_modules() -> dict[str, Path]:
    """Every module of the package, dotted without ``posedetector.`` (the package itself is "")."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _dotted(name: str) -> str:
    return name.removeprefix("posedetector").removeprefix(".")


def imports_of(source: str, module: str, known: set[str]) -> set[str]:
    """The package modules ``source`` (the text of ``module``) imports, anywhere in its body."""
    deps: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # ``from pkg import sub`` depends on the submodule; ``from pkg import name``, on pkg
            subs = [f"{node.module}.{a.name}" for a in node.names]
            names = [s for s in subs if _dotted(s) in known] or [node.module]
        else:
            continue
        deps |= {_dotted(n) for n in names if n == "posedetector" or n.startswith("posedetector.")}
    deps &= known
    deps.discard(module)
    return deps


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import of ``graph`` (module -> modules it imports) that breaks a rule, one line each."""
    bad = []
    for module, deps in sorted(graph.items()):
        for dep in sorted(deps):
            if layer_of(dep) < layer_of(module) and not _within(module, dep):
                where = f"{module or 'posedetector'} (layer {layer_of(module)})"
                bad.append(f"{where} imports {dep} (layer {layer_of(dep)})")
            if _within(dep, "sim") and not any(_within(module, p) for p in SIM_ALLOWED):
                bad.append(f"{module} imports the simulator ({dep})")
    return bad


def package_graph() -> dict[str, set[str]]:
    modules = all_modules()
    known = set(modules)
    return {m: imports_of(p.read_text(encoding="utf-8"), m, known) for m, p in modules.items()}


def test_no_module_imports_a_layer_above_its_own_or_the_simulator() -> None:
    graph = package_graph()
    assert (
        "pipeline" in graph["app.recording"] and "sim.scene" in graph["sources.synthetic"]
    )  # the graph is read
    assert violations(graph) == []


def test_the_rules_catch_a_forbidden_import() -> None:
    graph = package_graph()
    graph["geometry.transforms"] = graph["geometry.transforms"] | {"pipeline"}
    graph["markers.detector"] = graph["markers.detector"] | {"tui.app"}
    graph["calibration.solve"] = graph["calibration.solve"] | {"sim.renderer"}
    assert violations(graph) == [
        "calibration.solve imports the simulator (sim.renderer)",
        "geometry.transforms (layer 8) imports pipeline (layer 4)",
        "markers.detector (layer 5) imports tui.app (layer 2)",
    ]
    src = "def f():\n    from posedetector.pipeline import Pipeline\n"  # a lazy import counts
    assert imports_of(src, "geometry.x", set(graph)) == {"pipeline"}


def test_core_modules_do_not_import_textual() -> None:
    mods = [f"posedetector.{m}" for m in all_modules() if m and not _within(m, "tui") and m != "__main__"]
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
