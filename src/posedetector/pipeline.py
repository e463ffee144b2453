"""Data flows one way: source → detector → pose → sinks (JSON lines, console table, TUI, pan-tilt)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from posedetector.camera_model import CameraModel
from posedetector.filters import PoseFilter
from posedetector.markers import MarkerDetector, Refinement, TrackingDetector
from posedetector.pose import MarkerPose, solve_marker_candidates, translation_sigma_mm
from posedetector.settings import TagSettings
from posedetector.sources.base import Frame


@dataclass
class FrameResult:
    frame: Frame
    markers: list[MarkerPose]
    latency_ms: float = 0.0
    """Detection + pose time for this frame."""
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """One line of the JSON-lines contract (see docs/jsonl.md)."""
        out: dict = {"frame": self.frame.index, "timestamp_s": round(float(self.frame.timestamp_s), 6)}
        if self.frame.name is not None:
            out["image"] = self.frame.name
        out["markers"] = [m.to_json() for m in self.markers]
        out.update(self.extra)
        return out


class PosePipeline:
    """Detects markers and solves each one's pose with the camera model of the frame's size."""

    AMBIGUOUS = 0.6
    """Above this error ratio the two IPPE poses are too close to call from one frame."""

    def __init__(
        self,
        camera: CameraModel,
        tags: TagSettings,
        refine: Refinement = "edges",
        pose_filter: PoseFilter | None = None,
        tracking: bool = False,
    ) -> None:
        self.camera = camera
        self.tags = tags
        self.detector = (TrackingDetector if tracking else MarkerDetector)(tags.dictionary, refine)
        """With ``tracking``, each frame is searched near the markers of the previous one first."""
        self.pose_filter = pose_filter
        """Temporal filter for streams (``None``: every frame on its own)."""
        self._last_rvec: dict[int, np.ndarray] = {}
        """Each marker's rotation in the previous frame: in a stream, ambiguous views keep to it."""

    def camera_for(self, width: int, height: int) -> CameraModel:
        if self.camera.image_size != (width, height):
            self.camera = self.camera.for_image_size(width, height)
        return self.camera

    def process(self, frame: Frame) -> FrameResult:
        t0 = time.perf_counter()
        h, w = frame.image.shape[:2]
        camera = self.camera_for(w, h)
        poses = []
        for det in self.detector.detect(frame.image, camera):
            side = self.tags.side_mm(det.marker_id)
            cands = solve_marker_candidates(det.corners_px, side, camera)
            prev = self._last_rvec.get(det.marker_id)
            if prev is not None and cands.ambiguity > self.AMBIGUOUS:
                rvec, tvec, err = cands.closest_to(prev)
            else:
                rvec, tvec, err = cands.solutions[0]
            sigma = None
            if det.corner_sigma_px is not None:
                sigma = translation_sigma_mm(rvec, tvec, side, camera, det.corner_sigma_px)
            pose = MarkerPose(det.marker_id, self.tags.dictionary, side, det.corners_px, rvec, tvec, err)
            poses.append(replace(pose, ambiguity=cands.ambiguity, sigma_mm=sigma))
        self._last_rvec = {p.marker_id: p.rvec for p in poses}
        if self.pose_filter is not None:
            poses = self.pose_filter(poses, frame.timestamp_s)
        poses.sort(key=lambda p: p.marker_id)
        return FrameResult(frame, poses, (time.perf_counter() - t0) * 1000.0)

    def run(self, frames: Iterable[Frame], max_frames: int | None = None) -> Iterator[FrameResult]:
        for n, frame in enumerate(frames):
            if max_frames is not None and n >= max_frames:
                return
            yield self.process(frame)


Sink = Callable[[FrameResult], None]
