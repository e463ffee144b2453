"""Calibration files written: ROS camera_info and OpenCV FileStorage round trips, npy pair, backups."""

from __future__ import annotations

import os
import re
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.errors import CalibrationFileError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import (
    NPY_DIST_FILE,
    NPY_MATRIX_FILE,
    NPY_PAIR,
    OPENCV_JSON,
    OPENCV_XML,
    OPENCV_YAML,
    ROS_YAML,
    backup_path,
    load_calibration,
    save_calibration,
    save_npy_pair,
)

# Awkward numbers on purpose: 17 significant digits, tiny and large exponents.
K = np.array(
    [[915.12345678901234, 0.0, 639.49999999999], [0.0, 914.98765432109876, 359.123456789], [0, 0, 1]]
)
D5 = np.array([-0.1203456789012345, 1e-05, 3.3e-07, -2.5e-12, 2.9542589406810080])
D8 = np.array([0.25, -0.0625, 0.001, -0.0005, 0.0078125, 0.5, -0.03125, 1.5e20])
REPORT = {
    "avg_reprojection_error": 0.0351234,
    "views_used": 20,
    "verdict": "usable",
    "verdict_reasons": 'too few views near the image corners (top-left); "quoted" \\ back: slash',
    "calibration_time": "2026-12-12T07:15:30+00:00",
}
ROS_KEYS = [
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
]
# YAML 1.1 floats as PyYAML (ROS's Python tools) reads them: a '.' is required, exponents carry a sign.
YAML11_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+][0-9]+)?$")


def model(d: np.ndarray = D5, name: str = "c920") -> CameraModel:
    return CameraModel(K, d, (1280, 720), name=name)


def _same(a: CameraModel, b: CameraModel) -> None:
    np.testing.assert_array_equal(a.camera_matrix, b.camera_matrix)
    np.testing.assert_array_equal(a.dist_coeffs, b.dist_coeffs)
    assert a.image_size == b.image_size and a.name == b.name


@pytest.mark.parametrize("d", [D5, D8], ids=["plumb_bob", "rational"])
def test_ros_camera_info_has_ros_keys_and_reads_back_exactly(tmp_path: Path, d: np.ndarray) -> None:
    path = tmp_path / "c920.yaml"
    saved = save_calibration(model(d), path, "ros", REPORT)
    assert saved.path == path and saved.backup is None and saved.format == ROS_YAML
    text = path.read_text()
    top = [line.split(":")[0] for line in text.splitlines() if line and not line.startswith((" ", "#"))]
    assert top[: len(ROS_KEYS)] == ROS_KEYS  # exactly camera_calibration's keys, in its order
    assert top[len(ROS_KEYS) :] == list(REPORT)  # then the quality figures
    assert "distortion_model: " + ("plumb_bob" if d.size == 5 else "rational_polynomial") in text
    for line in text.splitlines():
        if "data: [" in line:
            numbers = line.split("[", 1)[1].rstrip("]").split(", ")
            assert all(YAML11_FLOAT.match(x) for x in numbers), line
    back = load_calibration(path)
    _same(back, model(d))
    assert back.extra["source_format"] == ROS_YAML
    assert back.extra["views_used"] == 20 and back.extra["avg_reprojection_error"] == 0.0351234
    assert back.extra["verdict_reasons"] == REPORT["verdict_reasons"]
    np.testing.assert_array_equal(back.extra["rectification_matrix"], np.eye(3))
    p = back.extra["projection_matrix"]
    assert p.shape == (3, 4) and np.all(p[:, 3] == 0)
    new_k, _ = cv2.getOptimalNewCameraMatrix(K, d, (1280, 720), 0.0)
    np.testing.assert_allclose(p[:, :3], new_k)


@pytest.mark.parametrize("suffix,fmt", [(".yaml", OPENCV_YAML), (".xml", OPENCV_XML), (".json", OPENCV_JSON)])
def test_opencv_filestorage_reads_back_exactly(tmp_path: Path, suffix: str, fmt: str) -> None:
    path = tmp_path / f"cam{suffix}"
    saved = save_calibration(model(D8, name='odd "name" here'), path, "opencv", REPORT)
    assert saved.format == fmt
    back = load_calibration(path)
    _same(back, model(D8, name='odd "name" here'))
    assert back.extra["source_format"] == fmt and back.extra["verdict"] == "usable"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # OpenCV's own reader sees the usual nodes
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), K)
    assert int(fs.getNode("image_width").real()) == 1280
    fs.release()


def test_npy_pair_is_the_originals_and_reads_back(tmp_path: Path) -> None:
    saved = save_npy_pair(model(), tmp_path / "npy")
    assert [s.path.name for s in saved] == [NPY_MATRIX_FILE, NPY_DIST_FILE]
    assert np.load(tmp_path / "npy" / NPY_DIST_FILE).shape == (1, 5)  # as cv2.calibrateCamera returns it
    back = load_calibration(tmp_path / "npy", image_size=(1280, 720))
    np.testing.assert_array_equal(back.camera_matrix, K)
    np.testing.assert_array_equal(back.dist_coeffs, D5)
    assert back.extra["source_format"] == NPY_PAIR


def test_an_existing_calibration_is_kept_as_a_dated_backup(tmp_path: Path) -> None:
    path = tmp_path / "c920.yaml"
    save_calibration(model(), path)
    old = path.read_bytes()
    stamp = 1_797_059_730  # the old file's time names the backup
    os.utime(path, (stamp, stamp))
    other = CameraModel(K * [[1.01], [1.01], [1]], D5, (1280, 720), name="c920")
    saved = save_calibration(other, path, report={"views_used": 30})
    assert saved.backup is not None and saved.backup.read_bytes() == old
    assert re.fullmatch(r"c920\.\d{4}-\d\d-\d\dT\d{6}\.yaml", saved.backup.name)
    assert saved.backup.name == datetime.fromtimestamp(stamp).strftime("c920.%Y-%m-%dT%H%M%S.yaml")
    assert backup_path(path).name != saved.backup.name  # the next backup would not collide
    _same(load_calibration(path), other)
    _same(load_calibration(saved.backup), model())
    # Same second again: a second backup, not an overwritten one.
    os.utime(path, (stamp, stamp))
    third = save_calibration(model(), path)
    assert third.backup is not None and third.backup != saved.backup and third.backup.name.endswith("-2.yaml")
    # The same content again: nothing to keep.
    assert save_calibration(model(), path).backup is None
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["c920.yaml", saved.backup.name, third.backup.name]
    )


def test_npy_pair_backups(tmp_path: Path) -> None:
    save_npy_pair(model(), tmp_path)
    matrix, dist = save_npy_pair(model(D5 * 2), tmp_path)
    assert matrix.backup is None  # unchanged: nothing to keep
    assert dist.backup is not None and np.array_equal(np.load(dist.backup), D5.reshape(1, -1))
    back = load_calibration(tmp_path, image_size=(1280, 720))
    np.testing.assert_array_equal(back.dist_coeffs, D5 * 2)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "c920.yaml"
    save_calibration(model(), path)
    old = path.read_bytes()

    def disk_full(src: str, dst: str) -> None:  # the machine edge: the filesystem refuses
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", disk_full)
    with pytest.raises(CalibrationFileError) as e:
        save_calibration(model(D5 * 3), path)
    assert str(e.value) == f"cannot write {path}: No space left on device"
    assert path.read_bytes() == old
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left behind


def test_writer_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    fourteen = np.zeros(14)
    with pytest.raises(CalibrationFileError, match="5 \\(plumb_bob\\) or 8 .* use --format opencv"):
        save_calibration(model(fourteen), tmp_path / "x.yaml", "ros")
    assert not (tmp_path / "x.yaml").exists()
    save_calibration(model(fourteen), tmp_path / "x.yaml", "opencv")  # OpenCV files hold any model
    _same(load_calibration(tmp_path / "x.yaml"), model(fourteen))
    four = save_calibration(model(D5[:4]), tmp_path / "four.yaml", "ros")
    np.testing.assert_array_equal(load_calibration(four.path).dist_coeffs, [*D5[:4], 0.0])
    with pytest.raises(CalibrationFileError, match="cannot be a quality key"):
        save_calibration(model(), tmp_path / "y.yaml", report={"camera_matrix": 1})
    with pytest.raises(CalibrationFileError, match="must be a number or a string"):
        save_calibration(model(), tmp_path / "y.yaml", report={"views": [1, 2]})
    with pytest.raises(CalibrationFileError, match="unknown calibration format"):
        save_calibration(model(), tmp_path / "y.yaml", "matlab")
    with pytest.raises(CalibrationFileError, match="is a folder"):
        save_calibration(model(), tmp_path)
    assert not (tmp_path / "y.yaml").exists()
