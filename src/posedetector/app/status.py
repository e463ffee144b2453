"""What the app tells the operator about their setup: camera, calibration and what each menu item needs.

Plain Python (no Textual), so the Home screen's wording can be tested on its own.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

from posedetector.errors import Hinted, PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import load_calibration
from posedetector.io.settings import CameraSettings
from posedetector.io.settings_file import Settings
from posedetector.sources.spec import is_synthetic

__all__ = [
    "CalibrationStatus",
    "calibration_status",
    "for_the_app",
    "is_synthetic",
    "menu_hints",
    "needs_calibration",
    "mode_label",
    "tag_label",
]

# Keys a calibration file may carry its date, RMS error and verdict under (ours and OpenCV's/ROS's).
_DATE_KEYS = ("calibration_time", "calibration_date", "date", "time")
_RMS_KEYS = ("rms_px", "rms", "rms_reprojection_error", "avg_reprojection_error", "reprojection_error")
_VERDICT_KEYS = ("verdict", "quality")


def mode_label(camera: CameraSettings) -> str:
    """``640x480 @ 30 fps`` (or ``default size``) for the chosen mode."""
    size = f"{camera.width}x{camera.height}" if camera.width else "default size"
    fps = f" @ {camera.fps:g} fps" if camera.fps else ""
    return size + fps


@dataclass(frozen=True)
class CalibrationStatus:
    """Whether the chosen camera has a calibration the app can use, and what it says about it."""

    source: str
    path: str | None = None
    builtin: bool = False
    """The synthetic camera: its calibration is exact and needs no file."""
    model: CameraModel | None = None
    date: str | None = None
    rms_px: float | None = None
    verdict: str | None = None
    problem: str | None = None
    """Why the saved file cannot be used (missing, unreadable...)."""

    @property
    def ready(self) -> bool:
        return self.builtin or self.model is not None

    def summary(self) -> str:
        """One line for the status panel."""
        if self.builtin:
            return "exact (built into the synthetic camera)"
        if self.model is None:
            return self.problem or "missing: this camera has no calibration yet"
        parts = [Path(self.path or "?").name]
        if self.date:
            parts.append(self.date)
        if self.rms_px is not None:
            parts.append(f"RMS {self.rms_px:.2f} px")
        if self.verdict:
            parts.append(self.verdict)
        return " · ".join(parts)


def _first(extra: dict, keys: tuple[str, ...]) -> object | None:
    for k in keys:
        if k in extra and extra[k] not in (None, ""):
            return extra[k]
    return None


def calibration_status(settings: Settings, image_size: tuple[int, int] | None = None) -> CalibrationStatus:
    """Look up and read the calibration saved for the chosen camera (reads the file: a few ms)."""
    source = settings.camera.source
    if is_synthetic(source):
        return CalibrationStatus(source, builtin=True)
    path = settings.calibration_for(source)
    if not path:
        return CalibrationStatus(source)
    if image_size is None and settings.camera.width and settings.camera.height:
        image_size = (settings.camera.width, settings.camera.height)
    try:
        # A file that records no size (the original's .npy pair) takes the chosen mode's, else 640x480.
        model = load_calibration(path, image_size or (640, 480))
    except PoseDetectorError as e:
        return CalibrationStatus(source, path, problem=f"unusable: {e}")
    date = _first(model.extra, _DATE_KEYS)
    if date is None:
        try:
            date = time.strftime("%Y-%m-%d", time.localtime(os.path.getmtime(path)))
        except OSError:
            date = None
    rms = _first(model.extra, _RMS_KEYS)
    try:
        rms_px = float(rms) if rms is not None else None  # type: ignore[arg-type]
    except (TypeError, ValueError):
        rms_px = None
    if rms_px is not None and not math.isfinite(rms_px):
        rms_px = None
    verdict = _first(model.extra, _VERDICT_KEYS)
    return CalibrationStatus(
        source, path, model=model, date=str(date) if date else None, rms_px=rms_px,
        verdict=str(verdict) if verdict else None,
    )  # fmt: skip


def tag_label(settings: Settings) -> str:
    """``DICT_6X6_250, 50 mm`` (plus per-id sizes)."""
    t = settings.tags
    sizes = "".join(f", id {i}: {mm:g} mm" for i, mm in sorted(t.marker_sizes_mm.items()))
    return f"{t.dictionary}, {t.marker_mm:g} mm{sizes}"


def menu_hints(settings: Settings, cal: CalibrationStatus) -> dict[str, str]:
    """What each Home menu item shows under its name: what it will use, or what it needs first."""
    camera = f"{settings.camera_name} · {mode_label(settings.camera)}"
    if cal.builtin:
        calibrate = "Optional: the synthetic camera is exactly calibrated"
    elif cal.ready:
        calibrate = f"Calibrated: {cal.summary()}"
    elif cal.problem:
        calibrate = f"Recalibrate: saved calibration {cal.problem}"
    else:
        calibrate = "Needed before Detect and Follow: this camera has no calibration"
    gen = settings.generate
    generate = f"Print markers: {settings.tags.dictionary} ids {gen.ids}, {settings.tags.marker_mm:g} mm"
    if cal.ready:
        markers = "the synthetic scene's markers" if cal.builtin else tag_label(settings)
        detect = f"Ready: {markers}"
        follow = f"Pan-tilt {settings.pantilt.port}, hold the marker at {_offset(settings)}"
    else:
        detect = follow = "Calibrate first: no calibration for this camera (or use the synthetic camera)"
    return {
        "camera": camera,
        "calibrate": calibrate,
        "generate": generate,
        "detect": detect,
        "follow": follow,
    }


def needs_calibration(cal: CalibrationStatus) -> frozenset[str]:
    """The Home menu items whose hint says a calibration is needed first (shown as a warning)."""
    return frozenset() if cal.ready else frozenset(("calibrate", "detect", "follow"))


def _offset(settings: Settings) -> str:
    x, y, z = settings.pantilt.target_offset_mm
    return f"X {x:g} Y {y:g} Z {z:g} mm"


def for_the_app(problem: BaseException | str) -> str:
    """What the app says about ``problem``: its message, then its hint's app wording (if any).

    An error or warning without a hint, or plain text, is said as it is.
    """
    if isinstance(problem, Hinted) and problem.hint is not None:
        return problem.hint.attach(problem.message, problem.hint.app)
    return str(problem)
