"""Rigid objects: one pose from all the markers of a board or marker set, better than any one marker."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.cli import main
from posedetector.errors import InputError
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y, rvec_to_matrix
from posedetector.io.settings import TagSettings
from posedetector.markers.boards import marker_object_points
from posedetector.pipeline import PosePipeline
from posedetector.pose.objects import RigidObject, load_object
from posedetector.sim.effects import Effects, apply_camera, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame

CAM = default_camera(1280, 720)
GRID = {"name": "board", "type": "grid", "dictionary": "DICT_6X6_250", "size": [3, 2], "marker_mm": 40,
        "separation_mm": 10, "first_id": 5}  # fmt: skip


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t with b ≈ a @ R.T + t."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return r, cb - r @ ca


def _render(obj: RigidObject, r_obj: np.ndarray, t_obj: np.ndarray, seed: int) -> np.ndarray:
    placements = []
    for i, corners in obj.corners_mm.items():
        side = float(np.linalg.norm(corners[1] - corners[0]))
        r_m2o, t_m2o = _kabsch(marker_object_points(side), corners)
        placements.append(
            Placement(
                MarkerTarget(obj.dictionary, i, side), matrix_to_rvec(r_obj @ r_m2o), r_obj @ t_m2o + t_obj
            )
        )
    radiance = Renderer(CAM, 2).render(placements, 0.6)
    return to_uint8(
        apply_camera(radiance, Effects(1.0, 0.02, 0.012, 0.2, False), np.random.default_rng(seed))
    )


def test_fused_board_pose_beats_every_single_marker(tmp_path: Path) -> None:
    path = tmp_path / "board.json"
    path.write_text(json.dumps(GRID))
    obj = load_object(path)
    assert obj.marker_ids == [5, 6, 7, 8, 9, 10]
    centre_obj = np.concatenate(list(obj.corners_mm.values())).mean(axis=0)
    pipe = PosePipeline(CAM, TagSettings("DICT_6X6_250", 50.0), objects=[obj])
    fused_err, single_err = [], {i: [] for i in obj.marker_ids}
    rng = np.random.default_rng(4)
    for k in range(12):
        r_obj = rot_x(rng.uniform(-35, 35)) @ rot_y(rng.uniform(-35, 35))  # a board frame faces the camera
        t_obj = (
            np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(600, 1100)])
            - r_obj @ centre_obj
        )
        result = pipe.process(Frame(_render(obj, r_obj, t_obj, k), k, 0.0))
        (pose,) = result.objects
        assert pose.marker_ids == obj.marker_ids
        true_centre = r_obj @ centre_obj + t_obj
        fused_err.append(np.linalg.norm(rvec_to_matrix(pose.rvec) @ centre_obj + pose.tvec_mm - true_centre))
        for m in result.markers:
            assert m.side_mm == pytest.approx(40.0)  # the object's size, not the default 50 mm
            r_m2o, t_m2o = _kabsch(marker_object_points(40.0), obj.corners_mm[m.marker_id])
            r_o2c = rvec_to_matrix(m.rvec) @ r_m2o.T  # the object pose this one marker implies
            t_o2c = m.tvec_mm - r_o2c @ t_m2o
            single_err[m.marker_id].append(np.linalg.norm(r_o2c @ centre_obj + t_o2c - true_centre))
    best_single = min(np.median(v) for v in single_err.values())
    assert np.median(fused_err) < best_single
    assert np.median(fused_err) < 1.0  # mm, at 0.6-1.1 m


def test_marker_set_and_charuco_definitions(tmp_path: Path) -> None:
    spec = {"name": "tool", "dictionary": "DICT_4X4_50", "markers": [
        {"id": 1, "side_mm": 30, "rvec": [0, 0, 0], "tvec_mm": [0, 0, 0]},
        {"id": 2, "side_mm": 20, "rvec": [0, 1.5707963, 0], "tvec_mm": [40, 0, -20]}]}  # fmt: skip
    (tmp_path / "tool.json").write_text(json.dumps(spec))
    tool = load_object(tmp_path / "tool.json")
    assert np.allclose(tool.corners_mm[1][0], [-15, 15, 0])
    assert np.allclose(tool.corners_mm[2][0], [40, 10, -10], atol=1e-6)  # rotated 90° about y
    (tmp_path / "ch.json").write_text(
        json.dumps(
            {
                "type": "charuco",
                "dictionary": "DICT_6X6_250",
                "size": [5, 7],
                "square_mm": 40,
                "marker_mm": 20,
            }
        )
    )
    assert len(load_object(tmp_path / "ch.json").marker_ids) == 17


MARKERS = '{"dictionary": "DICT_4X4_50", "markers": ['


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("not json", "not valid JSON"),
        ('{"type": "grid", "dictionary": "DICT_6X6_250", "size": [3, 2]}', "missing key"),
        ('{"type": "blob", "dictionary": "DICT_6X6_250"}', "unknown type"),
        ('{"dictionary": "DICT_4X4_50", "markers": [{"id": 99, "side_mm": 5}]}', "0..49"),
        ('{"dictionary": "NOPE", "markers": []}', "unknown dictionary"),
        ("[1, 2]", "expected a JSON object"),
        # Lengths, positions and sizes OpenCV would take: a negative side read z = 5044 mm, exit 0;
        # a [0, 0] board or a marker larger than its square raised cv2's SystemError.
        (MARKERS + '{"id": 1, "side_mm": -30}]}', r"id 1: side_mm must be in"),
        (MARKERS + '{"id": 1, "side_mm": NaN}]}', r"side_mm must be in"),
        (MARKERS + '{"id": 1, "side_mm": 30, "tvec_mm": [0, Infinity, 0]}]}', r"id 1: tvec_mm must be three"),
        (
            '{"type": "grid", "dictionary": "DICT_4X4_50", "size": [0, 0], "marker_mm": 40, '
            '"separation_mm": 10}',
            r"size must be two whole numbers of 1..100",
        ),
        (
            '{"type": "charuco", "dictionary": "DICT_4X4_50", "size": [5, 7], "square_mm": 20, '
            '"marker_mm": 30}',
            r"marker_mm 30 must be smaller than square_mm 20",
        ),
    ],
)
def test_bad_object_files(tmp_path: Path, content: str, expected: str) -> None:
    p = tmp_path / "o.json"
    p.write_text(content)
    with pytest.raises(InputError, match=expected) as e:
        load_object(p)
    assert "o.json" in str(e.value) and "\n" not in str(e.value)


def test_detect_reports_objects_in_json_lines(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "board.json").write_text(json.dumps(GRID))
    obj = load_object(tmp_path / "board.json")
    folder = tmp_path / "frames"
    folder.mkdir()
    centre = np.concatenate(list(obj.corners_mm.values())).mean(axis=0)
    cv2.imwrite(str(folder / "f.png"), _render(obj, np.eye(3), np.array([0, 0, 700.0]) - centre, 0))
    calib = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(calib), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", CAM.camera_matrix)
    fs.write("distortion_coefficients", CAM.dist_coeffs.reshape(1, -1))
    fs.release()
    code = main(["detect", "--source", str(folder), "--calib", str(calib), "--dict", "DICT_6X6_250",
                 "--object", str(tmp_path / "board.json"), "--jsonl", "-"])  # fmt: skip
    assert code == 0
    line = json.loads(capsys.readouterr().out)
    (o,) = line["objects"]
    assert o["name"] == "board" and o["marker_ids"] == [5, 6, 7, 8, 9, 10]
    centre_cam = rvec_to_matrix(np.array(o["rvec"])) @ centre + np.array(o["tvec_mm"])
    assert np.linalg.norm(centre_cam - [0, 0, 700.0]) < 1.0
