"""The Calibrate screen's session without Textual: the synthetic camera waving the board of the form, capture,
solve, the verdict, save with a backup; and the steps that refuse (too few views, no folder, no views)."""

from __future__ import annotations

from pathlib import Path

import pytest

from posedetector.app.calibration_session import (
    CAPTURE,
    REPORT,
    SETUP,
    SOLVING,
    CalibrationSession,
    Solved,
    board_spec,
    solve,
)
from posedetector.calibration import MIN_VIEWS, PatternSpec
from posedetector.calibration.quality import GOOD, REDO, USABLE, heldout_level, rms_level, verdict
from posedetector.errors import PoseDetectorError
from posedetector.io.calibration_files import load_calibration, safe_name
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import BoardSettings
from posedetector.sim.scene import default_camera
from posedetector.sources import make_source
from posedetector.sources.synthetic_board import WavingBoardSource

SYNTHETIC = CameraSettings("synthetic", 640, 480, 30.0)
TRUTH = default_camera(640, 480)
BOARD = BoardSettings("chessboard", 10, 7, 25.0)


def capture(session: CalibrationSession, views: int, max_frames: int = 3000) -> None:
    """Wave the board in front of the synthetic camera until ``views`` views are kept."""
    source = session.build_source(SYNTHETIC, make_source)
    assert isinstance(source, WavingBoardSource)
    with source:
        processor = session.open_processor(source)
        folder = session.begin_capture("Synthetic camera", SYNTHETIC.source, source.info)
        assert folder is not None and folder.path.parent == session.views_dir
        for n, frame in enumerate(source.frames()):
            view = processor(frame)
            assert view.spec == session.spec and view.error is None
            if session.views_kept >= views or n >= max_frames:
                break
    assert session.views_kept >= views


def test_a_session_calibrates_the_synthetic_camera_and_saves_it_with_a_backup(tmp_path: Path) -> None:
    session = CalibrationSession(board_spec(BOARD), tmp_path / "calib", tmp_path / "calib" / "views")
    assert session.spec == PatternSpec("chessboard", 9, 6, 25.0)  # 10 x 7 squares: 9 x 6 inner corners
    assert session.mode == SETUP and session.allows("solve") is False
    capture(session, 12)
    assert session.mode == CAPTURE and session.allows("solve") is True and session.allows("save") is False
    assert session.truth is not None and session.truth.fx == TRUTH.fx  # the source's exact model
    folder = session.processor.folder.path
    assert len(sorted(folder.glob("view_*.png"))) == session.views_kept

    job = session.capture_job()
    assert job is not None and session.mode == SOLVING and job.truth is session.truth
    assert (job.folder, job.name) == (folder, "synthetic")
    stages: list[str] = []
    solved = solve(job, lambda stage, done, total: stages.append(stage))
    assert solved is not None and solved.error == ""
    assert {"detect", "solve", "validate"} <= set(stages)
    assert not session.finished(Solved(job.run - 1, None, "an abandoned run"))
    assert session.mode == SOLVING
    assert session.finished(solved) and session.mode == REPORT

    result = session.result
    assert result is not None and len(result.used) >= 10
    cam = result.camera
    assert cam.image_size == (640, 480)
    assert abs(cam.fx - TRUTH.fx) / TRUTH.fx < 0.002 and abs(cam.fy - TRUTH.fy) / TRUTH.fy < 0.002
    centre, true_centre = cam.camera_matrix[:2, 2], TRUTH.camera_matrix[:2, 2]
    assert abs(centre - true_centre).max() < 1.0  # px
    assert result.verdict.level in (GOOD, USABLE) and rms_level(result.rms_px) == GOOD

    assert session.allows("save") is True
    saved = session.save()
    assert saved is not None and saved.backup is None
    assert saved.path == tmp_path / "calib" / "synthetic.yaml"
    assert session.saved_path == saved.path.resolve() and session.allows("save") is False
    back = load_calibration(saved.path)
    assert back.image_size == (640, 480) and abs(back.fx - cam.fx) < 1e-6 and abs(back.fy - cam.fy) < 1e-6
    saved.path.write_text(saved.path.read_text() + "# edited\n")
    again = session.save()  # the older file is kept as a dated backup, never overwritten
    assert again is not None and again.backup is not None and "# edited" in again.backup.read_text()
    assert "# edited" not in again.path.read_text()

    # The views captured solve again from their folder; its capture.json gives the board and the name.
    session.capture_again()
    assert session.mode == SETUP and session.result is None
    from_folder = session.folder_job(folder, lambda: None, "unused")
    assert from_folder.spec == session.spec and from_folder.name == "synthetic" and from_folder.truth is None
    assert solve(from_folder, cancelled=lambda: True) is None  # abandoned: no outcome at all


def test_a_session_refuses_too_few_views_a_missing_folder_and_a_folder_without_views(tmp_path: Path) -> None:
    session = CalibrationSession(board_spec(BOARD), tmp_path / "calib", tmp_path / "views")
    assert session.capture_job() is None  # not capturing
    capture(session, 1)
    assert session.views_kept < MIN_VIEWS and session.allows("solve") is None  # shown, not available
    with pytest.raises(PoseDetectorError, match=f"at least {MIN_VIEWS} are needed"):
        session.capture_job()
    folder = session.processor.folder.path
    assert folder.parent == tmp_path / "views"
    assert session.back_to_board() == (1, folder) and session.mode == SETUP  # the view stays there
    assert len(list(folder.glob("view_*.png"))) == 1

    with pytest.raises(PoseDetectorError, match="does not exist"):
        session.folder_job(tmp_path / "nowhere", lambda: session.spec, "cam")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(PoseDetectorError, match="Fix the board first"):
        session.folder_job(empty, lambda: None, "cam")  # no capture.json and the form is wrong
    job = session.folder_job(empty, lambda: session.spec, "My Cam #2")
    assert job.name == safe_name("My Cam #2") == "My_Cam_2"
    solved = solve(job)
    assert solved is not None and solved.result is None and solved.error
    assert session.finished(solved) and session.result is None and session.allows("save") is False


def test_the_verdict_levels_of_rms_and_held_out_error_are_the_verdicts_own() -> None:
    # OpenCV's rule: RMS under 0.5 px is good; the core also calls 1 px or more a redo.
    assert [rms_level(r) for r in (0.2, 0.49, 0.5, 0.99, 1.0, 3.0)] == [
        GOOD,
        GOOD,
        USABLE,
        USABLE,
        REDO,
        REDO,
    ]
    # Held out: overfitted past 1.5x the fit's RMS (at least 0.1 px over it), a redo from 1 px.
    assert heldout_level(0.44, 0.3) == GOOD and heldout_level(0.46, 0.3) == USABLE
    assert heldout_level(0.14, 0.05) == GOOD and heldout_level(0.16, 0.05) == USABLE
    assert heldout_level(1.0, 0.9) == REDO
    ci = {"fx": 0.1, "fy": 0.1, "cx": 0.1, "cy": 0.1}
    for rms, level in ((0.3, GOOD), (0.7, USABLE), (1.2, REDO)):  # all else good: the RMS decides
        judged = verdict(20, rms, ci, None, None, [5, 5, 5, 5])
        assert judged.level == level, (rms, judged)
