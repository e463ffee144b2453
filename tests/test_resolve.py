"""app/resolve: the camera model and markers of a live source, for the CLI and the app alike."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration_helpers import pinhole_calibration
from posedetector.app import resolve
from posedetector.app.status import for_the_app
from posedetector.errors import CalibrationFileError, InputError
from posedetector.io.settings import CameraSettings, TagSettings
from posedetector.io.settings_file import Settings
from posedetector.sources import make_source
from posedetector.sources.base import SceneHints


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "imgs").mkdir()
    cv2.imwrite(str(tmp_path / "imgs" / "a.png"), np.full((240, 320, 3), 90, np.uint8))
    return tmp_path / "imgs"


def test_the_command_line_takes_calib_else_the_exact_model_else_says_what_to_do(
    tmp_path: Path, folder: Path
) -> None:
    with make_source(CameraSettings(str(folder))) as images:
        with pytest.raises(CalibrationFileError) as e:
            resolve.camera_model(None, images)
        where = images.info.description
        assert str(e.value) == (
            f"no calibration for {where}: give --calib FILE (make one with 'posedetector calibrate'), "
            "or try --source synthetic"
        )
        assert for_the_app(e.value) == (
            f"no calibration for {where}: give --calib FILE (make one in the Calibrate screen), "
            "or try the synthetic camera"
        )
        model = resolve.camera_model(str(pinhole_calibration(tmp_path / "c.yaml", 320, 240)), images)
        assert model.image_size == (320, 240) and model.camera_matrix[0, 0] == 600.0
    with make_source(CameraSettings("synthetic", 320, 240)) as synthetic:
        assert resolve.camera_model(None, synthetic) is synthetic.hints.camera_model


def test_the_app_takes_the_synthetic_cameras_exact_model_and_scene_markers() -> None:
    settings = Settings(tags=TagSettings("DICT_4X4_50", 30.0))
    camera = CameraSettings("synthetic", 320, 240)
    with make_source(camera) as source:
        model, tags, detail = resolve.camera_and_tags(settings, camera, source, source.info)
        hints = source.hints
    assert model is hints.camera_model and model.image_size == (320, 240)
    assert (tags.dictionary, tags.marker_mm, tags.marker_sizes_mm) == (
        hints.dictionary,
        hints.marker_mm,
        hints.marker_sizes_mm,
    )
    assert detail == "calibration: exact (synthetic) · markers: the scene's"


def test_the_app_takes_the_saved_calibration_and_the_settings_markers(tmp_path: Path, folder: Path) -> None:
    camera = CameraSettings(str(folder))
    tags = TagSettings("DICT_4X4_50", 30.0, {3: 12.5})
    settings = Settings(camera=camera, tags=tags)
    with make_source(camera) as source:
        with pytest.raises(CalibrationFileError, match=f"no calibration for {folder}"):
            resolve.camera_and_tags(settings, camera, source, source.info)
        # Calibrated at twice the size: the model is scaled to the frames.
        saved = settings.with_calibration(camera.source, pinhole_calibration(tmp_path / "c.yaml", 640, 480))
        with pytest.warns(UserWarning, match="intrinsics scaled"):
            model, got, detail = resolve.camera_and_tags(saved, camera, source, source.info)
    assert model.image_size == (320, 240) and model.camera_matrix[0, 0] == pytest.approx(300.0)
    assert got == tags
    assert detail == "calibration: c.yaml · markers: DICT_4X4_50, 30 mm, id 3: 12.5 mm"


def test_given_marker_values_win_and_the_scenes_sizes_apply_only_to_its_own_markers() -> None:
    scene = SceneHints(dictionary="DICT_5X5_100", marker_mm=40.0, marker_sizes_mm={1: 20.0, 2: 60.0})
    assert resolve.marker_settings(scene) == TagSettings("DICT_5X5_100", 40.0, {1: 20.0, 2: 60.0})
    assert resolve.marker_settings(scene, marker_sizes_mm={2: 70.0}) == TagSettings(
        "DICT_5X5_100", 40.0, {1: 20.0, 2: 70.0}
    )
    assert resolve.marker_settings(scene, marker_mm=25.0) == TagSettings("DICT_5X5_100", 25.0, {})
    assert resolve.marker_settings(scene, "DICT_4X4_50") == TagSettings("DICT_4X4_50", 40.0, {})
    assert resolve.marker_settings(SceneHints()) == TagSettings("DICT_6X6_250", 50.0, {})


def test_marker_sides_have_one_range_for_every_command() -> None:
    """0.1..100000 mm, both ends allowed: the range detect, follow and the app all check."""

    assert TagSettings(marker_mm=100_000).marker_mm == 100_000 and TagSettings(marker_mm=0.1).marker_mm == 0.1
    for bad in (1e-9, 100_001.0, float("nan"), float("inf"), -5.0):
        with pytest.raises(
            InputError, match=r"marker side \(--marker-mm\) must be positive, in 0.1..100000 mm"
        ):
            TagSettings(marker_mm=bad)
    with pytest.raises(InputError, match=r"marker side of id 7 \(--marker-size\) must be positive"):
        TagSettings(marker_sizes_mm={7: float("nan")})
