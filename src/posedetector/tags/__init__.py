"""Print-ready marker images (PNG) and sheets (SVG, PDF) at an exact physical size.

``marker_mm`` / ``size_px`` is always the side of the black square's outer edge (a pose estimator's
"marker length"); the white quiet zone comes on top. Every file is written atomically.

- :mod:`.images`: a marker's cells and pixels, PNG files.
- :mod:`.layout`: sheets laid out in mm (tiles, labels, scale bar, paper sizes).
- :mod:`.svg`, :mod:`.pdf`: the sheet writers.
- :mod:`.formats`: :func:`generate` writes every requested format for a set of ids.
"""

from posedetector.tags.formats import FORMATS, generate, parse_formats
from posedetector.tags.images import MAX_SIZE_PX, check_size_px, marker_bits, marker_image, write_png
from posedetector.tags.layout import PAPER_MM, Group, Page, Rect, Text, layout_sheet, marker_label
from posedetector.tags.pdf import pdf_bytes, write_pdf_sheet
from posedetector.tags.svg import svg_page_paths, write_svg_sheet

__all__ = [
    "FORMATS",
    "MAX_SIZE_PX",
    "PAPER_MM",
    "Group",
    "Page",
    "Rect",
    "Text",
    "check_size_px",
    "generate",
    "layout_sheet",
    "marker_bits",
    "marker_image",
    "marker_label",
    "parse_formats",
    "pdf_bytes",
    "svg_page_paths",
    "write_pdf_sheet",
    "write_png",
    "write_svg_sheet",
]
