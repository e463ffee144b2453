"""The calibration core's coverage (ROS-style X / Y / Size / Skew bars, the image grid) as Rich text."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rich.text import Text

from posedetector.calibration.coverage import Bar

FULL, EMPTY = "█", "░"


def bars_text(bars: Sequence[Bar], width: int = 10) -> Text:
    """One line per bar: ``X    ██████░░░░ 0.52``; green once the bar reaches its target.

    The number is the range covered (as in ``posedetector capture``); the bar is that range against
    ROS ``camera_calibration``'s target for it.
    """
    text = Text(no_wrap=True, overflow="crop")
    for i, bar in enumerate(bars):
        n = min(width, int(bar.progress * width + 1e-9))  # full only once the target is reached
        done = bar.progress >= 1.0
        text.append(f"{bar.name:<5}", "bold")
        text.append(FULL * n, "green" if done else "yellow")
        text.append(EMPTY * (width - n), "dim")
        text.append(f" {bar.hi - bar.lo:.2f}")
        if i < len(bars) - 1:
            text.append("\n")
    return text


def _cell(count: int) -> tuple[str, str]:
    if count == 0:
        return "·", "red"
    if count >= 10:
        return "+", "bold green"
    return str(count), "green" if count >= 3 else "yellow"


def grid_text(counts: np.ndarray) -> Text:
    """How many kept views reached each part of the image (``·`` none, ``+`` ten or more), boxed."""
    cols = counts.shape[1]
    text = Text(no_wrap=True, overflow="crop")
    text.append("┌" + "─" * cols + "┐\n", "dim")
    for row in counts:
        text.append("│", "dim")
        for value in row:
            char, style = _cell(int(value))
            text.append(char, style)
        text.append("│\n", "dim")
    text.append("└" + "─" * cols + "┘", "dim")
    return text
