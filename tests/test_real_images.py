"""Real photos with published reference values (tests/data/real, see each SOURCE.md)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.cli import main
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import TagSettings
from posedetector.markers import dictionaries
from posedetector.markers.detector import MarkerDetector
from posedetector.markers.refine.model import ModelRefiner
from posedetector.pipeline import PosePipeline
from posedetector.sources.base import Frame


def gold_corners(path: Path, image: str) -> dict[int, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, _dict, marker_id, *xy = line.split()
        if name == image:
            out[int(marker_id)] = np.array(xy, dtype=float).reshape(4, 2)
    return out


@pytest.mark.parametrize(
    ("folder", "image"),
    [
        ("aruco-opencv-tutorial", "singlemarkersoriginal.jpg"),
        ("charuco-opencv-tutorial", "img_01.jpg"),
        ("charuco-opencv-tutorial", "chocclusion_original.jpg"),
    ],
)
@pytest.mark.parametrize("refine", ["none", "subpix"])
def test_opencv_tutorial_markers_match_gold_corners(
    real_data: Path, folder: str, image: str, refine: str
) -> None:
    gold = gold_corners(real_data / folder / "gold_marker_corners.txt", image)
    img = cv2.imread(str(real_data / folder / image))
    found = {d.marker_id: d.corners_px for d in MarkerDetector("DICT_6X6_250", refine).detect(img)}
    assert sorted(found) == sorted(gold)
    worst = max(np.abs(found[i] - gold[i]).max() for i in gold)
    assert worst <= 1.0  # OpenCV's own test tolerance for these images


def _tutorial_poses(real_data: Path, refine: str) -> dict[int, np.ndarray]:
    d = real_data / "aruco-opencv-tutorial"
    img = cv2.imread(str(d / "singlemarkersoriginal.jpg"))
    camera = load_calibration(d / "tutorial_camera_params.yml", image_size=(640, 480))
    result = PosePipeline(camera, TagSettings("DICT_6X6_250", 50.0), refine).process(Frame(img, 0, 0.0))
    return {m.marker_id: m.tvec_mm for m in result.markers}


def test_tutorial_poses_match_source_cross_check(real_data: Path) -> None:
    # SOURCE.md's cross-check: IPPE_SQUARE on OpenCV's unrefined corners, tvec in metres.
    expected = {
        23: (-0.0109, -0.0847, 0.8481), 40: (0.0638, 0.0734, 0.6759), 62: (-0.1314, -0.0053, 0.7510),
        98: (0.1484, 0.0122, 0.7351), 124: (0.1198, -0.1219, 0.8816), 203: (-0.1586, -0.1324, 0.8780),
    }  # fmt: skip
    got = _tutorial_poses(real_data, "none")
    assert sorted(got) == sorted(expected)
    for i, t_m in expected.items():
        t = np.array(t_m) * 1000.0
        assert np.linalg.norm(got[i] - t) < 0.002 * np.linalg.norm(t), i


@pytest.mark.parametrize("refine", ["edges", "model"])
def test_our_refinements_agree_with_apriltag_refinement_on_real_photo(real_data: Path, refine: str) -> None:
    # Unrefined corners land inwards, so distances read long; our edge fit and model fit and
    # OpenCV's (slow, independent) AprilTag refinement agree with each other instead.
    ours = _tutorial_poses(real_data, refine)
    april = _tutorial_poses(real_data, "apriltag")
    plain = _tutorial_poses(real_data, "none")
    for i in april:
        dist = np.linalg.norm(april[i])
        assert np.linalg.norm(ours[i] - april[i]) < 0.006 * dist, i
    assert np.median([plain[i][2] - april[i][2] for i in april]) > 5.0  # the bias we remove, in mm


def _apriltag_reference(path: Path) -> list[np.ndarray]:
    refs = []
    for line in path.read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        if len(nums) == 9:
            pts = np.array(nums[1:]).reshape(4, 2)
            # AprilTag corner order and pixel convention → OpenCV's (SOURCE.md).
            refs.append(pts[[1, 0, 3, 2]] - 0.5)
    return refs


@pytest.mark.parametrize(
    ("stem", "min_matched"),
    [("33369213973_9d9bb4cc96_c", 12), ("34085369442_304b6bafd9_c", 15), ("34139872896_defdb2f8d9_c", 9)],
)
def test_apriltag_library_reference_detections(real_data: Path, stem: str, min_matched: int) -> None:
    d = real_data / "apriltag-nasa-swarmathon"
    img = cv2.imread(str(d / f"{stem}.jpg"))
    refs = _apriltag_reference(d / f"{stem}.txt")
    dets = MarkerDetector("DICT_APRILTAG_36h11", "subpix").detect(img)
    assert dets and all(x.marker_id == 0 for x in dets)  # every tag on the cubes is id 0
    matched = 0
    for ref in refs:
        dist = [np.abs(x.corners_px - ref).max() for x in dets]
        if dist and min(dist) < 4.0:
            matched += 1
    assert matched >= min_matched  # what OpenCV 5.1 with SUBPIX matches (SOURCE.md): tiny, oblique tags


def test_model_fit_defers_to_the_edge_fit_where_the_model_does_not_fit(real_data: Path) -> None:
    # A sharpened JPEG of tiny tags: on one tag the unchecked model fit pulls a corner 1.2 px away
    # from both the edge fit and AprilTag 3's corners. Fits that disagree with the edge fit beyond
    # its own uncertainty are not used.
    d = real_data / "apriltag-nasa-swarmathon"
    stem = "33369213973_9d9bb4cc96_c"
    img = cv2.imread(str(d / f"{stem}.jpg"))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    cells = dictionaries.marker_cells("DICT_APRILTAG_36h11", 0)
    edges = MarkerDetector("DICT_APRILTAG_36h11", "edges").detect(img)
    model = MarkerDetector("DICT_APRILTAG_36h11", "model").detect(img)
    unchecked = [ModelRefiner(None).refine(gray, e.corners_px, cells).fit for e in edges]
    assert (
        max(np.abs(u.corners_px - e.corners_px).max() for u, e in zip(unchecked, edges, strict=True) if u)
        > 1.0
    )
    checked = 0
    for e, m in zip(edges, model, strict=True):
        if e.corner_sigma_px is not None:  # (where the edge fit failed, nothing to agree with)
            assert np.abs(m.corners_px - e.corners_px).max() <= 0.1 + 5.0 * e.corner_sigma_px + 1e-9
            checked += 1
    assert checked >= 9
    refs = _apriltag_reference(d / f"{stem}.txt")
    for found in (edges, model):
        errors = []
        for ref in refs:
            best = min(found, key=lambda x: np.abs(x.corners_px - ref).max())
            errors.append(float(np.linalg.norm(best.corners_px - ref, axis=1).mean()))
        assert np.median(errors) < 0.45  # px from AprilTag 3's own fit of the same tags


def test_detect_cli_on_real_image_folder(
    real_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    d = real_data / "aruco-opencv-tutorial"
    folder = tmp_path / "frames"
    folder.mkdir()
    shutil.copy(d / "singlemarkersoriginal.jpg", folder / "a_first.jpg")
    shutil.copy(d / "singlemarkersoriginal.jpg", folder / "b_second.jpg")
    code = main(
        [
            "detect",
            "--source",
            str(folder),
            "--calib",
            str(d / "tutorial_camera_params.yml"),
            "--dict",
            "DICT_6X6_250",
            "--marker-mm",
            "50",
            "--jsonl",
            "-",
        ]
    )
    assert code == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["image"] for x in lines] == ["a_first.jpg", "b_second.jpg"]
    assert sorted(m["id"] for m in lines[0]["markers"]) == [23, 40, 62, 98, 124, 203]
