"""The settings file: validated, atomic, and a bad file is kept aside, never overwritten."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from calibration_helpers import pinhole_calibration
from posedetector.errors import InputError
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.io.settings_file import (
    BoardSettings,
    GenerateSettings,
    PanTiltSettings,
    Settings,
    SettingsError,
    SettingsStore,
    load_settings,
    resolve_settings_path,
    save_settings,
    settings_from_json,
    settings_to_json,
)


def full_settings() -> Settings:
    return Settings(
        camera=CameraSettings("/dev/video2", 1920, 1080, 30.0, "YUYV"),
        camera_name="HD Pro Webcam C920",
        tags=TagSettings("DICT_APRILTAG_36h11", 60.0, {3: 100.0}),
        generate=GenerateSettings("0-9,12", 300, ("png", "pdf"), "letter", "out/tags"),
        board=BoardSettings("chessboard", 10, 7, 24.5),
        pantilt=PanTiltSettings("/dev/ttyACM0", "maestro", 115200, (10.0, -5.0, 250.0)),
        calibrations={"/dev/video2": "/home/pi/c920.yaml"},
        recordings_dir="rec",
    )


def test_round_trip_keeps_every_value(tmp_path: Path) -> None:
    s = full_settings()
    path = save_settings(s, tmp_path / "sub" / "settings.json")
    loaded = load_settings(path)
    assert loaded.problem is None and loaded.existed
    assert loaded.settings == s
    assert loaded.settings.tags.marker_sizes_mm == {3: 100.0}  # int keys come back as ints
    assert json.loads(path.read_text())["version"] == 1


def test_missing_file_gives_defaults_silently(tmp_path: Path) -> None:
    loaded = load_settings(tmp_path / "nope.json")
    assert loaded.settings == Settings() and loaded.problem is None and not loaded.existed
    assert loaded.settings.camera.source == "synthetic"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("{not json", "not valid JSON"),
        ('{"camera": {"fps": -3}}', "camera: --fps -3 is out of range"),
        ('{"camera": {"fps": "thirty"}}', "camera.fps: expected a number"),
        ('{"tags": {"dictionary": "DICT_9X9"}}', "unknown dictionary"),
        ('{"colour": "blue"}', "unknown setting colour"),
        ('{"pantilt": {"target_offset_mm": [1, 2]}}', "pantilt.target_offset_mm: expected 3 values"),
        ('{"version": 99}', "version 99 is not supported"),
        ("[1, 2]", "expected a JSON object"),
    ],
)
def test_bad_file_gives_defaults_and_is_kept_aside(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / "settings.json"
    path.write_text(text)
    loaded = load_settings(path)
    assert loaded.settings == Settings()
    assert loaded.problem is not None and reason in loaded.problem
    assert loaded.kept_aside is not None and loaded.kept_aside.read_text() == text
    assert str(loaded.kept_aside) in loaded.problem
    assert not path.exists()
    # Saving afterwards writes a fresh file and leaves the kept one alone.
    store = SettingsStore(loaded)
    store.update(camera_name="x")
    assert load_settings(path).settings.camera_name == "x"
    assert loaded.kept_aside.read_text() == text


def test_two_bad_files_in_a_row_are_both_kept(tmp_path: Path) -> None:
    path = tmp_path / "settings.json"
    kept = []
    for text in ("{bad", "{worse"):
        path.write_text(text)
        kept.append(load_settings(path).kept_aside)
    assert kept[0] != kept[1] and kept[0].read_text() == "{bad" and kept[1].read_text() == "{worse"


def test_unreadable_file_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "settings.json"
    path.write_bytes(b"\xff\xfe not utf-8")
    loaded = load_settings(path)
    assert not loaded.writable and "cannot read" in (loaded.problem or "")
    with pytest.raises(SettingsError, match="not saved"):
        SettingsStore(loaded).update(camera_name="x")
    assert path.read_bytes() == b"\xff\xfe not utf-8"


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path: Path) -> None:
    path = tmp_path / "settings.json"
    save_settings(Settings(), path)
    save_settings(full_settings(), path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["settings.json"]


def test_save_into_an_unwritable_place_says_so(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SettingsError, match="cannot save the settings"):
        save_settings(Settings(), blocker / "settings.json")


def test_path_precedence_flag_env_xdg(tmp_path: Path) -> None:
    env = {"POSEDETECTOR_SETTINGS": str(tmp_path / "env.json"), "XDG_CONFIG_HOME": str(tmp_path / "xdg")}
    assert resolve_settings_path(tmp_path / "flag.json", env) == tmp_path / "flag.json"
    assert resolve_settings_path(None, env) == tmp_path / "env.json"
    del env["POSEDETECTOR_SETTINGS"]
    assert resolve_settings_path(None, env) == tmp_path / "xdg" / "posedetector" / "settings.json"
    assert resolve_settings_path(None, {"HOME": "/h"}).name == "settings.json"
    assert resolve_settings_path(None, {"XDG_CONFIG_HOME": "relative"}).parts[-3:] == (
        ".config",
        "posedetector",
        "settings.json",
    )


def test_board_and_pantilt_validation() -> None:
    with pytest.raises(InputError, match="below square_mm"):
        BoardSettings("charuco", 7, 5, 30.0, 35.0)
    with pytest.raises(InputError, match="needs 250 markers"):
        BoardSettings("charuco", 25, 20, 30.0, 20.0, "DICT_4X4_50")
    with pytest.raises(InputError, match="baud"):
        PanTiltSettings(baud=12)
    assert BoardSettings("chessboard", 9, 6, 25.0, 99.0).marker_mm == 99.0  # unused by chessboards


def test_with_calibration_stores_an_absolute_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    s = Settings().with_calibration("/dev/video0", "calib.yaml")
    assert s.calibration_for("/dev/video0") == str(tmp_path / "calib.yaml")
    assert Settings().calibration_for("/dev/video0") is None


def test_json_has_no_per_command_fields() -> None:
    data = settings_to_json(dataclasses.replace(Settings(), camera=CameraSettings(realtime=True)))
    assert "realtime" not in data["camera"]
    assert settings_from_json(data) == dataclasses.replace(Settings(), camera=CameraSettings())


def test_files_are_readable_by_others(tmp_path: Path) -> None:
    path = save_settings(Settings(), tmp_path / "s.json")
    assert os.stat(path).st_mode & 0o044


def test_calibration_status_reads_date_rms_and_verdict(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    from posedetector.app.status import calibration_status, for_the_app, menu_hints
    from posedetector.errors import SourceError
    from posedetector.sources.camera import LIST_HINT

    calib = tmp_path / "c920.yaml"
    fs = cv2.FileStorage(str(calib), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros(5))
    fs.write("calibration_time", "2026-12-12 07:15:30")
    fs.write("avg_reprojection_error", 0.314)
    fs.write("verdict", "good")
    fs.release()
    s = Settings(camera=CameraSettings("/dev/video0", 1280, 720)).with_calibration("/dev/video0", calib)
    status = calibration_status(s)
    assert status.ready and status.summary() == "c920.yaml · 2026-12-12 07:15:30 · RMS 0.31 px · good"
    assert menu_hints(s, status)["detect"].startswith("Ready: DICT_6X6_250, 50 mm")
    broken = Settings(camera=CameraSettings("/dev/video0")).with_calibration("/dev/video0", tmp_path / "gone")
    status = calibration_status(broken)
    assert not status.ready and "unusable" in status.summary() and "no such file" in status.summary()
    assert menu_hints(broken, status)["calibrate"].startswith("Recalibrate")
    # A core error says what to do next for the command line; the app says its own (here: nothing more).
    missing = SourceError("camera 0 not found", hint=LIST_HINT)
    assert str(missing) == (
        "camera 0 not found: list cameras with 'posedetector cameras' (or try --source synthetic)"
    )
    assert for_the_app(missing) == ("camera 0 not found")


def test_the_menu_warns_exactly_where_its_hint_says_something_is_needed_first(tmp_path: Path) -> None:
    from posedetector.app.status import CalibrationStatus, menu_hints, needs_calibration

    states = [
        CalibrationStatus("synthetic", builtin=True),
        CalibrationStatus("/dev/video0"),
        CalibrationStatus("/dev/video0", str(tmp_path / "gone.yaml"), problem="unusable: no such file"),
        calibration_status_of_a_real_file(tmp_path),
    ]
    for cal in states:
        hints = menu_hints(Settings(), cal)
        said = {n for n, h in hints.items() if h.startswith(("Calibrate first", "Needed", "Recalibrate"))}
        assert needs_calibration(cal) == said, cal
    assert needs_calibration(states[1]) == {"calibrate", "detect", "follow"} and not needs_calibration(
        states[0]
    )


def calibration_status_of_a_real_file(tmp_path: Path):  # noqa: ANN201

    from posedetector.app.status import calibration_status

    calib = pinhole_calibration(tmp_path / "cam.yaml", 640, 480)
    settings = Settings(camera=CameraSettings("/dev/video0", 640, 480)).with_calibration("/dev/video0", calib)
    status = calibration_status(settings)
    assert status.ready
    return status
