"""`posedetector capture` from the synthetic waving board into a fresh folder, then `calibrate` from it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.calibration import compare_models
from posedetector.cli import main
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import CameraSettings
from posedetector.sim.boards import BoardTruth, WavingBoard
from posedetector.sim.scene import default_camera
from posedetector.sim.targets import ChessboardTarget
from posedetector.sources.synthetic_board import SyntheticBoardSource

CHESS = ["--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-mm", "25"]
CHARUCO = ["--pattern", "charuco", "--cols", "5", "--rows", "7", "--square-mm", "40", "--marker-mm", "20"]


def run_cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_capture_then_calibrate_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    views = tmp_path / "views"
    capture = ["capture", "--source", "synthetic-board:3", "--resolution", "640x480", *CHESS]
    code, out, err = run_cli([*capture, "--out", str(views), "--every", "8", "--max-views", "15"], capsys)
    assert code == 0, err
    assert "15 views kept from" in out and "X [" in out and "Skew [" in out
    assert "|" in out and "next: posedetector calibrate --images" in out
    names = sorted(p.name for p in views.iterdir())
    assert names == ["capture.json"] + [f"view_{n:04d}.png" for n in range(1, 16)]
    meta = json.loads((views / "capture.json").read_text())
    assert meta["pattern"]["cols"] == 9 and len(meta["views"]) == 15 and meta["camera_name"] == "synthetic"

    out_file = tmp_path / "cam.yaml"
    code, out, err = run_cli(["calibrate", "--images", str(views), "--out", str(out_file)], capsys)
    assert code == 0, err
    assert "calibrated synthetic from" in out and "verdict" in out
    est = load_calibration(out_file)
    truth = SyntheticBoardSource(CameraSettings("synthetic-board", 640, 480)).hints.camera_model
    assert truth is not None
    assert abs(est.fx / truth.fx - 1) < 0.003 and abs(est.fy / truth.fy - 1) < 0.003
    k, t = est.camera_matrix, truth.camera_matrix
    assert abs(k[0, 2] - t[0, 2]) < 3 and abs(k[1, 2] - t[1, 2]) < 3
    assert compare_models(est, truth).max_px < 0.3


def test_capture_charuco_and_from_an_image_folder(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    first = tmp_path / "charuco"
    capture = ["capture", "--source", "synthetic-board:1", "--resolution", "640x480", *CHARUCO]
    code, out, err = run_cli([*capture, "--out", str(first), "--every", "6", "--max-views", "6"], capsys)
    assert code == 0, err
    assert len(list(first.glob("view_*.png"))) == 6
    # Any frame source works: the captured folder played back as one keeps what differs.
    again = tmp_path / "again"
    code, out, err = run_cli(
        ["capture", "--source", str(first), *CHARUCO, "--out", str(again), "--every", "1"], capsys
    )
    assert code == 0, err
    assert 1 <= len(list(again.glob("view_*.png"))) <= 6


def test_capture_never_writes_over_old_views(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    views = tmp_path / "views"
    views.mkdir()
    (views / "view_0001.png").write_bytes(b"an old view")
    code, out, err = run_cli(["capture", *CHESS, "--out", str(views), "--max-frames", "5"], capsys)
    assert code != 0
    assert err.strip().splitlines() == [
        f"posedetector: error: --out {views} already holds 1 files: give a new folder (views are never "
        "written over old ones)"
    ]
    assert [p.name for p in views.iterdir()] == ["view_0001.png"]
    assert (views / "view_0001.png").read_bytes() == b"an old view"


def test_capture_with_a_wrong_board_size_says_inner_corners(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    frames = tmp_path / "frames"  # a recording of a 9x6 board, captured as if it were 10x7
    frames.mkdir()
    board = WavingBoard(ChessboardTarget(9, 6, 25.0), default_camera(640, 480), seed=2, partial_fraction=0.0)
    for k in range(4):
        cv2.imwrite(str(frames / f"f{k}.png"), board.render_key(k))
    views = tmp_path / "views"
    wrong = ["--pattern", "chessboard", "--cols", "10", "--rows", "7", "--square-mm", "25"]
    code, out, err = run_cli(
        ["capture", "--source", str(frames), *wrong, "--out", str(views), "--every", "1"], capsys
    )
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "not seen in any of 4 frames" in lines[0] and "INNER corners" in lines[0]
    assert not views.exists()  # nothing kept, nothing created


def test_synthetic_board_source_hints_truth_and_lazy_frames() -> None:
    src = SyntheticBoardSource(CameraSettings("synthetic-board:4", 640, 480), ChessboardTarget(9, 6, 25.0))
    with src:
        assert (src.info.width, src.info.height) == (640, 480)
        frames = src.frames()
        skipped = [next(frames) for _ in range(5)]  # not looked at: never rendered
        assert all(f._image is None for f in skipped)  # type: ignore[attr-defined]
        frame = next(frames)
        assert frame.image.shape == (480, 640, 3) and frame.index == 5
        truth = frame.truth
        assert isinstance(truth, BoardTruth)
        cam = src.hints.camera_model
        assert cam is not None
        assert not truth.moving  # the first pose is held still
        found, corners = cv2.findChessboardCornersSB(frame.image, (9, 6))
        assert found  # and the board is where the truth says it is
        proj = cam.project(ChessboardTarget(9, 6, 25.0).corners_mm(), truth.rvec, truth.tvec_mm)
        d = np.linalg.norm(corners.reshape(-1, 2)[:, None] - proj[None], axis=2).min(axis=1)
        assert d.max() < 0.5
    with pytest.raises(Exception, match="synthetic-board:SEED"):
        SyntheticBoardSource(CameraSettings("synthetic-board:x"))
