"""Print-ready marker images (PNG) and sheets (SVG, PDF) at an exact physical size.

Conventions used throughout:

* A marker is ``bits + 2`` cells wide: the code grid plus OpenCV's 1-cell black border.
* ``size_px`` / ``marker_mm`` is always the side of the **black square's outer edge**, i.e. the
  length a pose estimator needs as "marker length". The white quiet zone comes on top of it.
* Sheets are laid out in mm with y pointing down (as in SVG); the PDF writer converts to points
  (1 pt = 1/72 in = 25.4/72 mm) with y pointing up.
* Every file is written atomically: a temp file in the same folder, then ``os.replace``.

SVG sheets that need more than one page are written as ``<stem>_p1.svg``, ``<stem>_p2.svg``...;
a single page is written to the path given. A PDF sheet is always one file with one page per sheet.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import cv2
import numpy as np

from posedetector import __version__
from posedetector.errors import InputError
from posedetector.io.files import replace_atomically
from posedetector.markers.dictionaries import check_id, get_dictionary, info

PAPER_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}
FORMATS: tuple[str, ...] = ("png", "svg", "pdf")
PT_PER_MM = 72.0 / 25.4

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


# --------------------------------------------------------------------------- raster


def marker_bits(dictionary_name: str, marker_id: int) -> np.ndarray:
    """The marker as a ``(bits+2, bits+2)`` uint8 grid of cells, 1 = white, incl. the black border."""
    d = info(dictionary_name)
    check_id(d.name, marker_id)
    dictionary = get_dictionary(d.name)
    code = cv2.aruco.Dictionary.getBitsFromByteList(dictionary.bytesList[marker_id : marker_id + 1], d.bits)
    grid = np.zeros((d.bits + 2, d.bits + 2), np.uint8)
    grid[1:-1, 1:-1] = code
    return grid


def _cell_index(size_px: int, cells: int) -> np.ndarray:
    """Cell index of each of ``size_px`` pixels (nearest-neighbour: cell edges at round(i * size / cells))."""
    edges = np.floor(np.arange(cells + 1) * size_px / cells + 0.5).astype(np.int64)
    return np.searchsorted(edges, np.arange(size_px), side="right") - 1


def marker_image(
    dictionary_name: str, marker_id: int, size_px: int = 400, quiet_zone_cells: int = 1
) -> np.ndarray:
    """Gray uint8 image of the marker whose black square is ``size_px`` px wide, plus a white quiet zone.

    The quiet zone is ``quiet_zone_cells`` cells (one cell = ``size_px / (bits+2)`` px, rounded) on each
    side, so the image side is ``size_px + 2 * quiet zone``. When ``size_px`` is not a multiple of the
    cell count, cells differ by at most 1 px (nearest-neighbour, edges stay crisp).
    """
    bits = marker_bits(dictionary_name, marker_id)
    cells = bits.shape[0]
    if int(size_px) != size_px or size_px < cells:
        raise InputError(
            f"size {size_px} px is too small for {info(dictionary_name).name}: its marker is {cells} cells "
            f"wide (border included), so it needs at least {cells} px (best a multiple of {cells})"
        )
    if int(quiet_zone_cells) != quiet_zone_cells or quiet_zone_cells < 0:
        raise InputError(f"quiet zone must be a whole number of cells >= 0, got {quiet_zone_cells}")
    idx = _cell_index(int(size_px), cells)
    img = (bits[np.ix_(idx, idx)] * 255).astype(np.uint8)
    quiet = int(np.floor(quiet_zone_cells * size_px / cells + 0.5))
    return np.pad(img, quiet, constant_values=255)


def _atomic_write(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temp file in the same folder and ``os.replace``."""
    try:
        return replace_atomically(path, data)  # mode 0666 less the umask
    except OSError as e:
        raise InputError(f"cannot write {path}: {e.strerror or e}") from None


def write_png(
    path: str | os.PathLike[str],
    dictionary_name: str,
    marker_id: int,
    size_px: int = 400,
    quiet_zone_cells: int = 1,
) -> Path:
    """Write :func:`marker_image` as a PNG (atomically); returns the path."""
    img = marker_image(dictionary_name, marker_id, size_px, quiet_zone_cells)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes a gray uint8 image
        raise InputError(f"could not encode PNG for {path}")
    return _atomic_write(Path(path), buf.tobytes())


# --------------------------------------------------------------------------- sheet layout (mm, y down)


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


def _check_positive(marker_mm: float) -> None:
    if not marker_mm > 0 or not np.isfinite(marker_mm):
        raise InputError(f"marker size must be a positive number of mm, got {marker_mm}")


def _paper(paper: str) -> tuple[float, float]:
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
    _check_positive(marker_mm)
    if int(quiet_zone_cells) != quiet_zone_cells or quiet_zone_cells < 0:
        raise InputError(f"quiet zone must be a whole number of cells >= 0, got {quiet_zone_cells}")
    ids = [check_id(d.name, int(i)) for i in ids]
    if not ids:
        raise InputError("no marker ids to lay out")
    width, height = _paper(paper)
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


def _num(v: float, places: int = 8) -> str:
    s = f"{v:.{places}f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


# --------------------------------------------------------------------------- SVG


def _svg_page(page: Page) -> bytes:
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_num(page.width_mm)}mm" '
        f'height="{_num(page.height_mm)}mm" viewBox="0 0 {_num(page.width_mm)} {_num(page.height_mm)}">',
        f"<title>{escape(page.title)}</title>",
        f'<rect class="page" x="0" y="0" width="{_num(page.width_mm)}" height="{_num(page.height_mm)}" '
        'fill="#ffffff"/>',
    ]
    for g in page.groups:
        out.append(
            f'<g class="{g.kind}" data-name={quoteattr(g.name)} fill="#000000" shape-rendering="crispEdges" '
            'font-family="Helvetica, Arial, sans-serif">'
        )
        out += [
            f'<rect x="{_num(r.x)}" y="{_num(r.y)}" width="{_num(r.w)}" height="{_num(r.h)}"/>'
            for r in g.rects
        ]
        out += [
            f'<text x="{_num(t.x)}" y="{_num(t.y)}" font-size="{_num(t.size)}" xml:space="preserve" '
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
    return [_atomic_write(p, _svg_page(page)) for p, page in zip(paths, pages, strict=True)]


# --------------------------------------------------------------------------- PDF


def _pdf_string(text: str) -> bytes:
    raw = text.encode("cp1252", errors="replace")  # WinAnsiEncoding
    return b"(" + raw.replace(b"\\", b"\\\\").replace(b"(", b"\\(").replace(b")", b"\\)") + b")"


def _pdf_content(page: Page) -> bytes:
    """Content stream in pt, y up: ``x y w h re`` per rectangle, one ``f`` per group, Helvetica text."""
    h_pt = page.height_mm * PT_PER_MM
    lines = ["0 g"]
    for g in page.groups:
        for r in g.rects:
            x, y = r.x * PT_PER_MM, h_pt - (r.y + r.h) * PT_PER_MM
            lines.append(f"{_num(x)} {_num(y)} {_num(r.w * PT_PER_MM)} {_num(r.h * PT_PER_MM)} re")
        if g.rects:
            lines.append("f")
    out = ("\n".join(lines) + "\n").encode("ascii")
    for g in page.groups:
        for t in g.texts:
            pos = f"BT /F1 {_num(t.size * PT_PER_MM, 4)} Tf {_num(t.x * PT_PER_MM, 4)} "
            pos += f"{_num(h_pt - t.y * PT_PER_MM, 4)} Td "
            out += pos.encode("ascii") + _pdf_string(t.text) + b" Tj ET\n"
    return out


def pdf_bytes(pages: Sequence[Page], title: str = "posedetector markers") -> bytes:
    """A minimal PDF 1.4: one page per :class:`Page`, MediaBox in pt, standard Helvetica (not embedded)."""
    # Object numbers: 1 catalog, 2 page tree, 3 font, 4 info, then (page, content) pairs.
    page_nums = [5 + 2 * i for i in range(len(pages))]
    objs: list[bytes] = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [" + " ".join(f"{n} 0 R" for n in page_nums).encode() + b"] /Count "
        + str(len(pages)).encode() + b" >>",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
        b"<< /Title " + _pdf_string(title)
        + b" /Producer " + _pdf_string(f"posedetector {__version__}") + b" >>",
    ]  # fmt: skip
    for n, page in zip(page_nums, pages, strict=True):
        box = f"[0 0 {_num(page.width_mm * PT_PER_MM, 6)} {_num(page.height_mm * PT_PER_MM, 6)}]"
        objs.append(
            f"<< /Type /Page /Parent 2 0 R /MediaBox {box} /Resources << /Font << /F1 3 0 R >> >> "
            f"/Contents {n + 1} 0 R >>".encode()
        )
        data = zlib.compress(_pdf_content(page), 9)
        objs.append(
            f"<< /Length {len(data)} /Filter /FlateDecode >>\nstream\n".encode() + data + b"\nendstream"
        )
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for num, body in enumerate(objs, 1):
        offsets.append(len(out))
        out += f"{num} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objs) + 1}\n0000000000 65535 f \n".encode()
    out += b"".join(f"{off:010d} 00000 n \n".encode() for off in offsets)
    out += f"trailer\n<< /Size {len(objs) + 1} /Root 1 0 R /Info 4 0 R >>\n".encode()
    out += f"startxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


def write_pdf_sheet(
    path: str | os.PathLike[str],
    dictionary_name: str,
    ids: Sequence[int],
    marker_mm: float,
    paper: str = "a4",
    quiet_zone_cells: int = 1,
) -> Path:
    """Write a (multi-page) PDF sheet; the black square is exactly ``marker_mm`` (= mm * 72/25.4 pt)."""
    pages = layout_sheet(dictionary_name, ids, marker_mm, paper, quiet_zone_cells)
    title = f"{info(dictionary_name).name} markers, {marker_mm:g} mm"
    return _atomic_write(Path(path), pdf_bytes(pages, title))


# --------------------------------------------------------------------------- all together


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
    _check_positive(marker_mm)
    _paper(paper)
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
