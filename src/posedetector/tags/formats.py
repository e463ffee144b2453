"""Everything ``posedetector generate`` writes: PNGs per id and SVG / PDF sheets of all ids."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from posedetector.errors import InputError
from posedetector.markers.dictionaries import check_id, info
from posedetector.tags.images import check_size_px, marker_image, write_png
from posedetector.tags.layout import check_marker_mm, layout_sheet, paper_size_mm
from posedetector.tags.pdf import write_pdf_sheet
from posedetector.tags.svg import write_svg_sheet

FORMATS: tuple[str, ...] = ("png", "svg", "pdf")


def parse_formats(formats: str | Iterable[str]) -> set[str]:
    """``"png,svg"`` or an iterable of names -> a set of valid format names (else :class:`InputError`)."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    wanted = {f.strip().lower().lstrip(".") for f in items if f.strip()}
    bad = sorted(wanted - set(FORMATS))
    if bad or not wanted:
        raise InputError(f"unknown format {', '.join(bad) or '(none)'}; valid formats: {', '.join(FORMATS)}")
    return wanted


def generate(
    dictionary_name: str,
    ids: Sequence[int],
    size_px: int = 400,
    marker_mm: float = 50.0,
    out_dir: str | os.PathLike[str] = "tags",
    formats: str | Iterable[str] = frozenset(FORMATS),
    paper: str = "a4",
) -> list[Path]:
    """Write ``<DICT>_id<N>.png`` per id and ``<DICT>_<mm>mm.svg/.pdf`` sheets of all ids; returns the paths.

    ``size_px`` is the PNG black square in px, ``marker_mm`` the printed black square in mm. Everything
    is validated before the first file is written.
    """
    d = info(dictionary_name)
    fmts = parse_formats(formats)
    ids = [check_id(d.name, int(i)) for i in dict.fromkeys(ids)]
    if not ids:
        raise InputError("no marker ids given")
    if not size_px > 0:
        raise InputError(f"--size-px must be a positive number of pixels, got {size_px}")
    check_size_px(size_px)
    check_marker_mm(marker_mm)
    paper_size_mm(paper)
    if "png" in fmts:
        marker_image(d.name, ids[0], size_px)  # raises if size_px is too small
    if fmts & {"svg", "pdf"}:
        layout_sheet(d.name, ids, marker_mm, paper)  # raises if the marker does not fit the paper
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create --out {out}: {e.strerror or e}") from None
    written: list[Path] = []
    if "png" in fmts:
        written += [write_png(out / f"{d.name}_id{i}.png", d.name, i, size_px) for i in ids]
    stem = f"{d.name}_{marker_mm:g}mm"
    if "svg" in fmts:
        written += write_svg_sheet(out / f"{stem}.svg", d.name, ids, marker_mm, paper)
    if "pdf" in fmts:
        written.append(write_pdf_sheet(out / f"{stem}.pdf", d.name, ids, marker_mm, paper))
    return written
