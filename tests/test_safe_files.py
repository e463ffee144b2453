"""Files a command may read and write: devices, FIFOs, folders and huge files are refused in one line,
sizes and counts are bounded before anything is built, and the npy pair is written as a unit.

Anything that, without the checks, would read without end, block or fill the memory runs in a child
process with a memory limit (``RLIMIT_AS``) and a timeout, so a regression fails the test instead of
the machine. A real device is only named where a regression could at worst read it (``--calib``) or
open it (``--jsonl``), or to ``calibrate`` with no views, which cannot reach its write; anything that
could replace or rename a node (the writers, the settings file) gets private nodes in ``tmp_path``.
"""

from __future__ import annotations

import os
import re
import resource
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import posedetector
from posedetector.cli import main
from posedetector.errors import CalibrationFileError, InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import (
    NPY_DIST_FILE,
    NPY_MANIFEST,
    NPY_MATRIX_FILE,
    load_calibration,
    save_npy_pair,
)
from posedetector.io.files import MAX_INPUT_BYTES, check_input_file, check_output_file
from posedetector.markers.dictionaries import parse_ids
from posedetector.tags import MAX_SIZE_PX
from posedetector.tags import generate as generate_tags

BOARD = ["--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-mm", "25"]
MEMORY_LIMIT_BYTES = 2_000_000 * 1024  # as `ulimit -v 2000000`
TIMEOUT_S = 20
SRC = Path(posedetector.__file__).resolve().parents[1]
K = np.array([[800.0, 0.0, 320.0], [0.0, 801.0, 240.0], [0.0, 0.0, 1.0]])
D = np.array([-0.1, 0.01, 0.001, -0.002, 0.003])
SIZE = (640, 480)


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def run_limited(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """``python argv...`` with this checkout on the path, under the memory limit and the timeout."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, *argv],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        preexec_fn=_limit_memory,
        env=env,
        stdin=subprocess.DEVNULL,
    )


def run_cli_limited(*args: str) -> subprocess.CompletedProcess[str]:
    return run_limited(["-m", "posedetector", *args])


def assert_one_line_refusal(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posedetector: error: "), err
    for needle in needles:
        assert needle in lines[0], lines[0]


def fifo(tmp_path: Path, name: str = "pipe") -> Path:
    path = tmp_path / name
    os.mkfifo(path)
    return path


def private_devices(tmp_path: Path) -> list[Path]:
    """Character devices like /dev/null (1, 3), /dev/zero (1, 5) and /dev/full (1, 7), made in tmp_path
    where the system lets us (as root): a writer that wrongly replaces one harms nothing."""
    nodes = []
    for name, minor in (("null", 3), ("zero", 5), ("full", 7)):
        node = tmp_path / f"dev-{name}"
        try:
            os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, minor))
        except OSError:
            return []
        nodes.append(node)
    return nodes


def private_devices_made(tmp_path: Path) -> list[Path]:
    return [p for p in tmp_path.iterdir() if p.name.startswith("dev-")]


def is_char_device(path: Path) -> bool:
    return stat.S_ISCHR(os.stat(path).st_mode)


def model(scale: float = 1.0) -> CameraModel:
    return CameraModel(K * [[scale], [scale], [1.0]], D * scale, SIZE, name="cam")


# ------------------------------------------------------------------------------- item 3: outputs


@pytest.mark.parametrize("flag", ["--out", "--report"])
def test_calibrate_refuses_an_output_that_is_not_a_regular_file_before_the_work(
    flag: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    images = tmp_path / "no-views"
    images.mkdir()  # refused before the views are looked at: there are none
    pipe = fifo(tmp_path)
    cases = [("/dev/null", "a character device"), ("/dev/zero", "a character device")]
    cases += [("/dev/full", "a character device"), (str(pipe), "a FIFO"), (str(tmp_path), "a folder")]
    for path, kind in cases:
        code = main(["calibrate", "--images", str(images), *BOARD, flag, path])
        _, err = capsys.readouterr()
        assert_one_line_refusal(code, err, f"{flag} {path}", kind)
    assert is_char_device(Path("/dev/null")) and stat.S_ISFIFO(os.stat(pipe).st_mode)


def test_calibrate_refuses_an_npy_folder_holding_a_device(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    images, npy = tmp_path / "no-views", tmp_path / "npy"
    images.mkdir()
    npy.mkdir()
    fifo(npy, NPY_DIST_FILE)
    code = main(["calibrate", "--images", str(images), *BOARD, "--npy", str(npy)])
    _, err = capsys.readouterr()
    assert_one_line_refusal(code, err, f"--npy {npy / NPY_DIST_FILE}", "a FIFO")


_WRITE = (
    "import sys, numpy as np\n"
    "from posedetector.errors import PoseDetectorError\n"
    "from posedetector.geometry.camera_model import CameraModel\n"
    "from posedetector.io.calibration_files import save_calibration, write_atomic\n"
    "from posedetector.io.settings_file import Settings, save_settings\n"
    "from posedetector.tags.files import write_file\n"
    "kind, path = sys.argv[1], sys.argv[2]\n"
    "try:\n"
    "    if kind == 'calibration':\n"
    "        save_calibration(CameraModel(np.diag([800.0, 800.0, 1.0]), np.zeros(5), (640, 480)), path)\n"
    "    elif kind == 'report':\n"
    "        write_atomic(path, b'{}', keep_backup=False)\n"
    "    elif kind == 'settings':\n"
    "        save_settings(Settings(), path)\n"
    "    else:\n"
    "        write_file(__import__('pathlib').Path(path), b'png')\n"
    "except PoseDetectorError as e:\n"
    "    print('refused:', e)\n"
    "else:\n"
    "    print('written')\n"
)


@pytest.mark.parametrize("kind", ["calibration", "report", "settings", "tag"])
def test_a_write_never_reads_a_device_nor_replaces_it(kind: str, tmp_path: Path) -> None:
    """The writers themselves (behind every command and the app) refuse, the node is left as it was."""
    pipe = fifo(tmp_path)
    for path in [str(pipe), *map(str, private_devices(tmp_path))]:
        before = os.stat(path)
        done = run_limited(["-c", _WRITE, kind, path])
        assert done.returncode == 0 and done.stdout.startswith("refused:"), (path, done.stdout, done.stderr)
        assert "not a regular file" in done.stdout and path in done.stdout
        after = os.stat(path)
        assert (after.st_mode, after.st_rdev, after.st_ino) == (before.st_mode, before.st_rdev, before.st_ino)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary left
    assert {p.name for p in tmp_path.iterdir()} <= {"pipe", "dev-null", "dev-zero", "dev-full"}  # no backup


@pytest.mark.parametrize("flag", ["--jsonl", "--csv"])
def test_detect_streams_poses_to_a_device_or_fifo_and_refuses_a_folder(flag: str, tmp_path: Path) -> None:
    """The pose sinks only open and append: /dev/null and a pipe's reader are what users stream to."""
    other = ["--jsonl", str(tmp_path / "p.jsonl")] if flag == "--csv" else []
    done = run_cli_limited("detect", "--source", "synthetic", "--max-frames", "2", *other, flag, "/dev/null")
    assert done.returncode == 0, done.stderr
    pipe = fifo(tmp_path)
    reader = subprocess.Popen(["cat", str(pipe)], stdout=subprocess.PIPE, text=True)
    done = run_cli_limited("detect", "--source", "synthetic", "--max-frames", "2", *other, flag, str(pipe))
    got = reader.communicate(timeout=30)[0]
    assert done.returncode == 0, done.stderr
    assert len(got.splitlines()) >= 2 and "DICT_6X6_250" in got, got[:200]  # the poses came through
    done = run_cli_limited(
        "detect", "--source", "synthetic", "--max-frames", "1", *other, flag, str(tmp_path)
    )
    assert_one_line_refusal(done.returncode, done.stderr, f"cannot write {flag} {tmp_path}", "a folder")
    assert is_char_device(Path("/dev/null"))


# -------------------------------------------------------------------------------- item 3: inputs


def test_detect_refuses_a_calibration_that_is_not_a_regular_file_of_a_sane_size(tmp_path: Path) -> None:
    huge = tmp_path / "huge.yaml"
    with huge.open("wb") as f:  # sparse: takes no disk
        f.truncate(MAX_INPUT_BYTES + 1)
    pipe = fifo(tmp_path)
    cases = [("/dev/zero", "a character device"), ("/dev/full", "a character device")]
    cases += [(str(pipe), "a FIFO"), (str(huge), "too large")]
    for path, kind in cases:
        done = run_cli_limited("detect", "--source", "synthetic", "--max-frames", "1", "--calib", path)
        assert_one_line_refusal(done.returncode, done.stderr, f"calibration file {path}", kind)


def test_an_npy_pair_that_is_a_device_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "calib"
    folder.mkdir()
    np.save(folder / NPY_MATRIX_FILE, K)
    os.symlink("/dev/zero", folder / NPY_DIST_FILE)
    done = run_limited(
        ["-c", "import sys; from posedetector.io.calibration_files import load_calibration as l; "
         "l(sys.argv[1], (640, 480))", str(folder)]
    )  # fmt: skip
    assert done.returncode == 1 and "CalibrationFileError" in done.stderr, done.stderr
    assert f"{folder / NPY_DIST_FILE}: it is a character device" in done.stderr


def test_a_capture_json_that_is_a_fifo_is_passed_over_unread(tmp_path: Path) -> None:
    images = tmp_path / "views"
    images.mkdir()
    fifo(images, "capture.json")
    done = run_cli_limited("calibrate", "--images", str(images), *BOARD, "--out", str(tmp_path / "c.yaml"))
    assert_one_line_refusal(done.returncode, done.stderr, f"no images in {images}")


def test_detect_refuses_an_object_file_that_is_a_device(tmp_path: Path) -> None:
    pipe = fifo(tmp_path)
    for path, kind in [("/dev/zero", "a character device"), (str(pipe), "a FIFO")]:
        done = run_cli_limited("detect", "--source", "synthetic", "--max-frames", "1", "--object", path)
        assert_one_line_refusal(done.returncode, done.stderr, f"--object {path}", kind)


def test_a_settings_file_that_is_a_device_gives_defaults_unread_and_is_never_moved(tmp_path: Path) -> None:
    pipe = fifo(tmp_path)
    script = (
        "import sys\nfrom posedetector.io.settings_file import load_settings\n"
        "loaded = load_settings(sys.argv[1])\nprint(loaded.writable, loaded.problem)\n"
    )
    for path in [str(pipe), *map(str, private_devices(tmp_path))]:
        done = run_limited(["-c", script, path])
        assert done.returncode == 0, done.stderr
        assert (
            done.stdout.startswith("False cannot read the settings file")
            and "not a regular file" in done.stdout
        )
    assert stat.S_ISFIFO(os.stat(pipe).st_mode)
    assert all(is_char_device(p) for p in private_devices_made(tmp_path))
    assert {p.name for p in tmp_path.iterdir()} <= {"pipe", "dev-null", "dev-zero", "dev-full"}  # none moved


def test_the_checks_say_what_the_path_is(tmp_path: Path) -> None:
    pipe = fifo(tmp_path)
    with pytest.raises(
        InputError, match=r"^cannot write --x .*pipe: it is a FIFO \(named pipe\), not a regular"
    ):
        check_output_file(pipe, "--x")
    with pytest.raises(InputError, match=r"^cannot write --x .*nope/a\.txt: No such file or directory$"):
        check_output_file(tmp_path / "nope" / "a.txt", "--x")
    check_output_file(tmp_path / "nope" / "a.txt", "--x", make_parents=True)  # to be created
    check_output_file("-", "--x")
    check_output_file(tmp_path / "new.txt", "--x")
    (tmp_path / "old.txt").write_text("12345")
    assert check_input_file(tmp_path / "old.txt", "--y", max_bytes=5) == 5
    with pytest.raises(InputError, match=r"^cannot read --y .*old\.txt: 5 bytes is too large"):
        check_input_file(tmp_path / "old.txt", "--y", max_bytes=4)
    with pytest.raises(CalibrationFileError, match=r"^cannot read --y .*: no such file$"):
        check_input_file(tmp_path / "missing", "--y", error=CalibrationFileError)


# --------------------------------------------------------------------------------- item 4: sizes


def test_generate_refuses_a_huge_png_and_a_huge_id_range_at_once(tmp_path: Path) -> None:
    out = tmp_path / "tags"
    done = run_cli_limited(
        "generate", "--dict", "DICT_4X4_50", "--id", "1", "--size-px", "100000", "--out", str(out)
    )
    assert_one_line_refusal(
        done.returncode, done.stderr, "--size-px 100000 is too large", f"{MAX_SIZE_PX} px"
    )
    for spec in ("0-99999999999", "3,0-99999999999"):
        done = run_cli_limited("generate", "--dict", "DICT_4X4_50", "--ids", spec, "--out", str(out))
        assert_one_line_refusal(
            done.returncode, done.stderr, "id 99999999999 is out of range for DICT_4X4_50"
        )
    assert not out.exists()


def test_the_size_and_id_bounds_hold_for_the_app_too(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=f"--size-px {MAX_SIZE_PX + 1} is too large"):
        generate_tags("DICT_4X4_50", [1], MAX_SIZE_PX + 1, out_dir=tmp_path / "t", formats={"svg"})
    with pytest.raises(InputError, match="id 60 is out of range for DICT_4X4_50: valid ids are 0..49"):
        parse_ids("40-60", "DICT_4X4_50")
    script = (
        "from posedetector.errors import InputError\n"
        "from posedetector.markers.dictionaries import parse_ids\n"
        "try:\n    parse_ids('0-10000000000000', 'DICT_4X4_50')\nexcept InputError as e:\n    print(e)\n"
    )
    done = run_limited(["-c", script])  # the TUI's tag form reads its ids with parse_ids
    assert done.stdout == "id 10000000000000 is out of range for DICT_4X4_50: valid ids are 0..49\n", (
        done.stderr
    )
    assert parse_ids("48-49,0", "DICT_4X4_50") == [0, 48, 49]
    assert not (tmp_path / "t").exists()


# ----------------------------------------------------------------------------- item 5: npy pair

_KILLED_WRITE = (
    "import os, signal, sys\nimport numpy as np\n"
    "from posedetector.geometry.camera_model import CameraModel\n"
    "from posedetector.io.calibration_files import save_npy_pair\n"
    "folder, after = sys.argv[1], int(sys.argv[2])\n"
    "real_replace, calls = os.replace, []\n"
    "def replace(src, dst):\n"
    "    real_replace(src, dst)\n"
    "    calls.append(dst)\n"
    "    if len(calls) == after:\n"
    "        os.kill(os.getpid(), signal.SIGKILL)\n"
    "os.replace = replace\n"
    "k = np.array([[800.0, 0, 320], [0, 801, 240], [0, 0, 1]]) * [[2.0], [2.0], [1.0]]\n"
    "save_npy_pair(CameraModel(k, np.array([-0.1, 0.01, 0.001, -0.002, 0.003]) * 2.0, (640, 480)), folder)\n"
    "print(len(calls))\n"
)


def _legacy_pair(folder: Path, m: CameraModel) -> None:
    """The pair as the original system writes it: np.save of the two arrays, nothing else."""
    folder.mkdir()
    np.save(folder / NPY_MATRIX_FILE, m.camera_matrix)
    np.save(folder / NPY_DIST_FILE, m.dist_coeffs.reshape(1, -1))


def _which(folder: Path) -> str:
    back = load_calibration(folder, SIZE)
    for name, m in (("old", model(1.0)), ("new", model(2.0))):
        if np.array_equal(back.camera_matrix, m.camera_matrix) and np.array_equal(
            back.dist_coeffs, m.dist_coeffs
        ):
            return name
    return f"mixed: K {back.camera_matrix.ravel().tolist()}, D {back.dist_coeffs.tolist()}"


@pytest.mark.parametrize("old_writer", ["posedetector", "original"])
def test_a_write_killed_at_any_step_leaves_the_old_pair_or_the_new_one(
    old_writer: str, tmp_path: Path
) -> None:
    whole = tmp_path / "whole"
    whole.mkdir()
    done = run_limited(["-c", _KILLED_WRITE, str(whole), "0"])  # never killed: how many renames in all
    assert done.returncode == 0, done.stderr
    renames = int(done.stdout)
    seen = []
    for after in range(1, renames + 1):
        folder = tmp_path / f"killed-after-{after}"
        if old_writer == "original":
            _legacy_pair(folder, model(1.0))
        else:
            save_npy_pair(model(1.0), folder)
        done = run_limited(["-c", _KILLED_WRITE, str(folder), str(after)])
        assert done.returncode == -signal.SIGKILL, done.stderr
        seen.append(_which(folder))
        visible = {p.name for p in folder.iterdir() if not p.name.startswith(".")}
        backups = {
            n for n in visible if re.fullmatch(r"(calibration_matrix|distortion_coefficients)\..+\.npy", n)
        }
        assert visible - backups <= {NPY_MATRIX_FILE, NPY_DIST_FILE, NPY_MANIFEST}, visible
        # The next write finishes or clears what was cut short, and leaves nothing hidden behind.
        save_npy_pair(model(3.0), folder)
        back = load_calibration(folder, SIZE)
        np.testing.assert_array_equal(back.camera_matrix, model(3.0).camera_matrix)
        np.testing.assert_array_equal(back.dist_coeffs, model(3.0).dist_coeffs)
        assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []
    assert set(seen) <= {"old", "new"}, seen
    assert seen[0] == "old" and seen[-1] == "new"


def test_one_file_of_the_pair_replaced_on_its_own_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "calib"
    save_npy_pair(model(1.0), folder)
    np.save(folder / NPY_DIST_FILE, (D * 2).reshape(1, -1))  # by hand, or by another program
    with pytest.raises(
        CalibrationFileError, match=r"calib: distortion_coefficients\.npy is not the one written"
    ):
        load_calibration(folder, SIZE)
    np.save(folder / NPY_MATRIX_FILE, K * [[2.0], [2.0], [1.0]])  # the whole pair rewritten: that one is read
    assert _which(folder) == "new"


def test_the_manifest_is_what_sha256sum_checks(tmp_path: Path) -> None:
    folder = tmp_path / "calib"
    save_npy_pair(model(1.0), folder)
    done = subprocess.run(["sha256sum", "-c", NPY_MANIFEST], cwd=folder, capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.count(": OK") == 2, done.stdout


def test_a_pair_the_original_system_writes_after_an_interrupted_write_is_the_one_read(tmp_path: Path) -> None:
    """Killed after its manifest committed the new pair (the staged files not yet renamed), then the
    original system saves a pair of its own: that newer pair is read, not our staged copy."""
    folder = tmp_path / "calib"
    save_npy_pair(model(1.0), folder)
    done = run_limited(["-c", _KILLED_WRITE, str(folder), "3"])  # 2 staged files, then the manifest
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert _which(folder) == "new" and any(p.name.endswith(".new") for p in folder.iterdir())
    time.sleep(0.01)  # a later modification time, as a later save has
    np.save(folder / NPY_MATRIX_FILE, model(4.0).camera_matrix)
    np.save(folder / NPY_DIST_FILE, model(4.0).dist_coeffs.reshape(1, -1))
    back = load_calibration(folder, SIZE)
    np.testing.assert_array_equal(back.camera_matrix, model(4.0).camera_matrix)
    (folder / f".{NPY_MANIFEST}.123.deadbeef.tmp").write_bytes(b"half")  # a kill inside the commit
    save_npy_pair(model(3.0), folder)  # finishes nothing stale, leaves nothing hidden
    np.testing.assert_array_equal(load_calibration(folder, SIZE).camera_matrix, model(3.0).camera_matrix)
    assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []
