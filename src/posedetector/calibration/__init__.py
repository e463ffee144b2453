"""Camera calibration an operator can trust (no Textual, no argparse: the CLI and the TUI share it).

- :mod:`.patterns`: the board (:class:`PatternSpec`), finding it (:class:`PatternDetector`) and how
  sharp it looks (:func:`edge_sharpness_px`).
- :mod:`.coverage`: ROS-style X / Y / Size / Skew bars and a coverage grid of the image.
- :mod:`.capture`: :class:`CaptureSession` keeps the views worth keeping from any frame source.
- :mod:`.views`: detection over a folder of images (:func:`detect_folder`), with reasons for what is left out.
- :mod:`.solve`: ``calibrateCameraExtended`` with outlier rejection and model options.
- :mod:`.quality`: held-out error, two-halves comparison, uncertainty, pose error and the verdict.
- :mod:`.report`: :func:`calibrate` runs it all and returns a :class:`CalibrationResult`.

Typical use::

    spec = PatternSpec("chessboard", 9, 6, 25.0)
    result = calibrate(detect_folder("views", spec), ModelOptions(), name="c920")
    print("\\n".join(result.report_lines()))
    save_calibration(result.camera, "calib_data/c920.yaml", report=result.file_keys())
"""

from posedetector.calibration.capture import (
    CaptureProgress,
    CaptureSession,
    Decision,
    ViewFolder,
    check_fresh_folder,
    read_capture_meta,
)
from posedetector.calibration.coverage import Bar, ViewParams, format_bars, format_grid, view_params
from posedetector.calibration.patterns import (
    CHARUCO,
    CHESSBOARD,
    Detection,
    PatternDetector,
    PatternSpec,
    edge_sharpness_px,
)
from posedetector.calibration.quality import (
    RULES,
    ModelDifference,
    PoseError,
    Verdict,
    compare_models,
    pose_error,
)
from posedetector.calibration.report import CalibrationResult, calibrate
from posedetector.calibration.solve import MODELS, ModelOptions, Solution, solve, solve_rejecting_outliers
from posedetector.calibration.views import (
    DEFAULT_MAX_BLUR_PX,
    MIN_VIEWS,
    CalibrationError,
    Progress,
    Rejected,
    ViewSet,
    detect_folder,
    detect_views,
)

__all__ = [
    "CHARUCO",
    "CHESSBOARD",
    "DEFAULT_MAX_BLUR_PX",
    "MIN_VIEWS",
    "MODELS",
    "RULES",
    "Bar",
    "CalibrationError",
    "CalibrationResult",
    "CaptureProgress",
    "CaptureSession",
    "Decision",
    "Detection",
    "ModelDifference",
    "ModelOptions",
    "PatternDetector",
    "PatternSpec",
    "PoseError",
    "Progress",
    "Rejected",
    "Solution",
    "Verdict",
    "ViewFolder",
    "ViewParams",
    "ViewSet",
    "calibrate",
    "check_fresh_folder",
    "compare_models",
    "detect_folder",
    "detect_views",
    "edge_sharpness_px",
    "format_bars",
    "format_grid",
    "pose_error",
    "read_capture_meta",
    "solve",
    "solve_rejecting_outliers",
    "view_params",
]
