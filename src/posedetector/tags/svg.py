"""SVG marker sheets in mm units: at 100 % the black square is exactly ``marker_mm``.

A sheet that needs more than one page is written as ``<stem>_p1.svg``, ``<stem>_p2.svg``...; a single
page is written to the path given.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from posedetector.tags.files import write_file
from posedetector.tags.layout import Page, layout_sheet, num


def _svg_page(page: Page) -> bytes:
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{num(page.width_mm)}mm" '
        f'height="{num(page.height_mm)}mm" viewBox="0 0 {num(page.width_mm)} {num(page.height_mm)}">',
        f"<title>{escape(page.title)}</title>",
        f'<rect class="page" x="0" y="0" width="{num(page.width_mm)}" height="{num(page.height_mm)}" '
        'fill="#ffffff"/>',
    ]
    for g in page.groups:
        out.append(
            f'<g class="{g.kind}" data-name={quoteattr(g.name)} fill="#000000" shape-rendering="crispEdges" '
            'font-family="Helvetica, Arial, sans-serif">'
        )
        out += [
            f'<rect x="{num(r.x)}" y="{num(r.y)}" width="{num(r.w)}" height="{num(r.h)}"/>' for r in g.rects
        ]
        out += [
            f'<text x="{num(t.x)}" y="{num(t.y)}" font-size="{num(t.size)}" xml:space="preserve" '
            f'style="white-space:pre">{escape(t.text)}</text>'
            for t in g.texts
        ]
        out.append("</g>")
    out.append("</svg>\n")
    return "\n".join(out).encode("utf-8")


def svg_page_paths(path: str | os.PathLike[str], pages: int) -> list[Path]:
    """SVG sheet file names: ``path`` itself for one page, else ``<stem>_p1.svg``, ``<stem>_p2.svg``..."""
    path = Path(path)
    if pages == 1:
        return [path]
    return [path.with_name(f"{path.stem}_p{i}{path.suffix or '.svg'}") for i in range(1, pages + 1)]


def write_svg_sheet(
    path: str | os.PathLike[str],
    dictionary_name: str,
    ids: Sequence[int],
    marker_mm: float,
    paper: str = "a4",
    quiet_zone_cells: int = 1,
) -> list[Path]:
    """Write SVG page(s) in mm units (black square exactly ``marker_mm`` at 100 %); returns the paths."""
    pages = layout_sheet(dictionary_name, ids, marker_mm, paper, quiet_zone_cells)
    paths = svg_page_paths(path, len(pages))
    return [write_file(p, _svg_page(page)) for p, page in zip(paths, pages, strict=True)]
