"""From images to calibration views: detect the pattern in each, keep the usable ones, say why not.

ChArUco views are detected twice, as OpenCV's ``calibrate_camera_charuco`` sample does: a first
calibration from the markers' corners gives a camera, with which OpenCV places the ChArUco corners
from the board's pose (instead of local homographies) before refining them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from posedetector.calibration.patterns import (
    CHARUCO,
    CHESSBOARD,
    Detection,
    PatternDetector,
    PatternSpec,
    to_gray,
)
from posedetector.errors import InputError, PoseDetectorError
from posedetector.geometry.camera_model import CameraModel
from posedetector.sources.images import IMAGE_EXTENSIONS, list_images, read_image

DEFAULT_MAX_BLUR_PX = 4.0
"""Views whose edges rise over more px than this (10-90 %) are too blurred to calibrate with."""
MIN_VIEWS = 4
"""Fewest usable views a calibration is attempted with."""

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): called while long steps run ('detect', 'solve', 'validate')."""


class CalibrationError(PoseDetectorError):
    """The views cannot give a calibration (pattern not found, too few views, solver failure)."""


@dataclass(frozen=True)
class Rejected:
    """A view left out, with the reason in plain words; ``stage`` is 'detect' or 'solve'."""

    name: str
    reason: str
    stage: str = "detect"


@dataclass
class ViewSet:
    """The usable views of one camera at one image size, and the images left out (with reasons)."""

    spec: PatternSpec
    image_size: tuple[int, int]
    views: list[Detection]
    skipped: list[Rejected] = field(default_factory=list)
    n_images: int = 0
    source: str = ""
    first_pass_rms_px: float | None = None
    """ChArUco: RMS of the first calibration from the markers' corners."""


def _no_progress(stage: str, done: int, total: int) -> None:
    return None


def detect_views(
    images: Iterable[tuple[str, np.ndarray]],
    spec: PatternSpec,
    max_blur_px: float = DEFAULT_MAX_BLUR_PX,
    progress: Progress | None = None,
    total: int | None = None,
    source: str = "images",
    two_pass: bool = True,
) -> ViewSet:
    """Detect ``spec`` in (name, image) pairs; every image must have the first one's size.

    Raises :class:`CalibrationError` when the pattern is never found (with a hint about the board's
    size) or found in fewer than :data:`MIN_VIEWS` usable views, :class:`InputError` for no images or
    images of different sizes.
    """
    progress = progress or _no_progress
    detector = PatternDetector(spec)
    size: tuple[int, int] | None = None
    first_name = ""
    found: list[Detection] = []
    names: list[str] = []
    grays: list[np.ndarray] = []  # ChArUco: kept for the second pass, parallel to ``found``
    probe: list[np.ndarray] = []  # a few images to guess the real board size from, if nothing is found
    skipped: list[Rejected] = []
    n = 0
    for name, image in images:
        gray = to_gray(image)
        h, w = gray.shape[:2]
        if size is None:
            size, first_name = (w, h), name
        elif (w, h) != size:
            raise InputError(
                f"image {name} is {w}x{h} but {first_name} is {size[0]}x{size[1]}: all views must come "
                "from one camera at one resolution"
            )
        n += 1
        names.append(name)
        if len(probe) < 3:
            probe.append(gray)
        progress("detect", n, total or n)
        det = detector.detect(gray, name)
        if det is None:
            skipped.append(Rejected(name, f"{_pattern_word(spec)} not found"))
            continue
        found.append(det)
        if spec.kind == CHARUCO and two_pass:
            grays.append(gray)
    if size is None:
        raise InputError(f"no images in {source}")
    first_rms = None
    if spec.kind == CHARUCO and two_pass and found:
        camera, first_rms = _marker_calibration(found, size)
        if camera is not None:
            again = PatternDetector(spec, camera=camera)
            redone = []
            for det, gray in zip(found, grays, strict=True):
                d2 = again.detect(gray, det.name)
                redone.append(d2 if d2 is not None and d2.n_corners >= det.n_corners else det)
            found = redone
    views = []
    for det in found:
        why = detector.usable(det)
        if why is None and det.sharpness_px is not None and det.sharpness_px > max_blur_px:
            why = f"blurred: edges {det.sharpness_px:.1f} px wide (limit {max_blur_px:g} px)"
        if why is None:
            views.append(det)
        else:
            skipped.append(Rejected(det.name, why))
    order = {name: i for i, name in enumerate(names)}
    skipped.sort(key=lambda r: order.get(r.name, 0))
    vs = ViewSet(spec, size, views, skipped, n, source, first_rms)
    _check_enough(vs, found, probe)
    return vs


def detect_folder(
    folder: str | Path,
    spec: PatternSpec,
    max_blur_px: float = DEFAULT_MAX_BLUR_PX,
    progress: Progress | None = None,
) -> ViewSet:
    """:func:`detect_views` on every image in ``folder`` (natural name order, as the image-folder source)."""
    path = Path(folder).expanduser()
    if not path.is_dir():
        what = "is a file, not a folder" if path.exists() else "does not exist"
        raise InputError(f"--images {path} {what}: give the folder the views were captured into")
    files = list_images(path)
    if not files:
        raise InputError(
            f"no images in {path}: accepted extensions are {', '.join(IMAGE_EXTENSIONS)} (any case)"
        )

    def read() -> Iterable[tuple[str, np.ndarray]]:
        for f in files:
            yield f.name, read_image(f)

    return detect_views(read(), spec, max_blur_px, progress, len(files), str(path))


def _pattern_word(spec: PatternSpec) -> str:
    return "chessboard" if spec.kind == CHESSBOARD else "ChArUco board"


def _check_enough(vs: ViewSet, found: Sequence[Detection], probe: Sequence[np.ndarray]) -> None:
    spec = vs.spec
    if not found:
        if spec.kind == CHESSBOARD:
            hint = (
                f"check that --cols {spec.cols} --rows {spec.rows} count the INNER corners (where four "
                f"squares meet: a board of {spec.cols + 1}x{spec.rows + 1} squares has "
                f"{spec.cols}x{spec.rows})"
            )
        else:
            hint = (
                f"check --cols {spec.cols} --rows {spec.rows} (ChArUco counts SQUARES), --dict "
                f"{spec.dictionary} and --legacy (boards made with OpenCV < 4.6 or many online generators)"
            )
        guess = _guess_board(spec, probe)
        if guess is not None and guess.kind == CHESSBOARD:
            hint += (
                f"; a board of {guess.cols}x{guess.rows} inner corners IS there: "
                f"--cols {guess.cols} --rows {guess.rows}"
            )
        elif guess is not None:
            hint += f"; the board IS there {'with' if guess.legacy else 'without'} --legacy"
        raise CalibrationError(f"no {spec.describe()} in any of the {vs.n_images} images: {hint}")
    if len(vs.views) < MIN_VIEWS:
        reasons = sorted({r.reason.split(":")[0] for r in vs.skipped})
        why = f" (others: {'; '.join(reasons)})" if reasons else ""
        raise CalibrationError(
            f"the {_pattern_word(spec)} is usable in only {len(vs.views)} of {vs.n_images} images{why}: "
            f"at least {MIN_VIEWS} views are needed, 15-40 for a good calibration"
        )


def _guess_board(spec: PatternSpec, probe: Sequence[np.ndarray]) -> PatternSpec | None:
    """The board the user probably has, when a common miscount of ``spec`` is found in ``probe``."""
    if spec.kind == CHESSBOARD:
        cands = [(spec.cols - 1, spec.rows - 1), (spec.cols + 1, spec.rows + 1)]
        alts = [PatternSpec(CHESSBOARD, c, r, spec.square_mm) for c, r in cands if min(c, r) >= 2]
    else:
        alts = [
            PatternSpec(
                CHARUCO,
                spec.cols,
                spec.rows,
                spec.square_mm,
                spec.marker_mm,
                spec.dictionary,
                not spec.legacy,
            )
        ]
    for alt in alts:
        det = PatternDetector(alt)
        for gray in probe:
            d = det.detect(gray)
            if d is not None and (alt.kind == CHESSBOARD or d.n_corners >= alt.n_corners // 2):
                return alt
    return None


def _marker_calibration(
    dets: Sequence[Detection], size: tuple[int, int]
) -> tuple[CameraModel | None, float | None]:
    """A rough camera from the ChArUco markers' corners (None when too few markers were seen)."""
    obj, img = [], []
    for d in dets:
        if d.marker_object_mm is not None and d.marker_image_px is not None and len(d.marker_object_mm) >= 8:
            obj.append(d.marker_object_mm.astype(np.float32).reshape(-1, 1, 3))
            img.append(d.marker_image_px.astype(np.float32).reshape(-1, 1, 2))
    if len(obj) < 3:
        return None, None
    try:
        rms, k, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    except cv2.error:
        return None, None
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(dist)) and k[0, 0] > 0 and k[1, 1] > 0):
        return None, None
    return CameraModel(k, dist.ravel(), size, name="markers"), float(rms)
