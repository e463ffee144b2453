"""``posedetector bench --speed``: paired timing and the one-core mode (timings themselves are not tested)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from posedetector.evaluation.bench import paired_ms


def test_paired_timing_alternates_on_each_frame() -> None:
    calls: list[tuple[str, int]] = []
    images = [np.full((2, 2), k, np.uint8) for k in range(3)]

    def first(img: np.ndarray) -> None:
        calls.append(("first", int(img[0, 0])))

    def second(img: np.ndarray) -> None:
        calls.append(("second", int(img[0, 0])))

    t_first, t_second = paired_ms(first, second, images, repeat=2, rounds=2)
    assert [len(t) for t in t_first] == [len(t) for t in t_second] == [4, 4, 4]
    # Each pair runs on one frame, back to back, and who goes first alternates.
    pairs = [calls[i : i + 2] for i in range(0, len(calls), 2)]
    assert all(a[1] == b[1] and {a[0], b[0]} == {"first", "second"} for a, b in pairs)
    leaders = [a[0] for a, _ in pairs]
    assert leaders.count("first") == leaders.count("second") == 6


def test_one_core_run_says_so_and_prints_the_table() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "posedetector", "bench", "--speed", "--one-core", "--resolutions", "480p",
         "--frames", "1", "--repeat", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "running on 1 core, OpenCV with 1 thread(s)" in p.stderr
    rows = [line for line in p.stdout.splitlines() if line.startswith("| 480p |")]
    refinements = [r.split("|")[2].strip() for r in rows]
    assert refinements == ["none / none", "subpix / subpix", "none / edges", "none / model"]
    assert all(float(r.split("|")[5].strip().rstrip("x")) > 0 for r in rows)


def test_speed_frames_can_hold_one_marker() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "posedetector", "bench", "--speed", "--markers", "1", "--resolutions", "480p",
         "--frames", "1", "--repeat", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "(1 marker per frame)" in p.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "posedetector", "bench", "--speed", "--markers", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode != 0 and "--markers must be from 1 to 4" in bad.stderr
    assert "Traceback" not in bad.stderr
