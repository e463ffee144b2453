"""`posedetector detect` end to end: the JSON-lines contract, the synthetic camera, and bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration_helpers import pinhole_calibration
from posedetector.cli import main
from posedetector.geometry.transforms import rotation_angle_deg, rvec_to_matrix
from posedetector.io.settings import CameraSettings
from posedetector.sources.synthetic import SyntheticSource

MARKER_KEYS = {
    "id",
    "dictionary",
    "side_mm",
    "corners_px",
    "rvec",
    "tvec_mm",
    "cam2marker_mm",
    "euler_deg",
    "reprojection_error_px",
    "ambiguity",
    "sigma_mm",
}


REPO = Path(__file__).resolve().parents[1]


def run_cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_synthetic_jsonl_contract_and_truth(capsys: pytest.CaptureFixture) -> None:
    code, out, _ = run_cli(["detect", "--source", "synthetic", "--jsonl", "-", "--max-frames", "5"], capsys)
    assert code == 0
    lines = [json.loads(x) for x in out.splitlines()]
    assert [x["frame"] for x in lines] == [0, 1, 2, 3, 4]
    assert lines[1]["timestamp_s"] == pytest.approx(1 / 30, abs=1e-6)
    assert all("image" not in x for x in lines)
    scene = SyntheticSource(CameraSettings("synthetic")).scene
    for line in lines:
        assert {m["id"] for m in line["markers"]} <= {7, 23, 42}
        assert len(line["markers"]) >= 2
        truth = scene.truth(line["timestamp_s"])
        for m in line["markers"]:
            assert set(m) == MARKER_KEYS
            assert m["dictionary"] == "DICT_6X6_250"
            assert m["side_mm"] == (80.0 if m["id"] == 42 else 50.0)  # the scene's sizes, no flags given
            assert len(m["corners_px"]) == 4 and all(len(c) == 2 for c in m["corners_px"])
            assert set(m["euler_deg"]) == {"roll", "pitch", "yaw"}
            rv, tv = truth[m["id"]]
            assert np.linalg.norm(np.array(m["tvec_mm"]) - tv) < 0.02 * np.linalg.norm(tv)
            assert rotation_angle_deg(rvec_to_matrix(np.array(m["rvec"])), rvec_to_matrix(rv)) < 5.0
            r = rvec_to_matrix(np.array(m["rvec"]))
            assert np.allclose(m["cam2marker_mm"], -r.T @ np.array(m["tvec_mm"]), atol=0.01)


def test_jsonl_to_file_and_frames_without_markers(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    folder = tmp_path / "blank"
    folder.mkdir()
    cv2.imwrite(str(folder / "empty.png"), np.full((480, 640, 3), 128, np.uint8))
    calib = pinhole_calibration(tmp_path / "cam.yaml", 640, 480)
    out_path = tmp_path / "poses.jsonl"
    code, _, err = run_cli(
        ["detect", "--source", str(folder), "--calib", str(calib), "--jsonl", str(out_path)], capsys
    )
    assert code == 0, err
    assert json.loads(out_path.read_text()) == {
        "frame": 0,
        "timestamp_s": 0.0,
        "image": "empty.png",
        "markers": [],
    }


def test_marker_size_flags_override_the_scene(capsys: pytest.CaptureFixture) -> None:
    code, out, _ = run_cli(
        ["detect", "--jsonl", "-", "--max-frames", "1", "--marker-mm", "25", "--marker-size", "7=100"], capsys
    )
    assert code == 0
    sizes = {m["id"]: m["side_mm"] for m in json.loads(out)["markers"]}
    assert sizes.get(7) == 100.0 and sizes.get(23) == 25.0


def test_live_table_without_tty(capsys: pytest.CaptureFixture) -> None:
    code, out, _ = run_cli(["detect", "--max-frames", "3", "--no-realtime"], capsys)
    assert code == 0
    assert "marker in camera" in out and "camera in marker" in out


@pytest.fixture
def image_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.full((480, 640, 3), 100, np.uint8))
    return folder


@pytest.mark.parametrize(
    ("make_args", "expected"),
    [
        (lambda t, f: ["--source", str(f), "--calib", str(t / "missing.yaml")], "missing.yaml"),
        (lambda t, f: ["--source", str(f), "--calib", str(_garbage(t))], "garbage.yaml"),
        (lambda t, f: ["--source", str(f)], "no calibration"),
        (
            lambda t, f: [
                "--source",
                str(f),
                "--calib",
                str(pinhole_calibration(t / "c.yaml", 800, 800)),
            ],
            "aspect ratio",
        ),
        (lambda t, f: ["--source", str(f), "--calib", str(t)], "calibration_matrix.npy"),
        (lambda t, f: ["--dict", "DICT_9X9_50"], "DICT_4X4_50"),
        (lambda t, f: ["--marker-size", "7=abc"], "ID=MM"),
        (lambda t, f: ["--marker-size", "300=20"], "0..249"),
        (lambda t, f: ["--marker-mm", "-5"], "positive"),
        (lambda t, f: ["--source", str(t / "nowhere")], "not found"),
        (lambda t, f: ["--source", "/dev/video99"], "/dev/video99"),
        (lambda t, f: ["--max-frames", "0"], "--max-frames"),
        (lambda t, f: ["--resolution", "huge"], "resolution"),
        (lambda t, f: ["--source", "synthetic:abc"], "synthetic"),
    ],
)
def test_bad_input_gives_one_line_and_nonzero_exit(
    tmp_path: Path, image_folder: Path, make_args, expected: str, capsys: pytest.CaptureFixture
) -> None:
    code, out, err = run_cli(
        ["detect", "--jsonl", "-", "--max-frames", "2", *make_args(tmp_path, image_folder)], capsys
    )
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("posedetector: error:") and expected in lines[0]
    assert "Traceback" not in err


def _garbage(tmp: Path) -> Path:
    p = tmp / "garbage.yaml"
    p.write_bytes(b"\x00\x01 not: [a calibration")
    return p


def test_corrupt_video_mid_run_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    for i in range(40):
        writer.write(np.full((240, 320, 3), i * 5, np.uint8))
    writer.release()
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])
    calib = pinhole_calibration(tmp_path / "c.yaml", 320, 240)
    code, out, err = run_cli(
        ["detect", "--source", str(video), "--calib", str(calib), "--jsonl", "-"], capsys
    )
    assert code != 0
    assert "clip.avi" in err and "Traceback" not in err
    assert len(out.splitlines()) >= 1  # frames before the damage were still reported


def test_real_process_exits_cleanly_without_traceback(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "posedetector", "detect", "--source", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode != 0
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr


def test_ctrl_c_stops_cleanly(tmp_path: Path) -> None:
    import signal
    import time

    out = tmp_path / "poses.jsonl"
    p = subprocess.Popen(
        [sys.executable, "-m", "posedetector", "detect", "--jsonl", str(out), "--realtime"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not out.exists() or out.read_text().count("\n") < 3):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "Traceback" not in err and "stopped" in err
    lines = out.read_text().splitlines()
    assert len(lines) >= 3 and all(json.loads(x)["markers"] is not None for x in lines)


def test_model_refinement_from_the_command_line(capsys: pytest.CaptureFixture) -> None:
    argv = ["detect", "--source", "synthetic", "--jsonl", "-", "--max-frames", "3", "--refine", "model"]
    code, out, _ = run_cli(argv, capsys)
    assert code == 0
    scene = SyntheticSource(CameraSettings("synthetic")).scene
    for line in (json.loads(x) for x in out.splitlines()):
        truth = scene.truth(line["timestamp_s"])
        assert len(line["markers"]) >= 2
        for m in line["markers"]:
            rv, tv = truth[m["id"]]
            assert np.linalg.norm(np.array(m["tvec_mm"]) - tv) < 2.0  # mm, on the synthetic camera
            assert m["sigma_mm"] is not None and max(m["sigma_mm"]) < 2.0


@pytest.mark.parametrize("refine", ["edges", "subpix"])
def test_csv_rows_carry_the_json_lines_values(
    tmp_path: Path, refine: str, capsys: pytest.CaptureFixture
) -> None:
    """--csv: a row per marker with the JSON line's values of the same frame, sigma included (empty
    with OpenCV's refinements, which predict none)."""
    import csv

    from posedetector.app.sinks import CSV_COLUMNS

    jsonl, table = tmp_path / "poses.jsonl", tmp_path / "poses.csv"
    args = ["detect", "--jsonl", str(jsonl), "--csv", str(table), "--max-frames", "4", "--refine", refine]
    code, out, err = run_cli(args, capsys)
    assert code == 0 and out == ""
    assert f"to {jsonl} and {table}" in err
    frames = [json.loads(line) for line in jsonl.read_text().splitlines()]
    with open(table, newline="") as f:
        header, *rows = list(csv.reader(f))
    assert tuple(header) == CSV_COLUMNS and header[-3:] == ["sigma_x_mm", "sigma_y_mm", "sigma_z_mm"]
    expected = []
    for line in frames:
        for m in line["markers"]:
            sigma = m["sigma_mm"]
            assert (sigma is None) == (refine == "subpix")
            expected.append(
                [line["frame"], line["timestamp_s"], line.get("image", ""), m["id"], m["dictionary"]]
                + [m["side_mm"], *m["tvec_mm"], *m["cam2marker_mm"]]
                + [m["euler_deg"][k] for k in ("roll", "pitch", "yaw")]
                + [m["reprojection_error_px"], *(sigma or ["", "", ""])]
            )
    assert len(rows) == len(expected) >= 8
    text_columns = {2, 4}  # image, dictionary
    for row, want in zip(rows, expected, strict=True):
        got = [
            cell if i in text_columns or cell == "" else (int(cell) if i in (0, 3) else float(cell))
            for i, cell in enumerate(row)
        ]
        assert got == want


def test_csv_to_stdout_needs_the_json_lines_in_a_file(capsys: pytest.CaptureFixture) -> None:
    code, out, err = run_cli(["detect", "--csv", "-", "--max-frames", "1"], capsys)
    assert code == 2 and "--csv - needs --jsonl PATH" in err and out == ""


def test_detect_help_documents_csv(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["detect", "--help"])
    out = capsys.readouterr().out
    assert "--csv PATH|-" in out and "CSV row per marker" in " ".join(out.split())


def test_a_bad_csv_path_leaves_the_json_lines_file_as_it_was(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    jsonl = tmp_path / "poses.jsonl"
    jsonl.write_text('{"old": "data"}\n')
    for bad in (str(tmp_path / "no-such-folder" / "p.csv"), str(tmp_path)):
        code, _, err = run_cli(["detect", "--jsonl", str(jsonl), "--csv", bad, "--max-frames", "2"], capsys)
        assert code == 2 and err.count("\n") == 1 and f"cannot write --csv {bad}" in err
        assert jsonl.read_text() == '{"old": "data"}\n'


def test_the_csv_is_the_same_with_or_without_the_json_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Writing poses turns the live table's filter off by default, whichever files are written."""
    alone, beside = tmp_path / "alone.csv", tmp_path / "beside.csv"
    assert run_cli(["detect", "--csv", str(alone), "--max-frames", "5"], capsys)[0] == 0
    args = ["detect", "--csv", str(beside), "--jsonl", str(tmp_path / "p.jsonl"), "--max-frames", "5"]
    assert run_cli(args, capsys)[0] == 0
    rows = alone.read_text().splitlines()
    assert len(rows) > 5 and rows == beside.read_text().splitlines()


def test_an_output_that_is_one_of_the_inputs_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """--jsonl or --csv naming the calibration, the video or an object file destroyed it (exit 0)."""
    calib = pinhole_calibration(tmp_path / "c.yaml", 1280, 720)
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for k in range(3):
        writer.write(np.full((240, 320, 3), 60 * k, np.uint8))
    writer.release()
    (tmp_path / "link.yaml").symlink_to(calib)
    before = {p: p.read_bytes() for p in (calib, video)}
    cases = [
        (["--calib", str(calib), "--jsonl", str(calib)], f"--jsonl {calib} is the --calib file"),
        (["--calib", str(calib), "--jsonl", "-", "--csv", str(tmp_path / "link.yaml")], "--csv"),
        (["--source", str(video), "--calib", str(calib), "--jsonl", str(video)], "is the --source file"),
    ]
    for args, text in cases:
        code, _, err = run_cli(["detect", "--max-frames", "1", *args], capsys)
        assert code == 2 and err.count("\n") == 1 and text in err and "destroy" in err, err
    assert {p: p.read_bytes() for p in (calib, video)} == before
    code, _, err = run_cli(
        ["follow", "--calib", str(calib), "--jsonl", str(calib), "--max-frames", "1"], capsys
    )
    assert code == 2 and f"--jsonl {calib} is the --calib file" in err, err
    assert calib.read_bytes() == before[calib]


@pytest.mark.parametrize("flag", ["--jsonl", "--csv"])
def test_a_write_that_fails_is_one_line_not_a_traceback(flag: str, tmp_path: Path) -> None:
    """/dev/full takes the open and refuses every write (ENOSPC), as a full disk does."""
    assert Path("/dev/full").is_char_device()
    other = ["--jsonl", str(tmp_path / "p.jsonl")] if flag == "--csv" else []
    p = subprocess.run(
        [sys.executable, "-m", "posedetector", "detect", "--max-frames", "3", *other, flag, "/dev/full"],
        capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO / "src")},
    )  # fmt: skip
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last == f"posedetector: error: cannot write {flag} /dev/full: No space left on device"
