"""Marker sheets laid out in mm on a page (y pointing down, as in SVG), ready for a writer.

Each marker is a tile: the black square of exactly ``marker_mm``, its white quiet zone, a label and a
50 mm scale bar to check the print. The SVG and PDF writers draw the same :class:`Page` objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from posedetector.errors import InputError
from posedetector.markers.dictionaries import check_id, info
from posedetector.tags.images import check_quiet_zone, marker_bits

PAPER_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}

MARGIN_MM = 10.0  # printer margin on every side
GAP_MM = 1.0  # between tiles (each marker already has its own white quiet zone around it)
HEADER_MM = 7.0  # page header line at the top of the printable area
LABEL_FONT_MM = 3.0  # ~8.5 pt
SMALL_FONT_MM = 2.0  # ~5.7 pt
BAR_MM = 50.0  # scale bar length
BAR_TICK_MM = 10.0
BAR_TICK_W_MM = 0.3
BAR_TICK_H_MM = 2.5
BAR_THICK_MM = 0.6
BAR_TEXT = "50 mm \u2014 measure this to check the printer did not rescale"
TEXT_BLOCK_MM = 10.5  # label + scale bar + its caption, below the quiet zone


@dataclass(frozen=True)
class Rect:
    """A black filled rectangle in mm, (x, y) = top-left corner, y pointing down."""

    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True)
class Text:
    """A text line in mm: (x, y) = left end of the baseline, ``size`` = font size in mm."""

    x: float
    y: float
    size: float
    text: str


@dataclass
class Group:
    """Shapes that belong together: ``kind`` is "marker", "scalebar" or "text"."""

    kind: str
    name: str = ""
    rects: list[Rect] = field(default_factory=list)
    texts: list[Text] = field(default_factory=list)


@dataclass
class Page:
    width_mm: float
    height_mm: float
    groups: list[Group]
    title: str


# Helvetica advance widths (1/1000 em) for ASCII 32..126, used only to size the layout.
_HELVETICA = [
    278, 278, 355, 556, 556, 889, 667, 191, 333, 333, 389, 584, 278, 333, 278, 278,
    556, 556, 556, 556, 556, 556, 556, 556, 556, 556, 278, 278, 584, 584, 584, 556,
    1015, 667, 667, 722, 722, 667, 611, 778, 722, 278, 500, 667, 556, 833, 722, 778,
    667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 278, 278, 278, 469, 556,
    333, 556, 556, 500, 556, 556, 278, 556, 556, 222, 222, 500, 222, 833, 556, 556,
    556, 556, 333, 500, 278, 556, 500, 722, 500, 500, 500, 334, 260, 334, 584,
]  # fmt: skip


def text_width_mm(text: str, size_mm: float) -> float:
    """Approximate width of ``text`` set in Helvetica at ``size_mm`` (mm)."""
    units = 0
    for ch in text:
        o = ord(ch)
        units += _HELVETICA[o - 32] if 32 <= o < 127 else (1000 if ch == "\u2014" else 600)
    return units * size_mm / 1000.0


def marker_label(dictionary_name: str, marker_id: int, marker_mm: float) -> str:
    """The text printed under a marker, e.g. ``"DICT_6X6_250  id 7  50 mm"``."""
    return f"{info(dictionary_name).name}  id {marker_id}  {marker_mm:g} mm"


def _marker_rects(bits: np.ndarray, left: float, top: float, side: float) -> list[Rect]:
    """Black cells of ``bits`` as rectangles, runs merged per row; outer edges exactly ``side`` apart."""
    n = bits.shape[0]
    edges = [left + side * i / n for i in range(n)] + [left + side]
    rows = [top + side * i / n for i in range(n)] + [top + side]
    rects = []
    for r in range(n):
        c = 0
        while c < n:
            if bits[r, c]:
                c += 1
                continue
            start = c
            while c < n and not bits[r, c]:
                c += 1
            rects.append(Rect(edges[start], rows[r], edges[c] - edges[start], rows[r + 1] - rows[r]))
    return rects


def _scale_bar(x: float, y: float) -> Group:
    """A ``BAR_MM`` bar whose outer ends are exactly ``BAR_MM`` apart, ticks every ``BAR_TICK_MM``."""
    g = Group("scalebar", "scale bar")
    g.rects.append(Rect(x, y + BAR_TICK_H_MM - BAR_THICK_MM, BAR_MM, BAR_THICK_MM))
    for i in range(int(BAR_MM / BAR_TICK_MM) + 1):
        tx = min(max(x + i * BAR_TICK_MM - BAR_TICK_W_MM / 2, x), x + BAR_MM - BAR_TICK_W_MM)
        g.rects.append(Rect(tx, y, BAR_TICK_W_MM, BAR_TICK_H_MM))
    return g


def check_marker_mm(marker_mm: float) -> None:
    """Raise :class:`InputError` unless ``marker_mm`` is a positive finite length."""
    if not marker_mm > 0 or not np.isfinite(marker_mm):
        raise InputError(f"marker size must be a positive number of mm, got {marker_mm}")


def paper_size_mm(paper: str) -> tuple[float, float]:
    """(width, height) in mm of a :data:`PAPER_MM` name (any case); raises :class:`InputError` if unknown."""
    try:
        return PAPER_MM[paper.lower()]
    except KeyError:
        raise InputError(f"unknown paper {paper!r}; valid: {', '.join(PAPER_MM)}") from None


def layout_sheet(
    dictionary_name: str,
    ids: Sequence[int],
    marker_mm: float,
    paper: str = "a4",
    quiet_zone_cells: int = 1,
) -> list[Page]:
    """Lay ``ids`` out in a grid of tiles (marker, quiet zone, label, scale bar) over as many pages as needed.

    All coordinates are mm from the page's top-left corner. Raises :class:`InputError` if one tile
    does not fit inside the printable area (paper minus ``MARGIN_MM`` on each side).
    """
    d = info(dictionary_name)
    check_marker_mm(marker_mm)
    check_quiet_zone(quiet_zone_cells)
    ids = [check_id(d.name, int(i)) for i in ids]
    if not ids:
        raise InputError("no marker ids to lay out")
    width, height = paper_size_mm(paper)
    cells = d.bits + 2
    quiet = quiet_zone_cells * marker_mm / cells
    labels = {i: marker_label(d.name, i, marker_mm) for i in ids}
    text_w = max(
        max(text_width_mm(t, LABEL_FONT_MM) for t in labels.values()),
        BAR_MM,
        text_width_mm(BAR_TEXT, SMALL_FONT_MM),
    )
    tile_w = max(marker_mm + 2 * quiet, quiet + text_w)
    tile_h = marker_mm + 2 * quiet + TEXT_BLOCK_MM
    avail_w = width - 2 * MARGIN_MM
    avail_h = height - 2 * MARGIN_MM - HEADER_MM
    if tile_w > avail_w + 1e-9 or tile_h > avail_h + 1e-9:
        raise InputError(
            f"a {marker_mm:g} mm marker does not fit on {paper.upper()}: with its quiet zone and labels it "
            f"needs {tile_w:.1f} x {tile_h:.1f} mm, the printable area is {avail_w:.1f} x {avail_h:.1f} mm "
            f"({MARGIN_MM:g} mm margins); use a smaller --marker-mm"
        )
    cols = int((avail_w + GAP_MM + 1e-9) // (tile_w + GAP_MM))
    rows = int((avail_h + GAP_MM + 1e-9) // (tile_h + GAP_MM))
    per_page = cols * rows
    chunks = [ids[k : k + per_page] for k in range(0, len(ids), per_page)]
    pages = []
    for p, chunk in enumerate(chunks, 1):
        used_cols = min(cols, len(chunk))
        x_start = MARGIN_MM + (avail_w - (used_cols * tile_w + (used_cols - 1) * GAP_MM)) / 2
        title = (
            f"{d.name} markers, black square {marker_mm:g} mm \u2014 page {p} of {len(chunks)} \u2014 "
            "print at 100 % / actual size, not \u201cfit to page\u201d"
        )
        groups = [Group("text", "header", texts=[Text(MARGIN_MM, MARGIN_MM + 3.5, LABEL_FONT_MM, title)])]
        for k, marker_id in enumerate(chunk):
            x0 = x_start + (k % cols) * (tile_w + GAP_MM)
            y0 = MARGIN_MM + HEADER_MM + (k // cols) * (tile_h + GAP_MM)
            rects = _marker_rects(marker_bits(d.name, marker_id), x0 + quiet, y0 + quiet, marker_mm)
            groups.append(Group("marker", f"{d.name} id {marker_id}", rects=rects))
            yb = y0 + 2 * quiet + marker_mm
            groups.append(_scale_bar(x0 + quiet, yb + 4.5))
            groups.append(
                Group(
                    "text",
                    f"label id {marker_id}",
                    texts=[
                        Text(x0 + quiet, yb + 3.0, LABEL_FONT_MM, labels[marker_id]),
                        Text(x0 + quiet, yb + 4.5 + BAR_TICK_H_MM + 2.7, SMALL_FONT_MM, BAR_TEXT),
                    ],
                )
            )
        pages.append(Page(width, height, groups, title))
    return pages


def num(v: float, places: int = 8) -> str:
    """``v`` with at most ``places`` decimals and no trailing zeros, as SVG and PDF write lengths."""
    s = f"{v:.{places}f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s
