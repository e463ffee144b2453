"""Speed and accuracy of our pipeline beside plain OpenCV, on the same rendered frames in the same run.

Machines are noisy: methods are interleaved, each frame is timed many times, and the table
quotes medians and ratios.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from posedetector.evaluation import Method, accuracy_frames, clutter_frames, evaluate, plain_opencv
from posedetector.markers import Refinement
from posedetector.pipeline import PosePipeline
from posedetector.settings import RESOLUTIONS, TagSettings
from posedetector.sources.base import Frame


def pipeline_method(pipeline: PosePipeline) -> Method:
    def method(image: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        result = pipeline.process(Frame(image, 0, 0.0))
        return [(m.marker_id, m.rvec, m.tvec_mm) for m in result.markers]

    return method


@dataclass
class SpeedRow:
    resolution: str
    refine: str
    plain_ms: float
    ours_ms: float

    @property
    def ratio(self) -> float:
        return self.ours_ms / self.plain_ms


def _median_ms(fn: Callable[[np.ndarray], object], images: list[np.ndarray], repeat: int) -> list[float]:
    times = []
    for img in images:
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(img)
            times.append((time.perf_counter() - t0) * 1000.0)
    return times


def speed(
    resolutions: list[str],
    n_frames: int,
    repeat: int,
    refinements: list[Refinement],
    progress: Callable[[str], None] = lambda s: None,
) -> list[SpeedRow]:
    rows = []
    for res in resolutions:
        w, h = RESOLUTIONS[res]
        progress(f"rendering {n_frames} frames at {res}")
        frames = accuracy_frames(n_frames, w, h, seed=7, markers_per_frame=3)
        images = [f.image for f in frames]
        cam = frames[0].camera
        for refine in refinements:
            # Our "edges" refinement runs on OpenCV's unrefined corners: compare with plain default.
            plain_refine = "none" if refine == "edges" else refine
            plain = plain_opencv(cam, frames[0].dictionary, frames[0].side_mm, plain_refine)
            ours = pipeline_method(
                PosePipeline(cam, TagSettings(frames[0].dictionary, frames[0].side_mm), refine)
            )
            plain(images[0]), ours(images[0])  # warm-up
            t_plain: list[float] = []
            t_ours: list[float] = []
            for _ in range(3):  # interleave so a noisy neighbour hits both
                t_plain += _median_ms(plain, images, repeat)
                t_ours += _median_ms(ours, images, repeat)
            rows.append(
                SpeedRow(
                    res, f"{plain_refine} / {refine}", statistics.median(t_plain), statistics.median(t_ours)
                )
            )
            progress(f"{res} {refine}: plain {rows[-1].plain_ms:.2f} ms, ours {rows[-1].ours_ms:.2f} ms")
    return rows


def accuracy(
    n_frames: int, progress: Callable[[str], None] = lambda s: None
) -> list[tuple[str, object, int]]:
    progress(f"rendering {n_frames} accuracy frames at 720p and 20 clutter frames")
    frames = accuracy_frames(n_frames, 1280, 720, seed=1)
    clutter = clutter_frames(20)
    cam, d, side = frames[0].camera, frames[0].dictionary, frames[0].side_mm
    methods: list[tuple[str, Method]] = [
        ("OpenCV ArucoDetector, default (no refinement)", plain_opencv(cam, d, side, "none")),
        ("OpenCV CORNER_REFINE_SUBPIX", plain_opencv(cam, d, side, "subpix")),
        ("OpenCV CORNER_REFINE_APRILTAG", plain_opencv(cam, d, side, "apriltag")),
        ("posedetector (default settings)", pipeline_method(PosePipeline(cam, TagSettings(d, side)))),
    ]
    out = []
    for name, method in methods:
        stats = evaluate(method, frames)
        false = sum(len(method(img)) for img in clutter)
        out.append((name, stats, false))
    return out


def format_speed(rows: list[SpeedRow]) -> str:
    lines = [
        "| resolution | refinement (plain / ours) | plain OpenCV ms/frame | posedetector ms/frame | ratio |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r.resolution} | {r.refine} | {r.plain_ms:.2f} | {r.ours_ms:.2f} | {r.ratio:.2f}x |" for r in rows
    ]
    return "\n".join(lines)


def format_accuracy(rows: list[tuple[str, object, int]]) -> str:
    lines = [
        "| method | detected | median t mm | p90 t mm | median rot deg | flips >10 deg | depth bias mm "
        "| false on clutter |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s, false in rows:
        lines.append(
            f"| {name} | {s.detected}/{s.expected} | {s.median_t_mm:.2f} | {s.p90_t_mm:.2f} | "  # type: ignore[attr-defined]
            f"{s.median_rot_deg:.3f} | {s.flips} | {s.median_depth_bias_mm:+.2f} | {false} |"
        )  # type: ignore[attr-defined]
    return "\n".join(lines)


def tracking_speed(n_frames: int = 90, rounds: int = 3) -> tuple[float, float, int]:
    """Median ms/frame on the synthetic camera's moving markers at 720p.

    Returns (full-frame search, tracking, whole-frame searches made by the tracker).
    """
    from posedetector.settings import CameraSettings
    from posedetector.sources.synthetic import SyntheticSource

    source = SyntheticSource(CameraSettings("synthetic", 1280, 720, realtime=False))
    h = source.hints
    tags = TagSettings(h.dictionary, h.marker_mm, h.marker_sizes_mm)
    frames = [source.scene.render(i)[0] for i in range(n_frames)]
    t_full: list[float] = []
    t_track: list[float] = []
    searches = 0
    for _ in range(rounds):
        for tracking, times in ((False, t_full), (True, t_track)):
            pipe = PosePipeline(h.camera_model, tags, tracking=tracking)
            for k, img in enumerate(frames):
                t0 = time.perf_counter()
                pipe.process(Frame(img, k, k / 30))
                times.append((time.perf_counter() - t0) * 1000.0)
            if tracking:
                searches = pipe.detector.full_searches  # type: ignore[attr-defined]
    return statistics.median(t_full), statistics.median(t_track), searches
