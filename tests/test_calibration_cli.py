"""`posedetector calibrate` as a user runs it: the report, the files, backups, and every kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.cli import main
from posedetector.io.calibration_files import load_calibration
from posedetector.sim.boards import WavingBoard
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import ChessboardTarget

BOARD = ["--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-mm", "25"]


def run_cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def views(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Ten 640x480 views of a 9x6 chessboard (25 mm) waved in front of the synthetic camera."""
    folder = tmp_path_factory.mktemp("views")
    board = WavingBoard(ChessboardTarget(9, 6, 25.0), default_camera(640, 480), seed=5, partial_fraction=0.0)
    for k in range(10):
        assert cv2.imwrite(str(folder / f"view_{k:02d}.png"), board.render_key(k))
    return folder


def _copy(src: Path, dst: Path, n: int | None = None) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.glob("*.png"))[:n]:
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def _assert_one_line_error(code: int, out: str, err: str, *needles: str) -> None:
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posedetector: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]
    assert "verdict" not in out


def test_calibrate_prints_the_report_and_writes_every_file(
    views: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["calibrate", "--images", str(views), *BOARD, "--npy", "npy", "--report", "r.json"]
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    for needle in (
        "fx, fy",
        "RMS",
        "held out",
        "halves",
        "per view",
        "coverage",
        "verdict",
        "pose      a 50 mm",
    ):
        assert needle in out
    default = tmp_path / "calib_data" / f"{views.name}.yaml"  # calib_data/<camera-name>.yaml
    assert f"wrote calib_data/{views.name}.yaml (ROS camera_info YAML)" in out
    ros = load_calibration(default)
    npy = load_calibration(tmp_path / "npy", image_size=(640, 480))
    np.testing.assert_array_equal(ros.camera_matrix, npy.camera_matrix)
    np.testing.assert_array_equal(ros.dist_coeffs, npy.dist_coeffs)
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["camera_matrix"] == ros.camera_matrix.tolist() and len(report["views"]) == 10
    assert report["verdict"]["level"] == ros.extra["verdict"]
    truth = default_camera(640, 480)
    assert abs(ros.fx / truth.fx - 1) < 0.003 and abs(ros.fy / truth.fy - 1) < 0.003

    # Again, as OpenCV FileStorage to the same default name: the first file is kept as a dated backup.
    code, out, err = run_cli([*args[:-4], "--format", "opencv", "--model", "rational"], capsys)
    assert code == 0, err
    assert "the previous one is kept as calib_data/" in out
    files = sorted(p.name for p in (tmp_path / "calib_data").iterdir())
    assert len(files) == 2 and f"{views.name}.yaml" in files
    backup = next(f for f in files if f != f"{views.name}.yaml")
    np.testing.assert_array_equal(
        load_calibration(tmp_path / "calib_data" / backup).camera_matrix, ros.camera_matrix
    )
    assert load_calibration(default).dist_coeffs.size == 8


def test_pattern_flags_default_to_the_capture_file(
    views: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = _copy(views, tmp_path / "v")
    (folder / "capture.json").write_text(
        json.dumps(
            {
                "pattern": {"pattern": "chessboard", "cols": 9, "rows": 6, "square_mm": 25.0},
                "camera_name": "c920",
            }
        )
    )
    code, out, err = run_cli(
        ["calibrate", "--images", str(folder), "--out", str(tmp_path / "c.yaml")], capsys
    )
    assert code == 0, err
    assert "calibrated c920 from 10 of 10 images" in out
    assert load_calibration(tmp_path / "c.yaml").name == "c920"


@pytest.mark.parametrize(
    "case",
    [
        "missing folder",
        "no images",
        "unreadable image",
        "different sizes",
        "wrong board",
        "too few",
        "no cols",
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(
    case: str, views: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "imgs"
    board = BOARD
    if case == "missing folder":
        needles = ["does not exist"]
    elif case == "no images":
        folder.mkdir()
        (folder / "notes.txt").write_text("hello")
        needles = ["no images in", ".png"]
    elif case == "unreadable image":
        _copy(views, folder, 5)
        (folder / "view_03.png").write_bytes(b"\x89PNG not really")
        needles = ["cannot decode image", "view_03.png"]
    elif case == "different sizes":
        _copy(views, folder, 5)
        small = cv2.resize(cv2.imread(str(folder / "view_02.png")), (320, 240))
        cv2.imwrite(str(folder / "view_02.png"), small)
        needles = ["view_02.png is 320x240", "640x480", "one camera at one resolution"]
    elif case == "wrong board":
        _copy(views, folder, 5)
        board = ["--pattern", "chessboard", "--cols", "10", "--rows", "7", "--square-mm", "25"]
        needles = ["in any of the 5 images", "INNER corners", "9x6 inner corners IS there: --cols 9 --rows 6"]
    elif case == "too few":
        _copy(views, folder, 3)
        needles = ["usable in only 3 of 3 images", "at least 4 views"]
    else:
        _copy(views, folder, 5)
        board = []
        needles = ["give --cols, --rows, --square-mm", "INNER corners"]
    args = ["calibrate", "--images", str(folder), *board, "--npy", "npy", "--report", "r.json"]
    code, out, err = run_cli(args, capsys)
    _assert_one_line_error(code, out, err, *needles)
    assert not (tmp_path / "calib_data").exists() and not (tmp_path / "npy").exists()
    assert not (tmp_path / "r.json").exists()


def test_unwritable_outputs_fail_before_the_work(
    views: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    (tmp_path / "afile").write_text("x")
    cases = [
        (["--out", str(tmp_path)], "is a folder"),
        (["--out", str(tmp_path / "afile" / "c.yaml")], "is a file, not a folder"),
        (["--npy", str(tmp_path / "afile")], "--npy"),
        (["--pattern", "charuco", "--cols", "5", "--rows", "7", "--square-mm", "40"], "--marker-mm"),
    ]
    for extra, needle in cases:
        board = [] if "--pattern" in extra else BOARD
        code, out, err = run_cli(["calibrate", "--images", str(views), *board, *extra], capsys)
        _assert_one_line_error(code, out, err, needle)
