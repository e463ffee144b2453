"""Marker images: the cells of a marker and its pixels at an exact size, written as PNG.

A marker is ``bits + 2`` cells wide: the code grid plus OpenCV's 1-cell black border. ``size_px`` is
the side of the black square's outer edge; the white quiet zone comes on top of it.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from posedetector.errors import InputError
from posedetector.markers.dictionaries import check_id, get_dictionary, info
from posedetector.tags.files import write_file

MAX_SIZE_PX = 10_000
"""The largest black square a PNG may have, px: 42 cm at 600 dpi, beyond any printer's sheet, and an
image of about 140 MB (gray, quiet zone included) while it is drawn."""


def check_quiet_zone(quiet_zone_cells: int) -> None:
    """Raise :class:`InputError` unless ``quiet_zone_cells`` is a whole number >= 0."""
    if int(quiet_zone_cells) != quiet_zone_cells or quiet_zone_cells < 0:
        raise InputError(f"quiet zone must be a whole number of cells >= 0, got {quiet_zone_cells}")


def check_size_px(size_px: int, flag: str = "--size-px") -> None:
    """Raise :class:`InputError` (naming ``flag``) unless ``size_px`` is at most :data:`MAX_SIZE_PX`."""
    if size_px > MAX_SIZE_PX:
        raise InputError(
            f"{flag} {size_px} is too large: a marker PNG is at most {MAX_SIZE_PX} px "
            f"({MAX_SIZE_PX / 600 * 25.4 / 10:.0f} cm at 600 dpi)"
        )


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
    check_size_px(size_px)
    if int(size_px) != size_px or size_px < cells:
        raise InputError(
            f"size {size_px} px is too small for {info(dictionary_name).name}: its marker is {cells} cells "
            f"wide (border included), so it needs at least {cells} px (best a multiple of {cells})"
        )
    check_quiet_zone(quiet_zone_cells)
    idx = _cell_index(int(size_px), cells)
    img = (bits[np.ix_(idx, idx)] * 255).astype(np.uint8)
    quiet = int(np.floor(quiet_zone_cells * size_px / cells + 0.5))
    return np.pad(img, quiet, constant_values=255)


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
    return write_file(Path(path), buf.tobytes())
