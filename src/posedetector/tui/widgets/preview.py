"""The live preview: camera frames drawn inside the terminal with half-block characters.

Each cell is ``▀`` with the foreground colour of the upper pixel and the background colour of the lower
one, so a 40 x 15 cell widget shows 40 x 30 pixels (terminal cells are about twice as tall as wide, so
the pixels come out square). Colours are truecolor, quantized to 4 bits per channel so that a small
cache of :class:`~rich.style.Style` objects covers every cell; on a 256- or 16-colour terminal Rich
maps them down. :func:`make_picture` runs in the capture worker (downscaling, quantizing and building
the strips there keeps the UI thread free); the widget only places the strips.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field

import cv2
import numpy as np
from rich.color import Color
from rich.segment import Segment
from rich.style import Style
from textual import events
from textual.strip import Strip
from textual.widget import Widget

HALF_BLOCK = "\u2580"
_MAX_STYLES = 65536
_styles: dict[int, Style] = {}


def _style(key: int) -> Style:
    """The style for a (top, bottom) colour pair packed as ``top << 24 | bottom``."""
    style = _styles.get(key)
    if style is None:
        if len(_styles) >= _MAX_STYLES:
            _styles.clear()
        top, bottom = key >> 24, key & 0xFFFFFF
        style = Style.from_color(
            Color.from_rgb(top >> 16, (top >> 8) & 0xFF, top & 0xFF),
            Color.from_rgb(bottom >> 16, (bottom >> 8) & 0xFF, bottom & 0xFF),
        )
        _styles[key] = style
    return style


def fit_cells(width_px: int, height_px: int, cols: int, rows: int) -> tuple[int, int]:
    """The largest (cols, rows) that shows a ``width_px`` x ``height_px`` image undistorted in the area."""
    if width_px <= 0 or height_px <= 0 or cols <= 0 or rows <= 0:
        return 0, 0
    scale = min(cols / width_px, 2 * rows / height_px)
    return max(1, min(cols, round(width_px * scale))), max(1, min(rows, round(height_px * scale / 2)))


BGR = tuple[int, int, int]


@dataclass
class Overlay:
    """Lines, dots and text to draw over a frame, in the frame's pixel coordinates.

    They are drawn after downscaling, one preview pixel wide, and the text as real characters: lines
    drawn on a 640 px frame would vanish in a preview 40 cells wide.
    """

    lines: list[tuple[np.ndarray, BGR, bool]] = field(default_factory=list)
    """(points (N, 2), colour, closed)."""
    dots: list[tuple[float, float, BGR]] = field(default_factory=list)
    labels: list[tuple[float, float, str]] = field(default_factory=list)
    """(x, y, text): the text starts in the column of (x, y), on the cell row just above it."""


@dataclass(frozen=True)
class Picture:
    """A frame as terminal cells: one :class:`Strip` per row, ``width`` x ``height`` cells."""

    strips: list[Strip]
    width: int
    height: int
    image_size: tuple[int, int]
    """Width and height in px of the image it was made from."""
    labels: tuple[tuple[int, int, str], ...] = ()
    """(column, row, text) in cells of the picture."""
    area: tuple[int, int] = (0, 0)
    """The (columns, rows) it was made to fit."""


LABEL_STYLE = Style(color="black", bgcolor="yellow", bold=True)


def _draw(small: np.ndarray, overlay: Overlay, sx: float, sy: float) -> None:
    scale = np.array([sx, sy])
    for points, colour, closed in overlay.lines:
        # Pixel centres sit at integer coordinates at both scales: map centre to centre.
        pts = (np.asarray(points, np.float64).reshape(-1, 2) + 0.5) * scale - 0.5
        if np.all(np.isfinite(pts)):
            cv2.polylines(small, [np.round(pts * 16).astype(np.int32)], closed, colour, 1, cv2.LINE_8, 4)
    for x, y, colour in overlay.dots:
        u, v = int(round((x + 0.5) * sx - 0.5)), int(round((y + 0.5) * sy - 0.5))
        if 0 <= u < small.shape[1] and 0 <= v < small.shape[0]:
            small[v, u] = colour


def make_picture(
    image: np.ndarray,
    cols: int,
    rows: int,
    interpolation: int = cv2.INTER_AREA,
    overlay: Overlay | None = None,
) -> Picture:
    """Downscale a BGR (or gray) image to fit ``cols`` x ``rows`` cells, draw ``overlay``, build the strips.

    ``INTER_AREA`` suits camera frames; ``INTER_NEAREST`` keeps a marker's cells crisp.
    """
    h, w = image.shape[:2]
    cw, ch = fit_cells(w, h, cols, rows)
    if cw == 0:
        return Picture([], 0, 0, (w, h), area=(cols, rows))
    small = cv2.resize(image, (cw, 2 * ch), interpolation=interpolation)
    if small.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    labels: list[tuple[int, int, str]] = []
    if overlay is not None:
        sx, sy = cw / w, 2 * ch / h
        _draw(small, overlay, sx, sy)
        for x, y, text in overlay.labels:
            col, row = int(x * sx), max(0, int(y * sy / 2) - 1)
            if 0 <= row < ch and 0 <= col < cw:
                labels.append((min(col, max(0, cw - len(text))), row, text[:cw]))
    q = (small & 0xF0) | 0x08  # 4 bits per channel, centred in each bin
    b, g, r = (q[..., i].astype(np.int64) for i in range(3))
    packed = (r << 16) | (g << 8) | b
    keys = (packed[0::2] << 24) | packed[1::2]
    strips = []
    for row in keys:
        # One segment per run of equal cells keeps the strips (and the terminal output) short.
        starts = np.flatnonzero(np.concatenate(([True], row[1:] != row[:-1])))
        ends = np.append(starts[1:], cw)
        values = row[starts].tolist()
        segments = [
            Segment(HALF_BLOCK * int(e - s), _style(v)) for s, e, v in zip(starts, ends, values, strict=True)
        ]
        strips.append(Strip(segments, cw))
    for col, row, text in labels:
        s = strips[row]
        strips[row] = Strip.join(
            [s.crop(0, col), Strip([Segment(text, LABEL_STYLE)]), s.crop(col + len(text), cw)]
        )
    return Picture(strips, cw, ch, (w, h), tuple(labels), (cols, rows))


class Preview(Widget):
    """Shows the latest :class:`Picture`, centred, or a message while there is none."""

    DEFAULT_CSS = """
    Preview {
        width: 1fr;
        height: 1fr;
        min-width: 16;
        min-height: 6;
    }
    """

    def __init__(
        self, message: str = "No picture yet", *, id: str | None = None, classes: str | None = None
    ) -> None:
        super().__init__(id=id, classes=classes)
        self._picture: Picture | None = None
        self._image: np.ndarray | None = None
        self._interpolation = cv2.INTER_AREA
        self._overlay: Overlay | None = None
        self._base_style: Style | None = None
        self._message = message
        self.cells: tuple[int, int] = (40, 15)
        """Size in cells, updated on resize; the capture worker reads it to downscale frames."""
        self.frames_shown = 0

    @property
    def picture(self) -> Picture | None:
        return self._picture

    @property
    def message(self) -> str:
        return self._message

    def show(self, picture: Picture, image: np.ndarray | None = None, overlay: Overlay | None = None) -> None:
        """Display a picture made by the worker (``image``, ``overlay``: its sources, to refit on resize)."""
        if image is not None and picture.area != self.cells:
            # Made for the size before a resize the worker had not seen yet.
            picture = make_picture(image, *self.cells, overlay=overlay)
        self._picture = picture
        self._image = image
        self._overlay = overlay
        self._interpolation = cv2.INTER_AREA
        self.frames_shown += 1
        self.refresh()

    def show_image(self, image: np.ndarray, interpolation: int = cv2.INTER_AREA) -> None:
        """Display an image, downscaling it here (for still images; live frames use :meth:`show`)."""
        self.show(make_picture(image, *self.cells, interpolation), image)
        self._interpolation = interpolation

    def clear(self, message: str) -> None:
        """Drop the picture and show ``message`` instead."""
        self._picture = None
        self._image = None
        self._overlay = None
        self._message = message
        self.refresh()

    def set_message(self, message: str) -> None:
        """The text shown when there is no picture."""
        self._message = message
        if self._picture is None:
            self.refresh()

    def on_resize(self, event: events.Resize) -> None:
        # The event's size is the widget's outer one; the picture goes inside the border.
        self.cells = (self.size.width, self.size.height)
        if self._image is not None:
            self._picture = make_picture(self._image, *self.cells, self._interpolation, self._overlay)
            self.refresh()  # the lines drawn for the new size may have used the old picture

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._base_style = None

    def render_line(self, y: int) -> Strip:
        width, height = self.size
        # Looking the style up costs more than drawing a row: once per style change, not per row.
        base = self._base_style
        if base is None:
            base = self._base_style = self.rich_style
        pic = self._picture
        if pic is None or not pic.strips:
            lines = textwrap.wrap(self._message, max(1, width - 2)) or [""]
            top = max(0, (height - len(lines)) // 2)
            if top <= y < top + len(lines):
                return Strip([Segment(lines[y - top].center(width), base)], width)
            return Strip.blank(width, base)
        top = max(0, (height - pic.height) // 2)
        if not top <= y < top + pic.height:
            return Strip.blank(width, base)
        strip = pic.strips[y - top]
        if pic.width >= width:
            return strip.crop(0, width)
        left = (width - pic.width) // 2
        right = width - pic.width - left
        return Strip([Segment(" " * left, base), *strip, Segment(" " * right, base)], width)
