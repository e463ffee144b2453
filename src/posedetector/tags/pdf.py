"""PDF marker sheets: one file, one page per sheet, lengths in pt (1 pt = 1/72 in = 25.4/72 mm), y up."""

from __future__ import annotations

import os
import zlib
from collections.abc import Sequence
from pathlib import Path

from posedetector import __version__
from posedetector.markers.dictionaries import info
from posedetector.tags.files import write_file
from posedetector.tags.layout import Page, layout_sheet, num

PT_PER_MM = 72.0 / 25.4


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
            lines.append(f"{num(x)} {num(y)} {num(r.w * PT_PER_MM)} {num(r.h * PT_PER_MM)} re")
        if g.rects:
            lines.append("f")
    out = ("\n".join(lines) + "\n").encode("ascii")
    for g in page.groups:
        for t in g.texts:
            pos = f"BT /F1 {num(t.size * PT_PER_MM, 4)} Tf {num(t.x * PT_PER_MM, 4)} "
            pos += f"{num(h_pt - t.y * PT_PER_MM, 4)} Td "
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
        box = f"[0 0 {num(page.width_mm * PT_PER_MM, 6)} {num(page.height_mm * PT_PER_MM, 6)}]"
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
    for obj_num, body in enumerate(objs, 1):
        offsets.append(len(out))
        out += f"{obj_num} 0 obj\n".encode() + body + b"\nendobj\n"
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
    return write_file(Path(path), pdf_bytes(pages, title))
