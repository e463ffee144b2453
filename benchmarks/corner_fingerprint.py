"""A fingerprint of every refinement's corners on a fixed set of 48 rendered frames.

Renders 48 frames with the bench's accuracy scenes (``evaluation.truth.accuracy_frames``, seed 1):
8 each at 480p, 720p and 1080p, and 8 each of the 720p scenes that take the fits' other paths (a
blur of 2 px, an occluded corner, four AprilTags per frame). Each refinement runs on all of them
in that order with one detector per scene (what a detector carries from marker to marker is
part of what is checked). Prints, per refinement, the number of detections and of covariances
and SHA-256 digests of the corners and of the covariances (float64 bytes, with the marker ids):
a refactoring that keeps the corners identical to the last bit keeps these lines identical.

    PYTHONPATH=src python benchmarks/corner_fingerprint.py > /tmp/fingerprint.txt
"""

from __future__ import annotations

import hashlib

import numpy as np

from posedetector.evaluation.truth import TruthFrame, accuracy_frames
from posedetector.markers.detector import MarkerDetector
from posedetector.sim.effects import Effects

FRAMES_PER_SCENE = 8
REFINEMENTS = ("edges", "model", "subpix", "apriltag", "contour", "none")


def scenes() -> list[list[TruthFrame]]:
    """The six scenes' frames (48 in all), each rendered with the same seed."""
    n = FRAMES_PER_SCENE
    return [
        accuracy_frames(n, 640, 480, seed=1),
        accuracy_frames(n, 1280, 720, seed=1),
        accuracy_frames(n, 1920, 1080, seed=1),
        accuracy_frames(n, 1280, 720, seed=1, effects=Effects(2.0, 0.015, 0.012, 0.3)),
        accuracy_frames(n, 1280, 720, seed=1, occlude=True),
        accuracy_frames(n, 1280, 720, seed=1, dictionary="DICT_APRILTAG_36h11", markers_per_frame=4),
    ]


def fingerprint(refine: str, frames_by_scene: list[list[TruthFrame]]) -> str:
    """One line: the refinement, its counts and the digests of its corners and covariances."""
    corners, covs = hashlib.sha256(), hashlib.sha256()
    found = with_cov = 0
    for frames in frames_by_scene:
        detector = MarkerDetector(frames[0].dictionary, refine)
        for frame in frames:
            for det in detector.detect(frame.image, frame.camera):
                found += 1
                marker_id = np.int64(det.marker_id).tobytes()
                corners.update(marker_id + np.ascontiguousarray(det.corners_px, np.float64).tobytes())
                if det.corner_cov_px is None:
                    covs.update(marker_id + b"none")
                else:
                    with_cov += 1
                    covs.update(marker_id + np.ascontiguousarray(det.corner_cov_px, np.float64).tobytes())
    return (
        f"{refine:9s} detections {found:3d}  covariances {with_cov:3d}  "
        f"corners {corners.hexdigest()}  covariances {covs.hexdigest()}"
    )


def main() -> None:
    frames_by_scene = scenes()
    print(f"{sum(len(f) for f in frames_by_scene)} frames")
    for refine in REFINEMENTS:
        print(fingerprint(refine, frames_by_scene), flush=True)


if __name__ == "__main__":
    main()
