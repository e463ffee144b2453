"""Tracking: searching near the last corners finds what a full-frame search finds."""

from __future__ import annotations

import numpy as np

from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.markers.detector import TrackingDetector
from posedetector.pipeline import PosePipeline
from posedetector.sources.synthetic import SyntheticSource


def test_tracking_matches_full_frame_detection_on_moving_markers() -> None:
    source = SyntheticSource(CameraSettings("synthetic", realtime=False))
    h = source.hints
    tags = TagSettings(h.dictionary, h.marker_mm, h.marker_sizes_mm)
    full = PosePipeline(h.camera_model, tags)
    tracked = PosePipeline(h.camera_model, tags, tracking=True)
    frames = 0
    worst = 0.0
    for frame in source.frames():
        if frames == 60:
            break
        # Skip ahead so the markers move fast: 10 frames of the scene per step (3 x real speed).
        if frame.index % 3:
            continue
        a, b = full.process(frame).markers, tracked.process(frame).markers
        assert [m.marker_id for m in a] == [m.marker_id for m in b], frame.index
        for ma, mb in zip(a, b, strict=True):
            worst = max(worst, float(np.linalg.norm(ma.tvec_mm - mb.tvec_mm)))
        frames += 1
    assert worst < 0.1  # mm: the same corners, refined the same way
    det = tracked.detector
    assert isinstance(det, TrackingDetector)
    assert det.full_searches <= frames // 5  # most frames were searched in windows only
