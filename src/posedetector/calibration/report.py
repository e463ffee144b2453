"""A whole calibration run (solve, reject outliers, validate, judge) and its report as text and JSON."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np

from posedetector.calibration import coverage as cov
from posedetector.calibration.patterns import Detection
from posedetector.calibration.quality import (
    Halves,
    Heldout,
    PoseError,
    Verdict,
    ci95_pct,
    heldout_error,
    pose_error,
    two_halves,
    verdict,
)
from posedetector.calibration.solve import ModelOptions, Solution, solve_rejecting_outliers
from posedetector.calibration.views import Progress, Rejected, ViewSet
from posedetector.geometry.camera_model import CameraModel

DEFAULT_POSE_MARKER_MM = 50.0
DEFAULT_POSE_DISTANCE_MM = 500.0


@dataclass
class CalibrationResult:
    """Everything a calibration found out; ``camera`` is the model to save and use."""

    viewset: ViewSet
    options: ModelOptions
    solution: Solution
    camera: CameraModel
    used: list[Detection]
    rejected: list[Rejected]
    """Views dropped by the solver (outliers); ``viewset.skipped`` has those never usable."""
    heldout: Heldout | None
    halves: Halves | None
    ci95_pct: dict[str, float]
    bars: list[cov.Bar]
    grid: np.ndarray
    corner_views: list[int]
    coverage_quality: float
    verdict: Verdict
    pose_errors: list[PoseError] = field(default_factory=list)
    seconds: float = 0.0
    when: str = ""

    @property
    def rms_px(self) -> float:
        return self.solution.rms_px

    @property
    def all_rejected(self) -> list[Rejected]:
        return [*self.viewset.skipped, *self.rejected]

    # -- outputs -------------------------------------------------------------------------------
    def file_keys(self) -> dict[str, float | int | str]:
        """Quality figures written beside the intrinsics in calibration files (flat scalars)."""
        keys: dict[str, float | int | str] = {
            "calibration_time": self.when,
            "avg_reprojection_error": round(self.rms_px, 6),
            "views_used": len(self.used),
            "views_rejected": len(self.all_rejected),
        }
        if self.heldout is not None:
            keys["heldout_reprojection_error"] = round(self.heldout.rms_px, 6)
        for n, v in self.ci95_pct.items():
            keys[f"{n}_ci95_pct"] = round(v, 4)
        if self.halves is not None:
            keys["halves_centre_px"] = round(self.halves.difference.centre_px, 4)
            worst = self.halves.difference.worst_corner_px
            if np.isfinite(worst):
                keys["halves_corner_px"] = round(worst, 4)
        keys["verdict"] = self.verdict.level
        if self.verdict.reasons:
            keys["verdict_reasons"] = "; ".join(self.verdict.reasons)
        keys["pattern"] = self.viewset.spec.describe()
        keys["model"] = self.options.describe()
        return keys

    def to_dict(self) -> dict[str, Any]:
        """The whole report as JSON-ready values."""
        k = self.camera.camera_matrix
        heldout = (
            {n: float(v) for n, v in zip((v.name for v in self.used), self.heldout.per_view_px, strict=True)}
            if self.heldout
            else {}
        )
        return {
            "camera_name": self.camera.name,
            "calibration_time": self.when,
            "image_size": list(self.camera.image_size),
            "source": self.viewset.source,
            "pattern": self.viewset.spec.to_dict(),
            "model": self.options.to_dict(),
            "camera_matrix": k.tolist(),
            "dist_coeffs": self.camera.dist_coeffs.tolist(),
            "fx": float(k[0, 0]),
            "fy": float(k[1, 1]),
            "cx": float(k[0, 2]),
            "cy": float(k[1, 2]),
            "std": self.solution.std,
            "ci95_pct": self.ci95_pct,
            "rms_px": self.rms_px,
            "images": self.viewset.n_images,
            "views": [
                {
                    "name": v.name,
                    "corners": v.n_corners,
                    "error_px": float(e),
                    "heldout_px": heldout.get(v.name),
                    "sharpness_px": v.sharpness_px,
                }
                for v, e in zip(self.used, self.solution.per_view_px, strict=True)
            ],
            "rejected": [{"name": r.name, "stage": r.stage, "reason": r.reason} for r in self.all_rejected],
            "heldout": None
            if self.heldout is None
            else {"folds": self.heldout.folds, "rms_px": self.heldout.rms_px},
            "halves": None
            if self.halves is None
            else {"views": [self.halves.n_a, self.halves.n_b], **self.halves.difference.to_dict()},
            "coverage": {
                "bars": {b.name: {"lo": b.lo, "hi": b.hi, "progress": b.progress} for b in self.bars},
                "grid_views": self.grid.tolist(),
                "image_corner_views": dict(zip(cov.CORNER_NAMES, self.corner_views, strict=True)),
                "opencv_quality": self.coverage_quality,
            },
            "verdict": {"level": self.verdict.level, "reasons": self.verdict.reasons},
            "pose_error_95": [p.to_dict() for p in self.pose_errors],
            "first_pass_rms_px": self.viewset.first_pass_rms_px,
            "seconds": self.seconds,
        }

    def report_lines(self) -> list[str]:
        """The report a person reads."""
        vs, k, sol = self.viewset, self.camera.camera_matrix, self.solution
        w, h = self.camera.image_size
        ci, std = self.ci95_pct, sol.std
        lines = [
            f"calibrated {self.camera.name} from {len(self.used)} of {vs.n_images} images in {vs.source} "
            f"({vs.spec.describe()}), {w}x{h}",
            f"  model     {self.options.describe()}",
            f"  fx, fy    {k[0, 0]:.2f}, {k[1, 1]:.2f} px  "
            f"(95 %: ±{_ci95_px(std, 'fx'):.2f}, ±{_ci95_px(std, 'fy'):.2f} px = "
            f"±{ci['fx']:.2f} %, ±{ci['fy']:.2f} %)",
            f"  cx, cy    {k[0, 2]:.2f}, {k[1, 2]:.2f} px  "
            f"(95 %: ±{_ci95_px(std, 'cx'):.2f}, ±{_ci95_px(std, 'cy'):.2f} px)",
            "  dist      "
            + "  ".join(
                f"{n} {v:.5g}"
                for n, v in zip(_coeff_names(self.options), self.camera.dist_coeffs, strict=False)
            ),
            f"  RMS       {self.rms_px:.3f} px over {sum(v.n_corners for v in self.used)} corners",
        ]
        if self.heldout is not None:
            lines.append(
                f"  held out  {self.heldout.rms_px:.3f} px "
                f"({self.heldout.folds}-fold: each view predicted by a "
                "calibration made without it)"
            )
        if self.halves is not None:
            d = self.halves.difference
            corners = ", ".join("-" if not np.isfinite(c) else f"{c:.2f}" for c in d.corners_px)
            lines.append(
                f"  halves    {self.halves.n_a} + {self.halves.n_b} views: the two calibrations differ by "
                f"{d.centre_px:.2f} px at the centre, {corners} px at the corners (TL, TR, BR, BL)"
            )
        else:
            lines.append("  halves    too few views to compare two halves (8 needed)")
        lines.append("  per view  name: corners, error px (held out px)")
        ho = self.heldout.per_view_px if self.heldout else [None] * len(self.used)
        med = float(np.median(sol.per_view_px))
        for v, e, he in zip(self.used, sol.per_view_px, ho, strict=True):
            flag = "  <- worst" if e == sol.per_view_px.max() and e > 2 * med else ""
            held = f" ({he:.3f})" if he is not None else ""
            lines.append(f"            {v.name}: {v.n_corners}, {e:.3f}{held}{flag}")
        if self.all_rejected:
            lines.append(f"  rejected  {len(self.all_rejected)} images:")
            for r in self.all_rejected:
                lines.append(f"            {r.name}: {r.reason}")
        lines.append("  coverage  " + cov.format_bars(self.bars))
        grid = cov.format_grid(self.grid)
        lines.append(f"  grid      {grid[0]}   views reaching each part of the image")
        lines.extend(f"            {g}" for g in grid[1:])
        corners = ", ".join(f"{n} {c}" for n, c in zip(cov.CORNER_NAMES, self.corner_views, strict=True))
        lines.append(f"  corners   views near each image corner: {corners}")
        lines.append(f"  verdict   {self.verdict.text()}")
        for p in self.pose_errors:
            lines.append(
                f"  pose      a {p.marker_mm:g} mm marker at {p.distance_mm:g} mm: "
                f"±{p.depth_mm:.2f} mm in distance, "
                f"±{p.lateral_mm:.2f} mm sideways (95 %, from the intrinsics' uncertainty)"
            )
        return lines


def _ci95_px(std: dict[str, float], name: str) -> float:
    """95 % half-width (px) of one intrinsic."""
    return 1.96 * std.get(name, 0.0)


def _coeff_names(options: ModelOptions) -> list[str]:
    return ["k1", "k2", "p1", "p2", "k3"] + (["k4", "k5", "k6"] if options.model == "rational" else [])


def calibrate(
    viewset: ViewSet,
    options: ModelOptions | None = None,
    name: str = "camera",
    reject_outliers: bool = True,
    folds: int = 5,
    pose_marker_mm: float = DEFAULT_POSE_MARKER_MM,
    pose_distances_mm: Sequence[float] = (DEFAULT_POSE_DISTANCE_MM, 2 * DEFAULT_POSE_DISTANCE_MM),
    progress: Progress | None = None,
) -> CalibrationResult:
    """Solve ``viewset`` with ``options``, drop outliers, validate and judge (see the package docstring)."""
    options = options or ModelOptions()
    start = time.monotonic()
    size = viewset.image_size
    sol, used, rejected = solve_rejecting_outliers(viewset.views, size, options, reject_outliers, progress)
    camera = CameraModel(sol.camera_matrix, sol.dist_coeffs, size, name=name)
    held = heldout_error(used, size, options, folds, progress)
    if progress:
        progress("validate", folds + 1, folds + 2)
    halves = two_halves(used, size, options)
    if progress:
        progress("validate", folds + 2, folds + 2)
    ci = ci95_pct(sol)
    params = [p for p in (cov.view_params(v, viewset.spec.grid) for v in used) if p is not None]
    corner_views = cov.corner_counts(used, size)
    v = verdict(len(used), sol.rms_px, ci, held, halves, corner_views)
    poses = [pose_error(camera, sol.std, pose_marker_mm, d) for d in pose_distances_mm]
    return CalibrationResult(
        viewset,
        options,
        sol,
        camera,
        used,
        rejected,
        held,
        halves,
        ci,
        cov.bars(params),
        cov.grid_counts(used, size),
        corner_views,
        cov.coverage_quality(used, size),
        v,
        poses,
        time.monotonic() - start,
        datetime.now().astimezone().isoformat(timespec="seconds"),
    )
