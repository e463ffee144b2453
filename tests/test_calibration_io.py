"""Calibration files: OpenCV tutorial files, ROS YAML, FileStorage round trips, the npy pair, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.errors import CalibrationFileError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import (
    NPY_PAIR,
    OPENCV_JSON,
    OPENCV_XML,
    OPENCV_YAML,
    ROS_YAML,
    calibration_to_summary,
    load_calibration,
)

# What ROS camera_calibration (calibrator.py lryaml, "%8f" numbers) writes for the monocular tutorial's
# result (image_pipeline camera_calibration/doc/tutorial_mono.rst: K, D, R, P, 640x480, narrow_stereo/left).
ROS_PLUMB_BOB = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [430.215550, 0.000000, 306.691343, 0.000000, 430.531693, 227.224800, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.337586, 0.111612, -0.000218, -0.000030, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [1.000000, 0.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 0.000000, \
1.000000, 0.000000]
"""

# The yaml-cpp style of camera_calibration_parsers (writeCalibrationYml): cols = len(D), 0 for 0.0.
ROS_RATIONAL = """\
image_width: 1280
image_height: 720
camera_name: wide
camera_matrix:
  rows: 3
  cols: 3
  data: [912.40625381469727, 0, 641.25, 0, 913.1011962890625, 362.875, 0, 0, 1]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.25, -0.0625, 0.001, -0.0005, 0.0078125, 0.5, -0.03125, 0.015625]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [912.40625381469727, 0, 641.25, 0, 0, 913.1011962890625, 362.875, 0, 0, 0, 1, 0]
"""

K_CHARUCO = np.array(
    [
        [452.51072219637672, 0.0, 317.70297317353277],
        [0.0, 456.76707935146891, 277.75155919135995],
        [0.0, 0.0, 1.0],
    ]
)
D_CHARUCO = np.array(
    [
        0.12136925618707872,
        -1.0854664722560681,
        0.00011786843796668460,
        -0.00046240686046485508,
        2.9542589406810080,
    ]
)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- real OpenCV tutorial files


def test_aruco_tutorial_camera_published_values(real_data: Path) -> None:
    path = real_data / "aruco-opencv-tutorial" / "tutorial_camera_params.yml"
    m = load_calibration(path, image_size=(640, 480))  # no size in the file; the tutorial images are 640x480
    np.testing.assert_array_equal(m.camera_matrix, [[628.158, 0, 324.099], [0, 628.156, 260.908], [0, 0, 1]])
    np.testing.assert_array_equal(m.dist_coeffs, [0.0995485, -0.206384, 0.00754589, 0.00336531, 0])
    assert m.image_size == (640, 480)
    assert m.name == "tutorial_camera_params"
    assert m.source_file == str(path)
    assert m.extra["source_format"] == OPENCV_YAML


def test_aruco_tutorial_camera_without_size_needs_one(real_data: Path) -> None:
    path = real_data / "aruco-opencv-tutorial" / "tutorial_camera_params.yml"
    with pytest.raises(CalibrationFileError, match=r"tutorial_camera_params\.yml: .*image size"):
        load_calibration(path)


def test_charuco_tutorial_camera_published_values(real_data: Path) -> None:
    path = real_data / "charuco-opencv-tutorial" / "tutorial_camera_charuco.yml"
    m = load_calibration(path, image_size=(1920, 1080))  # ignored: the file records 640x480
    np.testing.assert_array_equal(m.camera_matrix, K_CHARUCO)
    np.testing.assert_array_equal(m.dist_coeffs, D_CHARUCO)
    assert m.image_size == (640, 480)
    assert m.extra["avg_reprojection_error"] == 0.18234905535936044
    assert m.extra["flags"] == 0
    assert m.extra["calibration_time"] == "Wed 08 Dec 2021 05:13:09 PM MSK"


# ----------------------------------------------------------------------------- ROS camera_info YAML


def test_ros_plumb_bob_exact(tmp_path: Path) -> None:
    m = load_calibration(_write(tmp_path, "ost.yaml", ROS_PLUMB_BOB))
    k = [[430.215550, 0, 306.691343], [0, 430.531693, 227.224800], [0, 0, 1]]
    np.testing.assert_array_equal(m.camera_matrix, k)
    np.testing.assert_array_equal(m.dist_coeffs, [-0.337586, 0.111612, -0.000218, -0.000030, 0.0])
    assert m.image_size == (640, 480)
    assert m.name == "narrow_stereo/left"
    assert m.extra["source_format"] == ROS_YAML
    assert m.extra["distortion_model"] == "plumb_bob"
    np.testing.assert_array_equal(m.extra["rectification_matrix"], np.eye(3))
    assert m.extra["projection_matrix"].shape == (3, 4)


def test_ros_content_detected_whatever_the_extension(tmp_path: Path) -> None:
    m = load_calibration(_write(tmp_path, "camera.conf", ROS_PLUMB_BOB))
    assert m.fx == 430.215550 and m.extra["source_format"] == ROS_YAML


def test_ros_written_with_opencv_matrix_tags(tmp_path: Path) -> None:
    # Newer camera_calibration releases write a %YAML:1.0 header and !!opencv-matrix nodes with dt: d.
    text = "%YAML:1.0\n" + ROS_PLUMB_BOB.replace("  data:", "  dt: d\n  data:")
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        text = text.replace(f"{key}:\n", f"{key}: !!opencv-matrix\n")
    assert text.count("!!opencv-matrix") == 4 and text.count("dt: d") == 4
    m = load_calibration(_write(tmp_path, "ost_tagged.yaml", text))
    assert m.fx == 430.215550 and m.dist_coeffs[0] == -0.337586 and m.image_size == (640, 480)
    assert m.extra["source_format"] == ROS_YAML and m.extra["projection_matrix"].shape == (3, 4)


def test_ros_rational_polynomial_8(tmp_path: Path) -> None:
    m = load_calibration(_write(tmp_path, "wide.yaml", ROS_RATIONAL))
    k = [[912.40625381469727, 0, 641.25], [0, 913.1011962890625, 362.875], [0, 0, 1]]
    np.testing.assert_array_equal(m.camera_matrix, k)
    d = [0.25, -0.0625, 0.001, -0.0005, 0.0078125, 0.5, -0.03125, 0.015625]
    np.testing.assert_array_equal(m.dist_coeffs, d)
    assert m.image_size == (1280, 720) and m.name == "wide"


def test_ros_equidistant_rejected(tmp_path: Path) -> None:
    text = (
        ROS_PLUMB_BOB.replace("plumb_bob", "equidistant")
        .replace("cols: 5", "cols: 4")
        .replace("-0.000030, 0.000000]", "-0.000030]")
    )
    path = _write(tmp_path, "fisheye.yaml", text)
    with pytest.raises(CalibrationFileError, match=r"fisheye\.yaml: .*equidistant.*fisheye.*not supported"):
        load_calibration(path)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("plumb_bob", "rational_polynomial", r"rational_polynomial has 8 coefficients.* has 5"),
        ("plumb_bob", "kannala_brandt", r"unsupported distortion_model 'kannala_brandt'"),
        # camera_calibration's Python writer once wrote 'cols: 5' even for 8 coefficients: refuse to guess
        (
            "-0.000030, 0.000000]",
            "-0.000030, 0.0, 0.1, 0.2, 0.3]",
            r"rows x cols = 1x5 = 5 but data has 8 numbers",
        ),
        ("image_height: 480\n", "", r"has image_width but not image_height"),
        ("image_width: 640", "image_width: 640.5", r"'image_width' must be an integer"),
        (
            "430.531693, 227.224800",
            "x, 227.224800",
            r"'camera_matrix.data' must contain numbers, element 4 is 'x'",
        ),
        ("-0.337586, 0.111612", ".nan, 0.111612", r"'distortion_coefficients' contains a non-finite number"),
    ],
)
def test_ros_inconsistent(tmp_path: Path, old: str, new: str, match: str) -> None:
    assert old in ROS_PLUMB_BOB
    path = _write(tmp_path, "bad_ros.yaml", ROS_PLUMB_BOB.replace(old, new))
    with pytest.raises(CalibrationFileError, match=r"bad_ros\.yaml: .*" + match) as info:
        load_calibration(path)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- OpenCV FileStorage round trips


@pytest.mark.parametrize(("ext", "fmt"), [("xml", OPENCV_XML), ("yml", OPENCV_YAML), ("json", OPENCV_JSON)])
def test_filestorage_round_trip(tmp_path: Path, ext: str, fmt: str) -> None:
    path = tmp_path / f"cam.{ext}"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_name", "bench cam")
    fs.write("camera_matrix", K_CHARUCO)
    fs.write("distortion_coefficients", D_CHARUCO.reshape(1, 5))
    fs.write("avg_reprojection_error", 0.125)
    fs.release()
    m = load_calibration(path)
    np.testing.assert_array_equal(m.camera_matrix, K_CHARUCO)
    np.testing.assert_array_equal(m.dist_coeffs, D_CHARUCO)
    assert m.image_size == (640, 480) and m.name == "bench cam"
    assert m.extra == {"avg_reprojection_error": 0.125, "source_format": fmt}


def test_filestorage_aliases_and_image_size_array(tmp_path: Path) -> None:
    path = tmp_path / "calib.xml"
    d14 = np.arange(1, 15) / 1000.0
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("cameraMatrix", K_CHARUCO)
    fs.write("distCoeffs", d14.reshape(14, 1))
    fs.write("imageSize", np.array([800, 600], dtype=np.int32))
    fs.release()
    m = load_calibration(path)
    np.testing.assert_array_equal(m.camera_matrix, K_CHARUCO)
    np.testing.assert_array_equal(m.dist_coeffs, d14)
    assert m.image_size == (800, 600)


def test_plain_lists(tmp_path: Path) -> None:
    text = (
        "image_size: [320, 240]\ncamera_matrix: [[300.5, 0, 160], [0, 301.25, 120], [0, 0, 1]]\n"
        "dist_coeffs: [0.5, -0.25, 0, 0]\n"
    )
    m = load_calibration(_write(tmp_path, "lists.yaml", text))
    np.testing.assert_array_equal(m.camera_matrix, [[300.5, 0, 160], [0, 301.25, 120], [0, 0, 1]])
    np.testing.assert_array_equal(m.dist_coeffs, [0.5, -0.25, 0, 0])
    assert m.image_size == (320, 240)


# ----------------------------------------------------------------------------- npy pair


def _npy_pair(folder: Path) -> Path:
    folder.mkdir()
    np.save(folder / "calibration_matrix.npy", K_CHARUCO)
    np.save(folder / "distortion_coefficients.npy", D_CHARUCO.reshape(1, 5))
    return folder


@pytest.mark.parametrize("which", ["", "calibration_matrix.npy", "distortion_coefficients.npy"])
def test_npy_pair_round_trip(tmp_path: Path, which: str) -> None:
    folder = _npy_pair(tmp_path / "calib")
    m = load_calibration(folder / which if which else folder, image_size=(640, 480))
    np.testing.assert_array_equal(m.camera_matrix, K_CHARUCO)
    np.testing.assert_array_equal(m.dist_coeffs, D_CHARUCO)
    assert m.image_size == (640, 480) and m.name == "calib"
    assert m.extra["source_format"] == NPY_PAIR


def test_npy_pair_needs_image_size(tmp_path: Path) -> None:
    folder = _npy_pair(tmp_path / "calib")
    with pytest.raises(CalibrationFileError, match=r"calib: .*do not record the image size"):
        load_calibration(folder)


def test_npy_pair_bad_matrix_shape(tmp_path: Path) -> None:
    folder = _npy_pair(tmp_path / "calib")
    np.save(folder / "calibration_matrix.npy", np.eye(4))
    with pytest.raises(CalibrationFileError, match=r"calib: calibration_matrix\.npy must hold a 3x3 matrix"):
        load_calibration(folder, image_size=(640, 480))


def test_npy_pair_corrupt(tmp_path: Path) -> None:
    folder = _npy_pair(tmp_path / "calib")
    (folder / "distortion_coefficients.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(CalibrationFileError, match=r"calib: distortion_coefficients\.npy is not a valid"):
        load_calibration(folder, image_size=(640, 480))


# ----------------------------------------------------------------------------- bad input -> one clear line

VALID_OPENCV = """%YAML:1.0
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.1, -0.2, 0., 0., 0. ]
"""


def _bad_cases() -> list[tuple[str, str | bytes | None, str]]:
    """(file name, content (None: do not create; '/': a folder), expected problem)."""
    return [
        ("missing.yaml", None, r"no such file"),
        ("emptydir", "/", r"missing calibration_matrix\.npy and distortion_coefficients\.npy"),
        ("empty.yaml", "", r"file is empty"),
        ("blank.yml", "  \n\n", r"file is empty"),
        ("garbage.yaml", bytes(range(256)) * 4, r"binary data"),
        ("truncated.yaml", "camera_matrix: [1, 2\n", r"cannot parse as YAML"),
        ("scalar.yaml", "just a sentence\n", r"cannot parse as YAML"),
        ("broken.xml", '<?xml version="1.0"?>\n<opencv_storage>\n<camera_matrix>', r"cannot parse as XML"),
        ("other.yaml", "foo: 1\nbar: [1, 2]\n", r"not a camera calibration: no camera matrix and distortion"),
        ("nodist.yaml", VALID_OPENCV.split("distortion_coefficients")[0], r"no distortion coefficients"),
        (
            "scalarmat.yaml",
            VALID_OPENCV.replace("camera_matrix: !!opencv-matrix", "camera_matrix: 5\nx:"),
            r"'camera_matrix' must be a matrix",
        ),
        (
            "shape.yaml",
            VALID_OPENCV.replace("cols: 3", "cols: 4").replace("0., 0., 1. ]", "0., 0., 1., 0., 0., 0. ]"),
            r"'camera_matrix' must be a 3x3 matrix, got 3x4",
        ),
        ("negf.yaml", VALID_OPENCV.replace("[ 600., 0.", "[ -600., 0."), r"focal lengths must be positive"),
        (
            "dist3.yaml",
            VALID_OPENCV.replace("cols: 5", "cols: 3").replace("0.1, -0.2, 0., 0., 0.", "0.1, -0.2, 0."),
            r"got 3",
        ),
        (
            "size0.yaml",
            VALID_OPENCV.replace("image_width: 640", "image_width: 0"),
            r"image size must be positive",
        ),
        ("form.yaml", VALID_OPENCV.replace("0., 0., 1. ]", "0., 0.5, 1. ]"), r"must have the form"),
        ("camera.npy", b"", r"unknown \.npy file"),
        ("disguised.yaml", b"\x93NUMPY\x01\x00", r"is NumPy data"),
    ]


@pytest.mark.parametrize(("name", "content", "problem"), _bad_cases(), ids=[c[0] for c in _bad_cases()])
def test_bad_input_one_clear_line(
    tmp_path: Path, name: str, content: str | bytes | None, problem: str
) -> None:
    path = tmp_path / name
    if content == "/":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationFileError, match=problem) as info:
        load_calibration(path, image_size=(640, 480))
    msg = str(info.value)
    assert name in msg and "\n" not in msg and "Traceback" not in msg


def test_folder_with_half_the_pair(tmp_path: Path) -> None:
    np.save(tmp_path / "calibration_matrix.npy", K_CHARUCO)
    with pytest.raises(CalibrationFileError, match=r"missing distortion_coefficients\.npy \(expected"):
        load_calibration(tmp_path, image_size=(640, 480))


# ----------------------------------------------------------------------------- other sizes, summary


def test_for_image_size_same_aspect_scales_with_warning(real_data: Path) -> None:
    m = load_calibration(real_data / "charuco-opencv-tutorial" / "tutorial_camera_charuco.yml")
    with pytest.warns(UserWarning, match=r"charuco\.yml: calibrated at 640x480, frames are 1280x960"):
        big = m.for_image_size(1280, 960)
    assert big.image_size == (1280, 960)
    assert big.fx == pytest.approx(2 * K_CHARUCO[0, 0], abs=1e-12)
    assert big.fy == pytest.approx(2 * K_CHARUCO[1, 1], abs=1e-12)
    assert big.camera_matrix[0, 2] == pytest.approx((K_CHARUCO[0, 2] + 0.5) * 2 - 0.5, abs=1e-12)
    assert big.camera_matrix[1, 2] == pytest.approx((K_CHARUCO[1, 2] + 0.5) * 2 - 0.5, abs=1e-12)
    np.testing.assert_array_equal(big.dist_coeffs, D_CHARUCO)
    assert m.for_image_size(640, 480) is m


def test_for_image_size_other_aspect_is_an_error(real_data: Path) -> None:
    m = load_calibration(real_data / "charuco-opencv-tutorial" / "tutorial_camera_charuco.yml")
    with pytest.raises(CalibrationFileError, match=r"tutorial_camera_charuco\.yml: .*different aspect ratio"):
        m.for_image_size(1280, 720)


def test_summary() -> None:
    m = CameraModel(K_CHARUCO, D_CHARUCO, (640, 480), name="cam")
    s = calibration_to_summary(m)
    k = K_CHARUCO
    assert s == {
        "name": "cam",
        "size": (640, 480),
        "fx": k[0, 0],
        "fy": k[1, 1],
        "cx": k[0, 2],
        "cy": k[1, 2],
        "dist": D_CHARUCO.tolist(),
        "source_file": None,
    }
