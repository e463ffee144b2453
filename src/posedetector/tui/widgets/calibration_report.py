"""The Calibrate screen's report pane: the solve's progress, the result in words, a chart of the error of
every view, the views left out, the full text report, and the Save / Capture again / From a folder buttons.

The colours are the calibration core's levels (:mod:`posedetector.calibration.quality`): green good,
yellow usable, red redo.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.widgets import Button, ProgressBar, Static

from posedetector.app.calibration_session import REPORT, SOLVING, board_summary
from posedetector.calibration import CalibrationResult
from posedetector.calibration.quality import RULES, heldout_level, rms_level
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.calibration_files import SavedFile
from posedetector.io.settings import CameraSettings
from posedetector.tui.widgets.chart import column_chart

LEVEL_STYLE = {"good": "green", "usable": "yellow", "redo": "red"}


def _ci(result: CalibrationResult, name: str) -> float:
    return 1.96 * result.solution.std.get(name, 0.0)


def report_summary(
    result: CalibrationResult,
    truth: CameraModel | None = None,
    note: str = "",
    settings_camera: CameraSettings | None = None,
) -> Table:
    """The numbers an operator needs, in words, one row each (the full text report comes below)."""
    cam = result.camera
    vs = result.viewset
    k = cam.camera_matrix
    w, h = cam.image_size
    level = result.verdict.level
    colour = "bold " + LEVEL_STYLE[level]
    table = Table.grid(padding=(0, 1))
    table.add_column(style="bold", no_wrap=True, min_width=8)
    table.add_column()
    source = f"{len(result.used)} of {vs.n_images} views, {w}x{h}" + (f", {note}" if note else "")
    table.add_row("From", source)
    table.add_row("Board", board_summary(vs.spec))
    verdict = Text(level.upper(), colour)
    verdict.append(": ready to use" if level == "good" else "", colour)
    for reason in result.verdict.reasons:
        verdict.append(f"\n- {reason}", "yellow" if level == "usable" else "red")
    table.add_row("Verdict", verdict)
    ci = result.ci95_pct
    fx = Text(f"{k[0, 0]:.2f}, {k[1, 1]:.2f} px  (95 %: ±{ci['fx']:.2f} %, ±{ci['fy']:.2f} %)")
    if truth is not None and truth.image_size == cam.image_size:
        efx = (k[0, 0] - truth.fx) / truth.fx * 100
        efy = (k[1, 1] - truth.fy) / truth.fy * 100
        fx.append(f"\ntrue: {truth.fx:.2f}, {truth.fy:.2f} px ", "dim")
        fx.append(f"(off by {efx:+.3f} %, {efy:+.3f} %)", "green" if max(abs(efx), abs(efy)) < 1 else "red")
    table.add_row("fx, fy", fx)
    table.add_row(
        "cx, cy",
        f"{k[0, 2]:.2f}, {k[1, 2]:.2f} px  (95 %: ±{_ci(result, 'cx'):.2f}, ±{_ci(result, 'cy'):.2f} px)",
    )
    rms = result.rms_px
    rms_text = Text(f"{rms:.3f} px", LEVEL_STYLE[rms_level(rms)])
    rms_text.append(
        f" over {sum(v.n_corners for v in result.used)} corners (under {RULES['good_rms_px']:g} px is good)"
    )
    table.add_row("RMS", rms_text)
    if result.heldout is not None:
        ho = result.heldout.rms_px
        held = Text(f"{ho:.3f} px", LEVEL_STYLE[heldout_level(ho, rms)])
        held.append(" (each view predicted by a calibration made without it)")
    else:
        held = Text("too few views to check", "yellow")
    table.add_row("Held out", held)
    camera = settings_camera
    if camera is not None and camera.width and camera.height and (camera.width, camera.height) != (w, h):
        table.add_row(
            "Note",
            Text(
                f"your camera is set to {camera.width}x{camera.height}, these views are {w}x{h}: use the "
                f"calibration at {w}x{h} (the Camera screen sets the resolution), or calibrate again at "
                f"{camera.width}x{camera.height}",
                "yellow",
            ),
        )
    pose = "\n".join(
        f"a {p.marker_mm:g} mm marker at {p.distance_mm:g} mm: ±{p.depth_mm:.2f} mm in distance, "
        f"±{p.lateral_mm:.2f} mm sideways (95 %)"
        for p in result.pose_errors
    )
    if pose:
        table.add_row("Pose", pose)
    return table


def per_view_chart(result: CalibrationResult, width: int = 70) -> Text:
    """Each used view's reprojection error as a column (red: over 3x the median, yellow: over 2x)."""
    errors = [float(e) for e in result.solution.per_view_px]
    med = float(np.median(errors)) if errors else 0.0
    styles = ["red" if e > 3 * med else ("yellow" if e > 2 * med else "green") for e in errors]
    worst = int(np.argmax(errors)) if errors else 0
    head = Text()
    head.append("Error of each view", "bold")
    if errors:
        head.append(f" (px; median {med:.3f}, worst {result.used[worst].name} {errors[worst]:.3f})\n", "dim")
    chart = column_chart(errors, height=4, width=width, styles=styles, unit="")
    head.append_text(chart)
    head.append(f"\n{'':8}views 1..{len(errors)} in order", "dim")
    return head


def rejected_text(result: CalibrationResult) -> Text:
    """The views left out of the solve and why."""
    rejected = result.all_rejected
    t = Text()
    if not rejected:
        t.append("Views left out: none", "bold")
        return t
    t.append(f"Views left out ({len(rejected)}):\n", "bold")
    for i, r in enumerate(rejected):
        t.append(f"  {r.name}: ", "yellow")
        t.append(r.reason + ("\n" if i < len(rejected) - 1 else ""))
    return t


def saved_text(saved: SavedFile, registered: bool, camera_name: str, synthetic: bool) -> Text:
    """Where the calibration went, the backup of the file it replaced, and what uses it now."""
    text = Text()
    text.append("Saved ", "bold green")
    text.append(f"{saved.path.resolve()} (ROS camera_info YAML)\n")
    if saved.backup is not None:
        text.append("The previous file is kept as ", "dim")
        text.append(f"{saved.backup.resolve()}\n")
    if registered:
        text.append(f"It is now the calibration of {camera_name}", "bold")
        if synthetic:
            text.append(" (Detect still uses the synthetic camera's exact model).")
        else:
            text.append(": Detect and Follow use it.")
    return text


class ReportPane(Vertical):
    """``#solve-stage`` and ``#solve-progress`` while solving; then the report in ``#report-scroll``, the
    ``#save``, ``#capture-again`` and ``#report-folder`` buttons and ``#save-result``."""

    def compose(self) -> ComposeResult:
        yield Static("", id="solve-stage")
        yield ProgressBar(id="solve-progress", show_eta=False)
        with VerticalScroll(id="report-scroll"):
            for wid in ("report-summary", "report-chart", "report-rejected", "report-full"):
                yield Static("", id=wid)
        with Horizontal(id="report-buttons"):
            yield Button("Save", variant="primary", id="save", compact=True)
            yield Button("Capture again", id="capture-again", compact=True)
            yield Button("From a folder", id="report-folder", compact=True)
        yield Static("", id="save-result")

    def show_mode(self, mode: str) -> None:
        """The progress while solving, the buttons in the report."""
        solving = mode == SOLVING
        self.query_one("#solve-stage").display = solving
        self.query_one("#solve-progress").display = solving
        self.query_one("#report-buttons").display = mode == REPORT

    def solving(self, note: str) -> None:
        """A new solve of the views ``note`` (where they are, in words): the last report cleared."""
        for wid in ("#report-summary", "#report-chart", "#report-rejected", "#report-full", "#save-result"):
            self.query_one(wid, Static).update("")
        self.query_one("#solve-stage", Static).update(f"Calibrating from the views {note} ...")
        self.query_one("#solve-progress", ProgressBar).update(total=None, progress=0)

    def progress(self, what: str, done: int, total: int) -> None:
        self.query_one("#solve-stage", Static).update(f"{what} ... {done}/{total}")
        self.query_one("#solve-progress", ProgressBar).update(total=total, progress=done)

    def show_result(self, result: CalibrationResult, summary: Table, path: Path) -> None:
        """The report of ``result`` (its ``summary`` from :func:`report_summary`), to be saved as ``path``."""
        self.query_one("#report-summary", Static).update(summary)
        width = max(30, self.query_one("#report-scroll").size.width - 2)
        self.query_one("#report-chart", Static).update(per_view_chart(result, width))
        self.query_one("#report-rejected", Static).update(rejected_text(result))
        full = Text("Full report\n", "bold")
        full.append("\n".join(result.report_lines()), "dim")
        self.query_one("#report-full", Static).update(full)
        self.query_one("#save", Button).label = f"Save as {path} (Enter)"

    def show_failure(self, error: str) -> None:
        self.query_one("#report-summary", Static).update(
            Text.assemble(("Calibration failed\n\n", "bold red"), error)
        )

    def show_saved(self, text: Text) -> None:
        self.query_one("#save-result", Static).update(text)
        save = self.query_one("#save", Button)
        save.label = "Saved"
        save.disabled = True

    def reset_save(self) -> None:
        save = self.query_one("#save", Button)
        save.display, save.disabled = True, False

    def scroll(self, pages: int) -> None:
        scroll = self.query_one("#report-scroll", VerticalScroll)
        if pages > 0:
            scroll.scroll_page_down()
        else:
            scroll.scroll_page_up()
