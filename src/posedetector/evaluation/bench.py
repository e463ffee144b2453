"""Speed and accuracy of our pipeline beside plain OpenCV, on the same rendered frames in the same run.

Machines are noisy: methods are interleaved, each frame is timed many times, and the table
quotes medians and ratios.
"""

from __future__ import annotations

import atexit
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from posedetector.evaluation.cramer_rao import (
    ErrorFloor,
    PoseMethod,
    PoseSpread,
    cramer_rao,
    error_floor,
    observed_spread,
)
from posedetector.evaluation.truth import (
    AccuracyStats,
    Method,
    accuracy_frames,
    clutter_frames,
    evaluate,
    plain_opencv,
)
from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rot_x
from posedetector.io.settings import RESOLUTIONS, TagSettings
from posedetector.markers.detector import Refinement
from posedetector.pipeline import PosePipeline
from posedetector.pose.single import solve_marker_pose
from posedetector.sim.effects import Effects
from posedetector.sim.scene import FACING_CAMERA, default_camera
from posedetector.sim.targets import MarkerTarget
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
    ratio: float
    """Median over frames of each frame's ours / plain (both its medians): robust to a machine whose
    speed drifts during the run, since both are timed on the same frame moments apart."""


def _median_ms(fn: Callable[[np.ndarray], object], images: list[np.ndarray], repeat: int) -> list[float]:
    times = []
    for img in images:
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(img)
            times.append((time.perf_counter() - t0) * 1000.0)
    return times


def paired_ms(
    first: Callable[[np.ndarray], object],
    second: Callable[[np.ndarray], object],
    images: list[np.ndarray],
    repeat: int,
    rounds: int = 3,
) -> tuple[list[list[float]], list[list[float]]]:
    """Times (ms) of ``first`` and ``second`` on each image: per image, the two run back to back,
    in alternating order, ``repeat`` times per round."""
    times: tuple[list[list[float]], list[list[float]]] = ([[] for _ in images], [[] for _ in images])
    for r in range(rounds):
        for k, img in enumerate(images):
            for j in range(repeat):
                order = (0, 1) if (r + j) % 2 == 0 else (1, 0)
                for which in order:
                    fn = first if which == 0 else second
                    t0 = time.perf_counter()
                    fn(img)
                    times[which][k].append((time.perf_counter() - t0) * 1000.0)
    return times


def cores_in_use() -> str:
    """The CPU cores this process may run on and OpenCV's threads, in words."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cores} core{'s' if cores != 1 else ''}, OpenCV with {cv2.getNumThreads()} thread(s)"


def use_one_core() -> str:
    """Pins this process to one CPU core (where the system allows) and OpenCV to one thread."""
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    return cores_in_use()


def speed(
    resolutions: list[str],
    n_frames: int,
    repeat: int,
    refinements: list[Refinement],
    progress: Callable[[str], None] = lambda s: None,
    markers_per_frame: int = 3,
) -> list[SpeedRow]:
    rows = []
    for res in resolutions:
        w, h = RESOLUTIONS[res]
        progress(f"rendering {n_frames} frames at {res}")
        frames = accuracy_frames(n_frames, w, h, seed=7, markers_per_frame=markers_per_frame)
        images = [f.image for f in frames]
        cam = frames[0].camera
        for refine in refinements:
            # Our refinements run on OpenCV's unrefined corners: compare with plain default.
            plain_refine = "none" if refine in ("edges", "model") else refine
            plain = plain_opencv(cam, frames[0].dictionary, frames[0].side_mm, plain_refine)
            ours = pipeline_method(
                PosePipeline(cam, TagSettings(frames[0].dictionary, frames[0].side_mm), refine)
            )
            plain(images[0]), ours(images[0])  # warm-up
            t_plain, t_ours = paired_ms(plain, ours, images, repeat)
            ratio = statistics.median(
                statistics.median(o) / statistics.median(p) for p, o in zip(t_plain, t_ours, strict=True)
            )
            rows.append(
                SpeedRow(
                    res,
                    f"{plain_refine} / {refine}",
                    statistics.median(t for times in t_plain for t in times),
                    statistics.median(t for times in t_ours for t in times),
                    ratio,
                )
            )
            progress(
                f"{res} {refine}: plain {rows[-1].plain_ms:.2f} ms, ours {rows[-1].ours_ms:.2f} ms, "
                f"ratio {ratio:.2f}"
            )
    return rows


@dataclass(frozen=True)
class Scenario:
    name: str
    width: int = 1280
    height: int = 720
    side_mm: float = 50.0
    distance_mm: tuple[float, float] = (250.0, 1000.0)
    dictionary: str = "DICT_6X6_250"
    markers_per_frame: int = 1
    effects: Effects | None = None
    occlude: bool = False


SCENARIOS = [
    Scenario("720p"),
    Scenario("480p", 640, 480),
    Scenario("1080p", 1920, 1080),
    Scenario("720p, 20 mm markers 200-600 mm", side_mm=20.0, distance_mm=(200.0, 600.0)),
    Scenario("720p, strong blur (sigma 2 px)", effects=Effects(2.0, 0.015, 0.012, 0.3)),
    Scenario("720p, one corner occluded", occlude=True),
    Scenario("720p, AprilTag 36h11, 4 markers", dictionary="DICT_APRILTAG_36h11", markers_per_frame=4),
]


_PUPIL: dict[str, object] = {}


def pupil_apriltags_method(camera: CameraModel, side_mm: float) -> Method | None:
    """AprilTag 3 (pupil-apriltags, tag36h11, decimate 2) corners, posed like ours; None if not installed."""
    try:
        from pupil_apriltags import Detector
    except ImportError:
        return None
    # One detector for the whole process, never destroyed: pupil-apriltags 1.0.4 frees the tag
    # family before the detector, which corrupts the heap (pupil-labs/apriltags#39, #65); here it
    # aborted the process at exit after a full run. The process's end frees its memory anyway.
    det = _PUPIL.get("det")
    if det is None:
        det = _PUPIL["det"] = Detector(families="tag36h11", quad_decimate=2.0)
        atexit.register(setattr, det, "tag_detector_ptr", None)  # its __del__ then does nothing

    def method(image: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        out = []
        for d in det.detect(gray):
            # AprilTag's corner order → OpenCV's (tl, tr, br, bl); AprilTag puts pixel centres at +0.5.
            corners = np.asarray(d.corners, np.float64)[[1, 0, 3, 2]] - 0.5
            rvec, tvec, _ = solve_marker_pose(corners, side_mm, camera)
            out.append((int(d.tag_id), rvec, tvec))
        return out

    return method


@dataclass
class AccuracyRow:
    scenario: str
    method: str
    stats: AccuracyStats
    ms_per_frame: float


def _timed(method: Method, frames: list) -> tuple[AccuracyStats, float]:
    times = []

    def wrapped(img: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        t0 = time.perf_counter()
        out = method(img)
        times.append((time.perf_counter() - t0) * 1000.0)
        return out

    return evaluate(wrapped, frames), statistics.median(times)


def accuracy(
    n_frames: int, progress: Callable[[str], None] = lambda s: None, scenarios: list[Scenario] | None = None
) -> tuple[list[AccuracyRow], dict[str, int]]:
    """Every scenario with every method on the same frames; and false detections on clutter per method."""
    rows = []
    for sc in scenarios or SCENARIOS:
        progress(f"rendering {n_frames} frames: {sc.name}")
        frames = accuracy_frames(
            n_frames, sc.width, sc.height, seed=1, side_mm=sc.side_mm, distance_mm=sc.distance_mm,
            dictionary=sc.dictionary, markers_per_frame=sc.markers_per_frame, effects=sc.effects,
            occlude=sc.occlude,
        )  # fmt: skip
        cam = frames[0].camera
        methods: list[tuple[str, Method | None]] = [
            ("OpenCV default (no refinement)", plain_opencv(cam, sc.dictionary, sc.side_mm, "none")),
            ("OpenCV SUBPIX", plain_opencv(cam, sc.dictionary, sc.side_mm, "subpix")),
            ("OpenCV APRILTAG", plain_opencv(cam, sc.dictionary, sc.side_mm, "apriltag")),
            ("posedetector", pipeline_method(PosePipeline(cam, TagSettings(sc.dictionary, sc.side_mm)))),
            (
                "posedetector --refine model",
                pipeline_method(PosePipeline(cam, TagSettings(sc.dictionary, sc.side_mm), "model")),
            ),
        ]
        if sc.dictionary == "DICT_APRILTAG_36h11":
            methods.append(("AprilTag 3 (pupil-apriltags)", pupil_apriltags_method(cam, sc.side_mm)))
        for name, method in methods:
            if method is None:
                progress(f"  {name}: not installed (pip install pupil-apriltags), skipped in this table")
                continue
            stats, ms = _timed(method, frames)
            rows.append(AccuracyRow(sc.name, name, stats, ms))
    progress("20 marker-free clutter frames")
    clutter = clutter_frames(20)
    cam = accuracy_frames(1, seed=2)[0].camera
    false = {
        "OpenCV default (no refinement)": sum(
            len(plain_opencv(cam, "DICT_6X6_250", 50.0, "none")(c)) for c in clutter
        ),
        "posedetector": sum(
            len(pipeline_method(PosePipeline(cam, TagSettings("DICT_6X6_250", 50.0)))(c)) for c in clutter
        ),
    }
    return rows, false


def format_speed(rows: list[SpeedRow]) -> str:
    lines = [
        "| resolution | refinement (plain / ours) | plain OpenCV ms/frame | posedetector ms/frame "
        "| ratio (median per frame) |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r.resolution} | {r.refine} | {r.plain_ms:.2f} | {r.ours_ms:.2f} | {r.ratio:.2f}x |" for r in rows
    ]
    return "\n".join(lines)


def format_accuracy(rows: list[AccuracyRow]) -> str:
    lines = [
        "| scenario | method | detected | median t mm | p90 t mm | median rot deg | flips >10 deg "
        "| depth bias mm | ms/frame |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r.stats
        lines.append(
            f"| {r.scenario} | {r.method} | {s.detected}/{s.expected} | {s.median_t_mm:.2f} | "
            f"{s.p90_t_mm:.2f} | "
            f"{s.median_rot_deg:.3f} | {s.flips} | {s.median_depth_bias_mm:+.2f} | {r.ms_per_frame:.1f} |"
        )
    return "\n".join(lines)


@dataclass(frozen=True)
class TrackingSpeed:
    plain_ms: float
    """Median ms/frame of plain OpenCV (default detector, IPPE_SQUARE) on the same frames."""
    full_ms: float
    """Median ms/frame searching the whole of every frame (edge fit)."""
    tracked_ms: float
    """The same with tracking."""
    tracked_model_ms: float
    """Tracking with the model fit (``--refine model``)."""
    searches: int
    """Whole-frame searches the tracker made (edge fit run)."""


def tracking_speed(n_frames: int = 90, rounds: int = 3) -> TrackingSpeed:
    """Median ms/frame on the synthetic camera's moving markers at 720p."""
    from posedetector.io.settings import CameraSettings
    from posedetector.sources.synthetic import SyntheticSource

    source = SyntheticSource(CameraSettings("synthetic", 1280, 720, realtime=False))
    h = source.hints
    tags = TagSettings(h.dictionary, h.marker_mm, h.marker_sizes_mm)
    frames = [source.scene.render(i)[0] for i in range(n_frames)]
    runs: list[tuple[bool, Refinement, list[float]]] = [
        (False, "edges", []),
        (True, "edges", []),
        (True, "model", []),
    ]
    searches = 0
    plain = plain_opencv(h.camera_model, h.dictionary, h.marker_mm, "none")
    t_plain: list[float] = []
    for _ in range(rounds):
        t_plain += _median_ms(plain, frames, 1)
        for tracking, refine, times in runs:
            pipe = PosePipeline(h.camera_model, tags, refine, tracking=tracking)
            for k, img in enumerate(frames):
                t0 = time.perf_counter()
                pipe.process(Frame(img, k, k / 30))
                times.append((time.perf_counter() - t0) * 1000.0)
            if tracking and refine == "edges":
                searches = pipe.detector.full_searches  # type: ignore[attr-defined]
    full, tracked, tracked_model = (statistics.median(times) for _, _, times in runs)
    return TrackingSpeed(statistics.median(t_plain), full, tracked, tracked_model, searches)


@dataclass(frozen=True)
class EfficiencyCase:
    resolution: str
    tvec_mm: tuple[float, float, float]
    tilt_deg: float
    effects: Effects

    @property
    def name(self) -> str:
        blur = "" if self.effects.blur_sigma_px == 0.9 else f", blur {self.effects.blur_sigma_px:g} px"
        return f"{self.resolution}, {self.tvec_mm[2]:.0f} mm, {self.tilt_deg:.0f} deg{blur}"


_WEBCAM = Effects(blur_sigma_px=0.9, noise_sigma=0.015, shot_noise=0.012, lighting=0.0, clutter=False)
EFFICIENCY_CASES = [
    EfficiencyCase("480p", (20.0, 10.0, 900.0), 30.0, _WEBCAM),
    EfficiencyCase("480p", (-40.0, 20.0, 500.0), 45.0, _WEBCAM),
    EfficiencyCase("720p", (30.0, 20.0, 400.0), 20.0, _WEBCAM),
    EfficiencyCase("720p", (100.0, -50.0, 800.0), 40.0, Effects(1.5, 0.04, 0.02, 0.0, False)),
    EfficiencyCase("1080p", (-50.0, 10.0, 300.0), 10.0, _WEBCAM),
]


@dataclass
class EfficiencyRow:
    case: str
    method: str
    bound: PoseSpread
    spread: PoseSpread
    posed: int
    draws: int


def single_marker(method: Method, marker_id: int) -> PoseMethod:
    """``method``'s pose of marker ``marker_id`` alone, or None when it did not find it."""

    def one(image: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        found = [(rv, tv) for i, rv, tv in method(image) if i == marker_id]
        return found[0] if found else None

    return one


def efficiency(draws: int, progress: Callable[[str], None]) -> list[EfficiencyRow]:
    """Scatter of one still 50 mm marker over frames with fresh noise, beside the Cramér–Rao bound."""
    rows = []
    target = MarkerTarget("DICT_6X6_250", 3, 50.0)
    for case in EFFICIENCY_CASES:
        progress(f"precision: {case.name}")
        width, height = RESOLUTIONS[case.resolution]
        camera = default_camera(width, height)
        rvec = matrix_to_rvec(rot_x(case.tilt_deg) @ FACING_CAMERA)
        tvec = np.array(case.tvec_mm)
        bound = cramer_rao(camera, target, rvec, tvec, case.effects)
        methods = {
            "posedetector": pipeline_method(
                PosePipeline(camera, TagSettings(target.dictionary, target.side_mm))
            ),
            "posedetector --refine model": pipeline_method(
                PosePipeline(camera, TagSettings(target.dictionary, target.side_mm), "model")
            ),
            "OpenCV APRILTAG": plain_opencv(camera, target.dictionary, target.side_mm, "apriltag"),
        }
        for name, method in methods.items():
            one = single_marker(method, target.marker_id)
            spread, posed = observed_spread(one, camera, target, rvec, tvec, case.effects, draws)
            rows.append(EfficiencyRow(case.name, name, bound, spread, posed, draws))
    return rows


def format_efficiency(rows: list[EfficiencyRow]) -> str:
    lines = [
        "| view | method | posed | σz bound mm | σz mm | × bound | σ rot bound deg | σ rot deg | × bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.case} | {r.method} | {r.posed}/{r.draws} | {r.bound.t_mm[2]:.3f} | {r.spread.t_mm[2]:.3f} "
            f"| {r.spread.t_mm[2] / r.bound.t_mm[2]:.1f} | {r.bound.rot_total_deg:.3f} "
            f"| {r.spread.rot_total_deg:.3f} | {r.spread.rot_total_deg / r.bound.rot_total_deg:.1f} |"
        )
    return "\n".join(lines)


@dataclass
class FloorRow:
    scenario: str
    refine: str
    floor: ErrorFloor
    ours: AccuracyStats


def accuracy_floor(
    n_frames: int, progress: Callable[[str], None], scenarios: list[Scenario] | None = None
) -> list[FloorRow]:
    """For the accuracy scenarios at each resolution, what a method at the Cramér–Rao bound would
    score beside what ours scores, on the same frames (those of ``bench --accuracy``).

    Each marker's bound has the frame's uneven light at the marker's centre, but a grey
    background instead of the clutter: a method that meets the goals must come at least this close
    to it.
    """
    rows = []
    for sc in scenarios or [s for s in SCENARIOS if s.name in RESOLUTIONS]:
        progress(f"floor: rendering {n_frames} frames and their bounds: {sc.name}")
        frames = accuracy_frames(
            n_frames, sc.width, sc.height, seed=1, side_mm=sc.side_mm, dictionary=sc.dictionary
        )
        views = [
            (f.camera, MarkerTarget(f.dictionary, i, f.side_mm), rv, tv, f.gain[i])
            for f in frames
            for i, (rv, tv) in f.truth.items()
        ]
        floor = error_floor(views, sc.effects or _WEBCAM)
        cam = frames[0].camera
        tags = TagSettings(sc.dictionary, sc.side_mm)
        for refine in ("edges", "model"):
            ours = evaluate(pipeline_method(PosePipeline(cam, tags, refine)), frames)
            rows.append(FloorRow(sc.name, refine, floor, ours))
    return rows


def format_floor(rows: list[FloorRow]) -> str:
    lines = [
        "| scenario | at the bound: median mm / p90 mm / rot deg | refinement | posedetector "
        "| × bound (p90, rot) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        f, o = r.floor, r.ours
        lines.append(
            f"| {r.scenario} | {f.median_t_mm:.2f} / {f.p90_t_mm:.2f} / {f.median_rot_deg:.3f} | {r.refine} "
            f"| {o.median_t_mm:.2f} / {o.p90_t_mm:.2f} / {o.median_rot_deg:.3f} "
            f"| {o.p90_t_mm / f.p90_t_mm:.1f}, {o.median_rot_deg / f.median_rot_deg:.1f} |"
        )
    return "\n".join(lines)
