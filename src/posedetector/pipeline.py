"""Data flows one way: source → detector → pose → sinks (JSON lines, console table, TUI, pan-tilt)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.settings import TagSettings
from posedetector.markers.detector import MarkerDetector, Refinement, TrackingDetector
from posedetector.pose.filters import PoseFilter
from posedetector.pose.objects import ObjectPose, RigidObject, solve_object
from posedetector.pose.single import MarkerPose, solve_marker_candidates, translation_sigma_mm
from posedetector.sources.base import Frame


@dataclass
class FrameResult:
    frame: Frame
    markers: list[MarkerPose]
    latency_ms: float = 0.0
    """Detection + pose time for this frame."""
    objects: list[ObjectPose] | None = None
    """Poses of the configured rigid objects in view (None when no object is configured)."""
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """One line of the JSON-lines contract (see docs/jsonl.md)."""
        out: dict = {"frame": self.frame.index, "timestamp_s": round(float(self.frame.timestamp_s), 6)}
        if self.frame.name is not None:
            out["image"] = self.frame.name
        out["markers"] = [m.to_json() for m in self.markers]
        if self.objects is not None:
            out["objects"] = [o.to_json() for o in self.objects]
        out.update(self.extra)
        return out


class PosePipeline:
    """Detects markers and solves each one's pose with the camera model of the frame's size."""

    AMBIGUOUS = 0.6
    """Above this error ratio the two IPPE poses are too close to call from one frame."""
    SEPARATED = 16.0
    """Nor can they be called unless the second explains the corners worse by this χ² (4 σ) for
    the corners' measured noise (why the ratio alone is not enough: docs/algorithms.md, Streams)."""
    REFERENCE_S = 1.0
    """How long an unambiguous pose stays the reference for a marker's ambiguous views, s."""

    def __init__(
        self,
        camera: CameraModel,
        tags: TagSettings,
        refine: Refinement = "edges",
        pose_filter: PoseFilter | None = None,
        tracking: bool = False,
        objects: list[RigidObject] | None = None,
    ) -> None:
        self.camera = camera
        self.objects = list(objects or [])
        # A marker that belongs to an object has the size the object says.
        sizes = dict(tags.marker_sizes_mm)
        for obj in self.objects:
            if obj.dictionary != tags.dictionary:
                raise InputError(
                    f"object {obj.name!r} uses {obj.dictionary}, but markers are {tags.dictionary}"
                )
            for i, c in obj.corners_mm.items():
                sizes[i] = float(np.linalg.norm(c[1] - c[0]))
        self.tags = replace(tags, marker_sizes_mm=sizes)
        self.detector = (TrackingDetector if tracking else MarkerDetector)(tags.dictionary, refine)
        """With ``tracking``, each frame is searched near the markers of the previous one first."""
        self.pose_filter = pose_filter
        """Temporal filter for streams (``None``: every frame on its own)."""
        self._last_rvec: dict[int, np.ndarray] = {}
        """Each marker's rotation in the previous frame: in a stream, ambiguous views keep to it."""
        self._confident: dict[int, tuple[float, np.ndarray]] = {}
        """Per marker, the time and rotation of its last unambiguous pose."""

    def camera_for(self, width: int, height: int) -> CameraModel:
        if self.camera.image_size != (width, height):
            self.camera = self.camera.for_image_size(width, height)
        return self.camera

    def process(self, frame: Frame) -> FrameResult:
        t0 = time.perf_counter()
        h, w = frame.image.shape[:2]
        camera = self.camera_for(w, h)
        poses = []
        detections = self.detector.detect(frame.image, camera)
        for det in detections:
            side = self.tags.side_mm(det.marker_id)
            cands = solve_marker_candidates(det.corners_px, side, camera)
            # Ambiguous: keep to the marker's last unambiguous rotation (if recent), else its last one;
            # an unlucky pick then cannot carry over from one ambiguous frame to the next.
            prev = self._last_rvec.get(det.marker_id)
            confident = self._confident.get(det.marker_id)
            if confident is not None and 0 <= frame.timestamp_s - confident[0] <= self.REFERENCE_S:
                prev = confident[1]
            sigma_px = det.corner_sigma_px
            ambiguous = cands.ambiguity > self.AMBIGUOUS or (
                sigma_px is not None and cands.separation(sigma_px) < self.SEPARATED
            )
            if not ambiguous:
                self._confident[det.marker_id] = (frame.timestamp_s, cands.solutions[0][0])
            if prev is not None and ambiguous:
                rvec, tvec, err = cands.closest_to(prev)
            else:
                rvec, tvec, err = cands.solutions[0]
            sigma = None
            if det.corner_cov_px is not None:
                sigma = translation_sigma_mm(rvec, tvec, side, camera, det.corner_cov_px)
            poses.append(
                MarkerPose(
                    det.marker_id, self.tags.dictionary, side, det.corners_px, rvec, tvec, err,
                    ambiguity=cands.ambiguity, sigma_mm=sigma,
                )
            )  # fmt: skip
        self._last_rvec = {p.marker_id: p.rvec for p in poses}
        if self.pose_filter is not None:
            poses = self.pose_filter(poses, frame.timestamp_s)
        poses.sort(key=lambda p: p.marker_id)
        objects = None
        if self.objects:
            objects = [
                o for o in (solve_object(obj, detections, camera) for obj in self.objects) if o is not None
            ]
        return FrameResult(frame, poses, (time.perf_counter() - t0) * 1000.0, objects)

    def run(self, frames: Iterable[Frame], max_frames: int | None = None) -> Iterator[FrameResult]:
        if max_frames is not None and max_frames < 1:
            return
        for n, frame in enumerate(frames, start=1):
            yield self.process(frame)
            if max_frames is not None and n >= max_frames:
                return  # before pulling (reading, rendering) one frame too many


Sink = Callable[[FrameResult], None]
