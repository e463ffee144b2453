"""A column chart as Rich text (eighth-block characters): per-view calibration errors at a glance."""

from __future__ import annotations

import math
from collections.abc import Sequence

from rich.text import Text

EIGHTHS = " ▁▂▃▄▅▆▇█"


def nice_top(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k at or above ``value`` (a readable top for the axis)."""
    if not value > 0 or not math.isfinite(value):
        return 1.0
    base = 10.0 ** math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * base >= value * (1 - 1e-9):
            return m * base
    return 10.0 * base


def column_chart(
    values: Sequence[float],
    height: int = 4,
    width: int = 60,
    styles: Sequence[str] | None = None,
    unit: str = "",
) -> Text:
    """``height`` lines of columns, one per value (up to 3 characters wide each), with a y axis on the left.

    ``styles`` colours each column (e.g. red for outliers). More values than fit are shown as the worst of
    each group of neighbours, so an outlier is never hidden.
    """
    vals = [float(v) if math.isfinite(v) else 0.0 for v in values]
    top = nice_top(max(vals, default=0.0))
    label_top, label_zero = f"{top:g}{unit}", f"0{unit}"
    axis_w = max(len(label_top), len(label_zero)) + 1
    room = max(1, width - axis_w - 1)
    cols_styles = list(styles) if styles is not None else ["green"] * len(vals)
    if len(vals) > room:  # group neighbours, keep the worst of each group
        size = math.ceil(len(vals) / room)
        grouped, grouped_styles = [], []
        for i in range(0, len(vals), size):
            chunk = vals[i : i + size]
            j = i + max(range(len(chunk)), key=chunk.__getitem__)
            grouped.append(vals[j])
            grouped_styles.append(cols_styles[j])
        vals, cols_styles = grouped, grouped_styles
    col_w = max(1, min(3, room // max(1, len(vals))))
    gap = 1 if col_w > 1 else 0
    bar_w = col_w - gap
    levels = [round(v / top * height * 8) for v in vals]
    text = Text(no_wrap=True, overflow="crop")
    for row in range(height):
        floor = (height - 1 - row) * 8  # eighths below this row
        label = label_top if row == 0 else (label_zero if row == height - 1 else "")
        text.append(f"{label:>{axis_w - 1}} ┤" if label else " " * (axis_w - 1) + " │", "dim")
        for level, style in zip(levels, cols_styles, strict=True):
            part = min(8, max(0, level - floor))
            # A value above zero always shows at least a sliver on the bottom row.
            if row == height - 1 and part == 0 and level > 0:
                part = 1
            text.append(EIGHTHS[part] * bar_w, style)
            text.append(" " * gap)
        if row < height - 1:
            text.append("\n")
    return text
