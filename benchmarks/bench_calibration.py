"""Calibration time for 20 and 40 views at 720p (not a test): detection, one solve, the full report.

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--views 20,40] [--pattern chessboard,charuco]``.
Views are rendered first (not timed) from the synthetic waving board; the table also shows how far
the result is from the true camera, as a sanity check of what was timed.
"""

from __future__ import annotations

import argparse
import time

from posedetector.calibration import PatternSpec, calibrate, compare_models, detect_views, solve
from posedetector.calibration.solve import ModelOptions
from posedetector.sim.boards import WavingBoard
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import board_target

PATTERNS = {
    "chessboard": PatternSpec("chessboard", 9, 6, 25.0),
    "charuco": PatternSpec("charuco", 5, 7, 40.0, 20.0, "DICT_6X6_250"),
}


def bench(kind: str, n: int, width: int, height: int) -> dict[str, float | int | str]:
    spec = PATTERNS[kind]
    camera = default_camera(width, height)
    board = WavingBoard(
        board_target(spec.geometry()),
        camera,
        seed=11,
        supersample=2,
        partial_fraction=0.0 if kind == "chessboard" else None,
    )
    images = [(f"view_{k:02d}", board.render_key(k)) for k in range(n)]
    t0 = time.perf_counter()
    views = detect_views(images, spec)
    t1 = time.perf_counter()
    solve(views.views, views.image_size, ModelOptions())
    t2 = time.perf_counter()
    result = calibrate(views)
    t3 = time.perf_counter()
    diff = compare_models(result.camera, camera)
    return {
        "pattern": kind,
        "views": n,
        "used": len(result.used),
        "detect_s": t1 - t0,
        "solve_s": t2 - t1,
        "report_s": t3 - t2,
        "total_s": (t1 - t0) + (t3 - t2),
        "rms_px": result.rms_px,
        "fx_err_pct": 100 * (result.camera.fx / camera.fx - 1),
        "central_max_px": diff.max_px,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", default="20,40", help="comma-separated view counts (default 20,40)")
    ap.add_argument("--pattern", default="chessboard,charuco", help="chessboard, charuco or both")
    ap.add_argument("--resolution", default="1280x720", help="WIDTHxHEIGHT (default 1280x720)")
    args = ap.parse_args()
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    rows = [
        bench(kind, int(n), width, height) for kind in args.pattern.split(",") for n in args.views.split(",")
    ]
    print(f"calibration time at {width}x{height}; detect: the pattern in every view; solve: one")
    print("calibrateCameraExtended; report: outlier rejection + 5-fold held out + two halves + verdict;")
    print("total = detect + report")
    header = (
        f"{'pattern':<11}{'views':>6}{'used':>6}{'detect s':>10}{'solve s':>9}{'report s':>10}{'total s':>9}"
    )
    header += f"{'RMS px':>8}{'fx err %':>10}{'vs truth px':>13}"
    print(header)
    for r in rows:
        print(
            f"{r['pattern']:<11}{r['views']:>6}{r['used']:>6}{r['detect_s']:>10.2f}{r['solve_s']:>9.3f}"
            f"{r['report_s']:>10.2f}{r['total_s']:>9.2f}{r['rms_px']:>8.3f}{r['fx_err_pct']:>+10.3f}"
            f"{r['central_max_px']:>13.3f}"
        )


if __name__ == "__main__":
    main()
