"""``--source`` strings: one parse (SourceSpec), and errors that say what to do next (hints)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector.app.status import for_the_app
from posedetector.errors import InputError, PoseDetectorError, SourceError, SourceWarning
from posedetector.io.settings import CameraSettings
from posedetector.sources import SourceSpec, make_source
from posedetector.sources import camera as camera_mod
from posedetector.sources.camera import CameraSource
from posedetector.sources.images import ImageFolderSource
from posedetector.sources.picamera import PiCameraSource
from posedetector.sources.spec import is_synthetic
from posedetector.sources.synthetic import SyntheticSource
from posedetector.sources.synthetic_board import SyntheticBoardSource
from posedetector.sources.video import VideoFileSource


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "imgs").mkdir()
    return tmp_path / "imgs"


@pytest.fixture
def video(tmp_path: Path) -> Path:
    (tmp_path / "clip.avi").write_bytes(b"not looked at by parse")
    return tmp_path / "clip.avi"


def test_every_form_parses_to_its_kind_and_parameters_and_prints_back(folder: Path, video: Path) -> None:
    forms = {
        "synthetic": SourceSpec("synthetic"),
        "synthetic:7": SourceSpec("synthetic", seed=7),
        "synthetic:0": SourceSpec("synthetic", seed=0),
        "synthetic-board": SourceSpec("synthetic-board"),
        "synthetic-board:3": SourceSpec("synthetic-board", seed=3),
        "picamera2": SourceSpec("picamera2"),
        "picamera2:1": SourceSpec("picamera2", index=1),
        "0": SourceSpec("camera", index=0),
        "12": SourceSpec("camera", index=12),
        "/dev/video2": SourceSpec("device", path="/dev/video2"),
        str(folder): SourceSpec("images", path=str(folder)),
        str(video): SourceSpec("video", path=str(video)),
    }
    for text, expected in forms.items():
        spec = SourceSpec.parse(text)
        assert spec == expected, text
        assert str(spec) == text and SourceSpec.parse(str(spec)) == spec
        assert SourceSpec.parse(f"  {text}\n") == spec  # blanks around are ignored
    assert [
        SourceSpec.parse(t).number for t in ("synthetic", "synthetic:7", "picamera2", "picamera2:1", "12")
    ] == [
        0,
        7,
        0,
        1,
        12,
    ]
    assert SourceSpec.parse(str(folder)).file == folder and SourceSpec.parse("0").file is None


def test_home_folder_paths_are_kept_as_written_and_expanded_to_open(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "shots").mkdir()
    spec = SourceSpec.parse("~/shots")
    assert spec.kind == "images" and str(spec) == "~/shots" and spec.file == tmp_path / "shots"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("synthetic:abc", "'synthetic:SEED'"),
        ("synthetic:", "'synthetic:SEED'"),
        ("synthetic:-1", "'synthetic:SEED'"),
        ("synthetic:²", "'synthetic:SEED'"),
        ("synthetic-board:x", "synthetic-board:SEED"),
        ("picamera2:x", "picamera2:N"),
        ("picamera2:", "picamera2:N"),
        ("", "empty --source"),
        ("   ", "empty --source"),
    ],
)
def test_malformed_strings_are_one_line_input_errors(text: str, expected: str) -> None:
    with pytest.raises(InputError) as e:
        SourceSpec.parse(text)
    assert expected in str(e.value) and "\n" not in str(e.value)


def test_a_path_that_is_not_there_is_a_source_error_saying_what_to_use(tmp_path: Path) -> None:
    with pytest.raises(SourceError) as e:
        SourceSpec.parse(str(tmp_path / "nowhere"))
    assert str(e.value) == (
        f"source {str(tmp_path / 'nowhere')!r} not found: use 'synthetic', a camera index (0), /dev/videoN, "
        "'picamera2', a video file or a folder of images (list cameras with 'posedetector cameras')"
    )
    assert for_the_app(e.value).endswith("a folder of images (the Camera screen lists them)")


def test_synthetic_board_is_not_taken_for_the_synthetic_camera() -> None:
    """The prefix ``synthetic`` also starts ``synthetic-board``: only the name before ``:`` counts."""
    assert SourceSpec.parse("synthetic-board").kind == "synthetic-board"
    assert SourceSpec.parse("synthetic-board:5") == SourceSpec("synthetic-board", seed=5)
    assert not is_synthetic("synthetic-board") and not is_synthetic("synthetic-board:5")
    assert is_synthetic("synthetic") and is_synthetic(" synthetic:4 ")
    assert not is_synthetic("/no/such/file") and not is_synthetic("~nosuchuser/clip.mp4")
    assert is_synthetic("synthetic:abc")  # the synthetic camera's, so its own message refuses the seed
    with pytest.raises(InputError, match="bad source 'synthetic:abc'"):
        SourceSpec.parse("synthetic:abc")


def test_an_unknown_users_home_is_a_source_not_found() -> None:
    with pytest.raises(SourceError, match="not found"):
        SourceSpec.parse("~nosuchuser/clip.mp4")
    assert SourceSpec("video", path="~nosuchuser/clip.mp4").kind == "video"
    board = make_source(CameraSettings("synthetic-board:5", 320, 240))
    marker = make_source(CameraSettings("synthetic:5", 320, 240))
    assert isinstance(board, SyntheticBoardSource) and type(marker) is SyntheticSource
    assert "waving chessboard" in board.info.description and "(seed 5)" in board.info.description
    assert marker.info.description == "synthetic camera (seed 5)"
    with pytest.raises(SourceError, match="not found"):
        SourceSpec.parse("synthetic-boardx")


def test_make_source_dispatches_on_the_kind(folder: Path, video: Path) -> None:
    assert isinstance(make_source(CameraSettings(str(folder))), ImageFolderSource)
    assert isinstance(make_source(CameraSettings(str(video))), VideoFileSource)
    assert isinstance(make_source(CameraSettings("picamera2:1")), PiCameraSource)
    cam = make_source(CameraSettings("3"))
    assert isinstance(cam, CameraSource) and cam.device in ("/dev/video3", "3")
    with pytest.raises(InputError, match="not a camera"):
        CameraSource(CameraSettings("synthetic"))
    with pytest.raises(InputError, match="not a Pi camera"):
        PiCameraSource(CameraSettings("0"))
    assert PiCameraSource(CameraSettings("picamera2")).number == 0
    assert PiCameraSource(CameraSettings(" picamera2:2 ")).number == 2


def test_spec_fields_are_checked() -> None:
    with pytest.raises(InputError):
        SourceSpec("camera")  # no index
    with pytest.raises(InputError):
        SourceSpec("synthetic", path="/x")
    with pytest.raises(InputError):
        SourceSpec("video")  # no path
    with pytest.raises(InputError):
        SourceSpec("webcam")  # type: ignore[arg-type]


# --- hints: what to do next, for the command line and for the app --------------------------------------


def test_camera_errors_say_the_cli_advice_and_the_apps_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """The texts the command line printed before hints existed, and what the app said instead."""
    missing = CameraSource(CameraSettings("/dev/video-posedetector-missing"))
    with pytest.raises(SourceError) as e:
        missing.open()
    assert str(e.value) == (
        "camera /dev/video-posedetector-missing not found: "
        "list cameras with 'posedetector cameras' (or try --source synthetic)"
    )
    assert for_the_app(e.value) == "camera /dev/video-posedetector-missing not found"

    class Closed:
        def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
            return False

        def release(self) -> None:
            pass

    monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
    monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: Closed())
    group = "add yourself to the 'video' group (sudo usermod -aG video $USER, then log out and back in)"
    with pytest.raises(SourceError) as e:
        CameraSource(CameraSettings("/dev/video7")).open()
    assert str(e.value) == (
        "could not open camera /dev/video7: is it used by another program? "
        f"If not, check permissions ({group}) or list cameras with 'posedetector cameras' "
        "(or try --source synthetic)"
    )
    assert for_the_app(e.value) == (
        f"could not open camera /dev/video7: is it used by another program? If not, check permissions "
        f"({group}) or choose another camera"
    )


def test_a_mode_warning_points_to_the_camera_list_in_either_wording(monkeypatch: pytest.MonkeyPatch) -> None:
    class Vga:
        """A camera that only gives 640x480 at 30 fps."""

        def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
            return True

        def set(self, prop: int, value: float) -> bool:
            return True

        def get(self, prop: int) -> float:
            return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

        def read(self) -> tuple[bool, np.ndarray]:
            return True, np.zeros((480, 640, 3), np.uint8)

        def release(self) -> None:
            pass

    monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
    monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: Vga())
    with pytest.warns(SourceWarning) as w:
        CameraSource(CameraSettings("/dev/video7", fps=60, fourcc=None)).open()
    said = w[0].message
    mode = "camera /dev/video7 does not support the requested mode: fps 60 -> 30"
    assert str(said) == f"{mode} (see the modes with 'posedetector cameras')"
    assert for_the_app(said) == f"{mode} (its modes are in the Camera screen's list)"


def test_errors_without_a_hint_are_said_as_they_are() -> None:
    plain = PoseDetectorError("the previous source is still closing; try again")
    assert plain.hint is None and str(plain) == plain.message == for_the_app(plain)
    assert for_the_app("some text: --source synthetic") == "some text: --source synthetic"  # no rewriting
