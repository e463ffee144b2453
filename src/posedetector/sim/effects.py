"""What a webcam adds to a perfect image: uneven lighting, optical blur, sensor noise, clutter.

All functions take a seeded ``numpy.random.Generator`` so every synthetic frame is reproducible.
Images are float32 in [0, 1] until :func:`to_uint8`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Effects:
    """Camera imperfections; the defaults look like a decent webcam in an office."""

    blur_sigma_px: float = 0.7
    noise_sigma: float = 0.012
    """Gaussian read noise, as a fraction of full scale."""
    shot_noise: float = 0.01
    """Signal-dependent noise: sigma = shot_noise * sqrt(value)."""
    lighting: float = 0.25
    """Strength of the smooth illumination gradient and vignette (0 = flat)."""
    clutter: bool = True

    @staticmethod
    def none() -> Effects:
        return Effects(0.0, 0.0, 0.0, 0.0, False)


def lighting_field(width: int, height: int, strength: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth gain in [1 - strength, 1]: a linear gradient in a random direction times a vignette."""
    if strength <= 0:
        return np.ones((height, width), np.float32)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    xn, yn = (xx - width / 2) / (width / 2), (yy - height / 2) / (height / 2)
    angle = rng.uniform(0, 2 * np.pi)
    grad = 0.5 + 0.5 * (np.cos(angle) * xn + np.sin(angle) * yn) / np.sqrt(2)
    vignette = 1.0 - 0.5 * (xn**2 + yn**2) / 2
    gain = 1.0 - strength * (1.0 - grad * vignette)
    return np.clip(gain, 1.0 - strength, 1.0).astype(np.float32)


def clutter_background(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A busy desk-like background: gradients, blobs, lines, text and edges, but no marker-like squares."""
    img = np.zeros((height, width), np.uint8)  # shapes are drawn in 8 bit (putText needs it)
    scale = min(width, height)
    for _ in range(int(rng.integers(12, 25))):
        kind = rng.integers(0, 4)
        colour = int(rng.uniform(15, 240))
        c = (int(rng.uniform(0, width)), int(rng.uniform(0, height)))
        if kind == 0:
            axes = (int(rng.uniform(0.02, 0.15) * scale), int(rng.uniform(0.02, 0.15) * scale))
            cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
        elif kind == 1:
            p2 = (int(rng.uniform(0, width)), int(rng.uniform(0, height)))
            cv2.line(img, c, p2, colour, int(rng.integers(1, 8)), cv2.LINE_AA)
        elif kind == 2:
            text = "".join(
                rng.choice(list("ABCDEFGHKMNPRSTUVWXYZ0123456789 "), size=int(rng.integers(4, 12)))
            )
            cv2.putText(
                img,
                text,
                c,
                cv2.FONT_HERSHEY_SIMPLEX,
                float(rng.uniform(0.5, 2.5)),
                colour,
                int(rng.integers(1, 4)),
                cv2.LINE_AA,
            )
        else:
            pts = np.array(
                [
                    [c[0] + rng.uniform(-1, 1) * 0.1 * scale, c[1] + rng.uniform(-1, 1) * 0.1 * scale]
                    for _ in range(3)
                ],
                np.int32,
            )
            cv2.fillPoly(img, [pts], colour, cv2.LINE_AA)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = rng.uniform(0.35, 0.65) + 0.15 * np.sin(xx / rng.uniform(60, 200) + rng.uniform(0, 6)) * np.cos(
        yy / rng.uniform(60, 200)
    )
    shapes = img.astype(np.float32) / 255.0
    out = np.where(img > 0, shapes, base)
    texture = cv2.GaussianBlur(rng.normal(0, 0.04, (height, width)).astype(np.float32), (0, 0), 3)
    return np.clip(out + texture, 0.0, 1.0).astype(np.float32)


def noise_sigma(img: np.ndarray, effects: Effects) -> np.ndarray:
    """Standard deviation of the sensor noise on a noise-free image ``img`` (full-scale units)."""
    return effects.noise_sigma + effects.shot_noise * np.sqrt(np.clip(img, 0, 1))


def apply_camera(
    radiance: np.ndarray, effects: Effects, rng: np.random.Generator, gain: np.ndarray | None = None
) -> np.ndarray:
    """Lighting, optical blur and noise applied to scene radiance; returns float32 in [0, 1]."""
    img = radiance if gain is None else radiance * gain
    if effects.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), effects.blur_sigma_px)
    if effects.noise_sigma > 0 or effects.shot_noise > 0:
        img = img + noise_sigma(img, effects) * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(img, 0.0, 1.0)


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
