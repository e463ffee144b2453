"""What users install: the sdist and the wheel carry every runtime file, and the installed app starts.

The sdist is built from a copy of the files a clone of this checkout holds, the wheel from the
sdist (as ``pip install`` from PyPI would), and the wheel is installed into a fresh virtualenv
that sees only the test environment's dependencies, not this source tree. The installed
``posedetector demo`` then runs in a pseudo-terminal of 80x24 until its Home screen is drawn,
and quits on ``q``.
"""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import sysconfig
import tarfile
import termios
import time
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "src" / "posedetector"
ANSI = re.compile(rb"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b[()][0-9A-Za-z]|\x1b[=>78]|\x1b\][^\x07]*\x07")


def runtime_files() -> list[str]:
    """Every file of the package that is not Python source, relative to src/ (what the app may read)."""
    return sorted(
        str(p.relative_to(REPO / "src"))
        for p in PACKAGE.rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    )


def _build(tmp: Path, hook: str, source: Path) -> Path:
    code = f"import sys; from setuptools import build_meta as b; print(b.{hook}(sys.argv[1]))"
    out = tmp / hook
    out.mkdir()
    p = subprocess.run(
        [sys.executable, "-c", code, str(out)], cwd=source, capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return out / p.stdout.strip().splitlines()[-1]


BUILD_LEFTOVERS = {".git", "__pycache__", ".venv", "build", "dist", ".pytest_cache", ".ruff_cache"}


def clone_files() -> list[str]:
    """The files a clone holds, relative to the repository: no build leftovers (such as an egg-info
    whose file list would hide a missing package-data entry).

    In a git checkout, git's list (tracked and new files, nothing ignored); in a copy without git
    (an unpacked archive), every file outside the usual build and cache folders.
    """
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO, capture_output=True
    )
    if listed.returncode == 0 and (REPO / ".git").exists():
        names = [n for n in listed.stdout.decode().split("\0") if n and (REPO / n).is_file()]
    else:
        names = [
            str(p.relative_to(REPO))
            for p in REPO.rglob("*")
            if p.is_file()
            and not any(
                part in BUILD_LEFTOVERS or part.endswith(".egg-info") for part in p.relative_to(REPO).parts
            )
        ]
    assert "pyproject.toml" in names and "src/posedetector/__init__.py" in names
    return names


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(sdist, wheel): the sdist from the checkout, the wheel from the unpacked sdist."""
    tmp = tmp_path_factory.mktemp("dist")
    clone = tmp / "clone"
    for name in clone_files():
        (clone / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, clone / name)
    sdist = _build(tmp, "build_sdist", clone)
    with tarfile.open(sdist) as tar:
        tar.extractall(tmp / "unpacked", filter="data")
    (root,) = (tmp / "unpacked").iterdir()
    wheel = _build(tmp, "build_wheel", root)
    return sdist, wheel


def test_the_sdist_and_the_wheel_carry_every_runtime_file(built: tuple[Path, Path]) -> None:
    sdist, wheel = built
    files = runtime_files()
    assert "posedetector/tui/app.tcss" in files
    with tarfile.open(sdist) as tar:
        in_sdist = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    assert [f for f in files if f"src/{f}" not in in_sdist] == []
    in_wheel = set(zipfile.ZipFile(wheel).namelist())
    assert [f for f in files if f not in in_wheel] == []


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without the test run's PYTHONPATH (which may point at this checkout)."""
    return {**{k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}, **extra}


def _fresh_venv(tmp: Path, wheel: Path) -> Path:
    """A virtualenv with only the wheel installed; its dependencies come from the test environment."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=_clean_env(),
    )
    assert p.returncode == 0, p.stderr[-2000:]
    # numpy, OpenCV, Textual, pyserial from the test environment, after the venv's own site-packages;
    # the test environment's own posedetector (an editable install) is not seen: its .pth is not read.
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (Path(purelib) / "_test_deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    return venv


def _run_in_pty(
    argv: list[str], env: dict[str, str], until: bytes, then: bytes, timeout_s: float
) -> tuple[int, bytes]:
    """Run ``argv`` on an 80x24 pseudo-terminal, type ``then`` once ``until`` is on screen.

    Returns the exit code (-999 if it had to be killed after ``timeout_s``) and the text it drew.
    """
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True)
    os.close(slave)
    seen, sent, deadline = b"", False, time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
                seen += chunk
            if not sent and until in ANSI.sub(b"", seen):
                time.sleep(0.5)  # let the first frame settle before the key arrives
                os.write(master, then)
                sent = True
            if proc.poll() is not None:
                break
        code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        code = -999
    finally:
        os.close(master)
    return code, ANSI.sub(b"", seen)


def test_the_installed_app_opens_its_home_screen_and_quits_on_q(
    built: tuple[Path, Path], tmp_path: Path
) -> None:
    _, wheel = built
    venv = _fresh_venv(tmp_path, wheel)
    env = {  # nothing of the test environment's: no PYTHONPATH, no settings of the user's
        "PATH": f"{venv / 'bin'}:/usr/bin:/bin",
        "HOME": str(tmp_path),
        "TERM": "xterm-256color",
        "POSEDETECTOR_SETTINGS": str(tmp_path / "settings.json"),
        "LANG": "C.UTF-8",
    }
    where = subprocess.run(
        [venv / "bin" / "python", "-c", "import posedetector; print(posedetector.__file__)"],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
        env=env,
    ).stdout.strip()
    assert where.startswith(str(venv)), where  # the installed copy, not this checkout
    code, text = _run_in_pty(
        [str(venv / "bin" / "posedetector"), "demo"], env, until=b"Detect pose", then=b"q", timeout_s=60
    )
    assert b"Detect pose" in text and b"Home" in text, text[-3000:]
    assert b"Traceback" not in text and b"Error" not in text, text[-3000:]
    assert code == 0, (code, text[-3000:])
