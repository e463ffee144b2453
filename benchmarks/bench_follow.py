"""Control-loop latency of `posedetector follow`, from a frame's arrival to its command on the port.

The synthetic camera on the pan-tilt (640x480, real renderer and detector) drives each board:
the in-process simulators (sim://maestro, sim://line), the same boards on a pty, and the
reference firmware compiled for this machine on a pty (if make and g++ are there). Not a test:

    .venv/bin/python benchmarks/bench_follow.py [--frames 150]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from posedetector.io.settings import TagSettings
from posedetector.pantilt import ControllerConfig, FollowController, make_driver
from posedetector.pantilt.follow_loop import FollowLoop
from posedetector.pantilt.sim.device import SimClock, SimLine, SimMaestro
from posedetector.pantilt.sim.pty import PtySimulator
from posedetector.pantilt.sim.scene import PanTiltCameraSource, PanTiltScene
from posedetector.pipeline import PosePipeline

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"


@contextmanager
def firmware_port() -> Iterator[str | None]:
    with tempfile.TemporaryDirectory() as build:
        made = subprocess.run(["make", "-C", str(FIRMWARE), f"BUILD={build}"], capture_output=True)
        if made.returncode != 0:
            yield None
            return
        proc = subprocess.Popen(
            [f"{build}/pantilt_host", "--pty", "--boot-ms", "50"], stdout=subprocess.PIPE, text=True
        )
        try:
            assert proc.stdout is not None
            yield proc.stdout.readline().split()[1]
        finally:
            proc.terminate()
            proc.wait()


def measure(url: str, protocol: str, frames: int) -> dict[str, np.ndarray]:
    scene = PanTiltScene()
    driver = make_driver(protocol, url)
    with driver:
        clock = None
        if driver.simulator is not None:
            clock = SimClock()
            driver.simulator.clock = clock
        reads: list[float] = []

        def read_back() -> tuple[float | None, float | None]:
            t0 = time.perf_counter()
            pos = driver.position()
            reads.append((time.perf_counter() - t0) * 1000.0)
            return pos

        source = PanTiltCameraSource(scene, read_back, clock=clock)
        pipeline = PosePipeline(scene.camera, TagSettings(scene.dictionary, scene.side_mm))
        loop = FollowLoop(
            source, pipeline, driver, FollowController(ControllerConfig(), driver.pan, driver.tilt)
        )
        loop.start()
        rows = [(s.frame_to_command_ms, s.detect_ms, s.control_ms, s.io_ms) for s in loop.steps(frames)]
    a = np.array(rows[10:])  # the first frames warm up caches
    return {
        "total": a[:, 0],
        "detect": a[:, 1],
        "control": a[:, 2],
        "command": a[:, 3],
        "read": np.array(reads[10:]),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=150)
    args = p.parse_args(argv)
    print(f"frame -> command latency, ms (median / p95 / max over {args.frames - 10} frames, 640x480)")
    print(
        f"{'board':34} | {'total':>20} | {'detect+pose':>11} | {'control':>7} | {'command':>7} | "
        f"{'read-back':>9}"
    )
    with (
        PtySimulator(SimMaestro()) as pty_maestro,
        PtySimulator(SimLine()) as pty_line,
        firmware_port() as fw,
    ):
        boards = [
            ("sim://maestro (in-process)", "sim://maestro", "maestro"),
            ("sim://line (in-process)", "sim://line", "line"),
            ("simulated Maestro on a pty", pty_maestro.port, "maestro"),
            ("simulated line board on a pty", pty_line.port, "line"),
        ]
        if fw:
            boards.append(("reference firmware on a pty", fw, "line"))
        for name, url, protocol in boards:
            m = measure(url, protocol, args.frames)
            t = m["total"]
            med = {k: float(np.median(v)) for k, v in m.items()}
            print(
                f"{name:34} | {med['total']:6.2f} / {np.percentile(t, 95):5.2f} / {t.max():5.2f} | "
                f"{med['detect']:11.2f} | {med['control']:7.3f} | {med['command']:7.3f} | {med['read']:9.3f}"
            )
        if not fw:
            print("(reference firmware not built: make or g++ missing)", file=sys.stderr)
    print("total = detect+pose + control + command write; read-back happens before the frame (the synthetic")
    print("camera renders from it) and is shown apart.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
