"""Temporal filtering of marker poses: the One Euro filter (Casiez et al., CHI 2012).

A low-pass filter whose cut-off rises with speed: a still marker's jitter is smoothed hard,
a moving marker is followed with little lag. Position (mm) and rotation (unit quaternion) are
filtered separately, per marker id; time comes from the frames' timestamps, so dropped frames
are handled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from posedetector.geometry.transforms import matrix_to_rvec, rvec_to_matrix
from posedetector.pose.single import MarkerPose


def _alpha(cutoff_hz: float, dt: float) -> float:
    tau = 1.0 / (2 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


class OneEuro:
    """One Euro filter on a vector. ``min_cutoff_hz`` sets the smoothing at rest, ``beta`` how fast
    the cut-off rises with speed (per unit of the signal per second)."""

    def __init__(self, min_cutoff_hz: float, beta: float, d_cutoff_hz: float = 1.0) -> None:
        self.min_cutoff_hz, self.beta, self.d_cutoff_hz = min_cutoff_hz, beta, d_cutoff_hz
        self._x: np.ndarray | None = None
        self._dx = 0.0
        self._t: float | None = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self._x is None or self._t is None or t <= self._t:
            self._x, self._t, self._dx = x.copy(), t, np.zeros_like(x)
            return x
        dt = t - self._t
        dx = (x - self._x) / dt
        a_d = _alpha(self.d_cutoff_hz, dt)
        self._dx = a_d * dx + (1 - a_d) * self._dx
        cutoff = self.min_cutoff_hz + self.beta * float(np.linalg.norm(self._dx))
        a = _alpha(cutoff, dt)
        self._x = a * x + (1 - a) * self._x
        self._t = t
        return self._x.copy()


def _quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix → unit quaternion (w, x, y, z)."""
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


@dataclass(frozen=True)
class FilterSettings:
    """One Euro filter parameters; the defaults suit 30 fps streams (docs/benchmarks.md)."""

    min_cutoff_hz: float = 0.7
    beta_per_mm_s: float = 0.05
    """Cut-off increase (Hz) per mm/s of marker speed."""
    rot_min_cutoff_hz: float = 0.7
    rot_beta: float = 30.0
    """Cut-off increase (Hz) per unit/s of quaternion change (1 unit/s ≈ 115°/s): 0.4° of lag at 30°/s."""
    forget_after_s: float = 0.5
    """A marker unseen this long starts afresh."""


class PoseFilter:
    """Filters each marker id's pose over a stream."""

    def __init__(self, settings: FilterSettings | None = None) -> None:
        self.settings = settings or FilterSettings()
        self._pos: dict[int, OneEuro] = {}
        self._rot: dict[int, OneEuro] = {}
        self._q: dict[int, np.ndarray] = {}
        self._seen: dict[int, float] = {}

    def __call__(self, poses: list[MarkerPose], t: float) -> list[MarkerPose]:
        s = self.settings
        out = []
        for p in poses:
            i = p.marker_id
            if i not in self._pos or t - self._seen.get(i, -1e9) > s.forget_after_s:
                self._pos[i] = OneEuro(s.min_cutoff_hz, s.beta_per_mm_s)
                self._rot[i] = OneEuro(s.rot_min_cutoff_hz, s.rot_beta)
                self._q.pop(i, None)
            self._seen[i] = t
            q = _quat(rvec_to_matrix(p.rvec))
            prev = self._q.get(i)
            if prev is not None and float(q @ prev) < 0:
                q = -q  # q and -q are the same rotation: stay on one hemisphere
            qf = self._rot[i](q, t)
            qf /= np.linalg.norm(qf)
            self._q[i] = qf
            tf = self._pos[i](p.tvec_mm, t)
            out.append(replace(p, rvec=matrix_to_rvec(_quat_to_matrix(qf)), tvec_mm=tf))
        return out
