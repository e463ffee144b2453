"""Generate tags: a form (dictionary, ids, sizes, formats), a preview of the marker, and the files written."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.widgets import Button, Checkbox, Input, Select, Static

from posedetector import tags
from posedetector.errors import PoseDetectorError
from posedetector.io.settings import TagSettings
from posedetector.markers.dictionaries import all_dictionaries, info, parse_ids
from posedetector.tui.messages import TagGenerationFailed, TagsGenerated
from posedetector.tui.screens.base import BaseScreen
from posedetector.tui.widgets.preview import Preview

HELP = """\
**Write markers to print.**

- **Dictionary**: the family of markers; its valid ids are shown beside its name. Use the same dictionary
  for every marker of a setup. `DICT_6X6_250` is a good default; AprilTag `36h11` is robust.
- **Ids**: one id (`7`), a range (`0-9`) or a list (`0-3,12`).
- **PNG size**: the black square's side in pixels, for screens or other programs.
- **Printed size**: the black square's side on paper, in mm. Print the PDF or SVG at **100 % / actual
  size** (not "fit to page") and check the 50 mm scale bar with a ruler.
- Press **Enter** in any box (or the Generate button, or `Ctrl+G`): the files are written in the folder
  and listed with their full paths. Nothing blocks: you can go on editing meanwhile.

The dictionary and printed size you generate become the markers **Detect pose** looks for.
"""


@dataclass(frozen=True)
class TagForm:
    """A validated form."""

    dictionary: str
    ids: list[int]
    ids_text: str
    size_px: int
    marker_mm: float
    paper: str
    formats: tuple[str, ...]
    out_dir: str


class TagsScreen(BaseScreen):
    """Fill in the form; the preview follows it; Generate writes the files in a worker."""

    HELP = HELP
    BINDINGS: ClassVar[list[BindingType]] = [Binding("ctrl+g", "generate", "Generate")]

    def compose_body(self) -> ComposeResult:
        settings = self.pd_app.settings
        gen, tag = settings.generate, settings.tags
        dict_options = [(f"{d.name}  ids {d.id_range}", d.name) for d in all_dictionaries()]
        with Horizontal(id="tags-screen"):
            with Vertical(id="tags-side", classes="side"):
                with Grid(id="tags-form"):
                    yield Static("Dictionary", classes="label")
                    yield Select(
                        dict_options, value=tag.dictionary, allow_blank=False, id="dictionary", compact=True
                    )
                    yield Static("Ids", classes="label")
                    yield Input(gen.ids, placeholder="e.g. 0-9,12", id="ids", compact=True)
                    yield Static("PNG size px", classes="label")
                    yield Input(str(gen.size_px), type="integer", id="size-px", compact=True)
                    yield Static("Printed mm", classes="label")
                    yield Input(f"{tag.marker_mm:g}", type="number", id="marker-mm", compact=True)
                    yield Static("Paper", classes="label")
                    yield Select(
                        [(p.upper() if p == "a4" else p.title(), p) for p in tags.PAPER_MM],
                        value=gen.paper, allow_blank=False, id="paper", compact=True,
                    )  # fmt: skip
                    yield Static("Formats", classes="label")
                    with Horizontal(id="formats"):
                        for fmt in tags.FORMATS:
                            yield Checkbox(fmt.upper(), fmt in gen.formats, id=f"fmt-{fmt}", compact=True)
                    yield Static("Folder", classes="label")
                    yield Input(gen.out_dir, id="out-dir", compact=True)
                yield Button("Generate (Enter)", variant="primary", id="generate", compact=True)
                yield Static("", id="check")
                with VerticalScroll(id="written-box"):
                    yield Static("", id="written")
            yield Preview("", id="preview")

    def on_mount(self) -> None:
        self.sub_title = "Generate tags"
        self.preview.border_title = "Preview"
        self.query_one("#ids", Input).focus()
        # In a text box "q" is a letter, so say how to quit here.
        self.hint("Fill in the form (Tab: next box); Enter writes the files. Escape: back, Ctrl+Q: quit.")
        self.update_preview()

    @property
    def preview(self) -> Preview:
        return self.query_one("#preview", Preview)

    # ------------------------------------------------------------------ the form

    def read_form(self) -> TagForm:
        """The form's values, validated; raises :class:`PoseDetectorError` saying what to fix."""
        name = str(self.query_one("#dictionary", Select).value)
        d = info(name)
        ids_text = self.query_one("#ids", Input).value.strip()
        if not ids_text:
            raise PoseDetectorError(f"Ids: give one or more ids, e.g. 0-3 (valid for {d.name}: {d.id_range})")
        ids = parse_ids(ids_text, d.name)
        try:
            size_px = int(self.query_one("#size-px", Input).value)
        except ValueError:
            raise PoseDetectorError("PNG size: give a whole number of pixels, e.g. 400") from None
        if size_px < d.bits + 2:
            raise PoseDetectorError(
                f"PNG size: at least {d.bits + 2} px for {d.name} (best a multiple of {d.bits + 2})"
            )
        try:
            marker_mm = float(self.query_one("#marker-mm", Input).value)
        except ValueError:
            raise PoseDetectorError("Printed size: give the black square's side in mm, e.g. 50") from None
        if not 0 < marker_mm < 10_000:
            raise PoseDetectorError("Printed size: must be a positive number of mm")
        formats = tuple(f for f in tags.FORMATS if self.query_one(f"#fmt-{f}", Checkbox).value)
        if not formats:
            raise PoseDetectorError("Formats: tick at least one of PNG, SVG, PDF")
        paper = str(self.query_one("#paper", Select).value)
        out_dir = self.query_one("#out-dir", Input).value.strip()
        if not out_dir:
            raise PoseDetectorError("Folder: say where to write the files, e.g. tags")
        if formats != ("png",):
            tags.layout_sheet(
                d.name, ids[:1], marker_mm, paper
            )  # raises if one marker does not fit the paper
        return TagForm(d.name, ids, ids_text, size_px, marker_mm, paper, formats, out_dir)

    @on(Input.Changed)
    @on(Select.Changed)
    @on(Checkbox.Changed)
    def _form_changed(self) -> None:
        if self.is_mounted:
            self.update_preview()

    def update_preview(self) -> TagForm | None:
        """Validate the form, show the first marker and say what Generate will write."""
        check = self.query_one("#check", Static)
        try:
            form = self.read_form()
        except PoseDetectorError as e:
            check.update(Text(str(e), "red"))
            return None
        first = form.ids[0]
        d = info(form.dictionary)
        cells = d.bits + 4  # code, black border and the white quiet zone
        px_per_cell = max(1, min(self.preview.cells[0], 2 * self.preview.cells[1]) // cells)
        image = tags.marker_image(form.dictionary, first, px_per_cell * (d.bits + 2))
        self.preview.show_image(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), cv2.INTER_NEAREST)
        more = f" (first of {len(form.ids)})" if len(form.ids) > 1 else ""
        self.preview.border_subtitle = f"id {first}{more} · {form.marker_mm:g} mm printed"
        n = len(form.ids)
        parts = [f"{n} PNG file{'s' if n > 1 else ''}"] if "png" in form.formats else []
        parts += [f"a{'n' if f == 'svg' else ''} {f.upper()} sheet" for f in form.formats if f != "png"]
        what = ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]
        folder = Path(form.out_dir).expanduser().resolve()
        markers = f"{n} marker{'s' if n > 1 else ''}"
        check.update(Text(f"Enter writes {what} ({markers}) to {folder}", "green"))
        return form

    # ------------------------------------------------------------------ generating

    @on(Button.Pressed, "#generate")
    @on(Input.Submitted)
    def action_generate(self) -> None:
        form = self.update_preview()
        if form is None:
            self.hint("Fix the form first (see the red line).", error=True)
            return
        self.query_one("#generate", Button).disabled = True
        self._form = form
        self.hint("Writing the files ...")
        self._write(form)

    @work(thread=True, exclusive=True, group="generate", exit_on_error=False, description="Writing markers")
    def _write(self, form: TagForm) -> None:
        try:
            paths = tags.generate(
                form.dictionary,
                form.ids,
                form.size_px,
                form.marker_mm,
                form.out_dir,
                form.formats,
                form.paper,
            )
        except PoseDetectorError as e:
            self.post_message(TagGenerationFailed(str(e)))
        except OSError as e:
            self.post_message(TagGenerationFailed(f"cannot write to {form.out_dir}: {e.strerror or e}"))
        else:
            folder = Path(form.out_dir).expanduser().resolve()
            self.post_message(TagsGenerated([p.resolve() for p in paths], folder))

    def _remember(self, form: TagForm) -> None:
        """Save the form, and make these markers the ones Detect looks for."""
        old = self.pd_app.settings
        sizes = old.tags.marker_sizes_mm if old.tags.dictionary == form.dictionary else {}
        self.pd_app.update_settings(
            tags=TagSettings(form.dictionary, form.marker_mm, dict(sizes)),
            generate=dataclasses.replace(
                old.generate, ids=form.ids_text, size_px=form.size_px, formats=form.formats, paper=form.paper,
                out_dir=form.out_dir,
            ),
        )  # fmt: skip

    def on_tags_generated(self, message: TagsGenerated) -> None:
        self.query_one("#generate", Button).disabled = False
        self._remember(self._form)
        listing = Text(f"Wrote {len(message.paths)} file(s):\n", "bold")
        for p in message.paths:
            listing.append(f"{p}\n")
        self.query_one("#written", Static).update(listing)
        pdf = any(p.suffix == ".pdf" for p in message.paths)
        tip = "Print the PDF at 100 % (actual size) and check the 50 mm bar. " if pdf else ""
        self.hint(f"Done: files in {message.folder}. {tip}Detect pose now looks for these markers.")

    def on_tag_generation_failed(self, message: TagGenerationFailed) -> None:
        self.query_one("#generate", Button).disabled = False
        self.hint(f"Nothing written: {message.error}", error=True)

    def on_resize(self) -> None:
        self.call_after_refresh(self.update_preview)
