"""Per-axis servo calibration: angle (deg) ↔ pulse width (µs), direction and soft limits.

Angles: pan positive turns the camera right, tilt positive turns it up (the camera's x right,
y down axes at home). An axis maps −90°, 0°, +90° to ``us_min``, ``us_centre``, ``us_max``
(piecewise linear, so an off-centre servo is calibrated by three numbers); ``invert`` mirrors
the angle first, for a servo mounted the other way round. Soft limits bound the angle, and
every pulse a driver sends goes through :meth:`AxisCalibration.deg_to_us`, so no caller can
command a pulse outside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from posedetector.pantilt.errors import PanTiltConfigError

PULSE_SANE_US = (400.0, 2700.0)
"""No hobby servo takes pulses outside this; calibrations beyond it are typos."""
PULSE_STEP_MAX_US = 1.0
"""The coarsest pulse step of any protocol (the line protocol's whole µs): the soft limits must span at
least this much pulse, so a step always lies within them."""


@dataclass(frozen=True)
class AxisCalibration:
    """One axis: controller channel, µs at −90/0/+90° (min/centre/max), invert, soft limits and home (deg)."""

    channel: int
    us_min: float = 1000.0
    us_centre: float = 1500.0
    us_max: float = 2000.0
    invert: bool = False
    min_deg: float = -90.0
    max_deg: float = 90.0
    home_deg: float = 0.0
    name: str = "axis"

    def __post_init__(self) -> None:
        where = f"{self.name} axis"
        if not 0 <= self.channel <= 23:
            raise PanTiltConfigError(f"{where}: channel {self.channel} is out of range (0..23)")
        lo, hi = PULSE_SANE_US
        if not (lo <= self.us_min < self.us_centre < self.us_max <= hi):
            raise PanTiltConfigError(
                f"{where}: pulses must satisfy {lo:g} <= min < centre < max <= {hi:g} µs, got "
                f"{self.us_min:g}, {self.us_centre:g}, {self.us_max:g}"
            )
        if not (-90.0 <= self.min_deg < self.max_deg <= 90.0):
            raise PanTiltConfigError(
                f"{where}: soft limits must satisfy -90 <= min < max <= 90 deg, got "
                f"{self.min_deg:g}, {self.max_deg:g}"
            )
        if not self.min_deg <= self.home_deg <= self.max_deg:
            raise PanTiltConfigError(
                f"{where}: home {self.home_deg:g} deg is outside the soft limits "
                f"{self.min_deg:g}..{self.max_deg:g} deg"
            )
        lo_us, hi_us = self.pulse_range_us
        if hi_us - lo_us < PULSE_STEP_MAX_US:
            raise PanTiltConfigError(
                f"{where}: the soft limits {self.min_deg:g}..{self.max_deg:g} deg allow only "
                f"{lo_us:.2f}..{hi_us:.2f} µs, less than one {PULSE_STEP_MAX_US:g} µs pulse step"
            )

    def clamp_deg(self, deg: float) -> float:
        """The angle inside the soft limits (deg); NaN is refused rather than guessed."""
        if math.isnan(deg):
            raise ValueError(f"{self.name}: angle is NaN")
        return min(max(float(deg), self.min_deg), self.max_deg)

    def _raw_us(self, deg: float) -> float:
        s = -deg if self.invert else deg
        if s >= 0:
            return self.us_centre + s / 90.0 * (self.us_max - self.us_centre)
        return self.us_centre + s / 90.0 * (self.us_centre - self.us_min)

    @property
    def pulse_range_us(self) -> tuple[float, float]:
        """(lowest, highest) pulse in µs the soft limits allow."""
        a, b = self._raw_us(self.min_deg), self._raw_us(self.max_deg)
        return min(a, b), max(a, b)

    def deg_to_us(self, deg: float, quantum_us: float = 0.0) -> float:
        """Pulse in µs for an angle (deg), clamped to the soft limits; rounded to ``quantum_us`` inwards.

        For any float but NaN (±inf included) the pulse is finite and within :attr:`pulse_range_us`
        (``quantum_us`` up to :data:`PULSE_STEP_MAX_US`); NaN raises ValueError.
        """
        us = self._raw_us(self.clamp_deg(deg))
        lo, hi = self.pulse_range_us
        if quantum_us > 0:
            us = round(us / quantum_us) * quantum_us
            # Rounding may step just past a limit: step back inside.
            lo_q, hi_q = math.ceil(lo / quantum_us) * quantum_us, math.floor(hi / quantum_us) * quantum_us
            return min(max(us, lo_q), hi_q)
        return min(max(us, lo), hi)

    def us_to_deg(self, us: float) -> float:
        """Angle in deg of a pulse in µs (the inverse of :meth:`deg_to_us`, not clamped)."""
        if us >= self.us_centre:
            s = (us - self.us_centre) / (self.us_max - self.us_centre) * 90.0
        else:
            s = (us - self.us_centre) / (self.us_centre - self.us_min) * 90.0
        return -s if self.invert else s

    @property
    def us_per_deg(self) -> float:
        """Mean slope in µs/deg, to turn rate limits in deg/s into the device's µs/s."""
        return (self.us_max - self.us_min) / 180.0

    @staticmethod
    def parse_pulses(text: str, what: str) -> tuple[float, float, float]:
        """``MIN,CENTRE,MAX`` in µs (as on the command line)."""
        try:
            a, b, c = (float(x) for x in text.split(","))
        except ValueError:
            raise PanTiltConfigError(
                f"bad {what} {text!r}: expected MIN,CENTRE,MAX in µs, like 1000,1500,2000"
            ) from None
        return a, b, c

    @staticmethod
    def parse_limits(text: str, what: str) -> tuple[float, float]:
        """``MIN,MAX`` in deg (as on the command line)."""
        try:
            a, b = (float(x) for x in text.split(","))
        except ValueError:
            raise PanTiltConfigError(
                f"bad {what} {text!r}: expected MIN,MAX in deg, like --pan-limits=-60,60"
            ) from None
        return a, b


def default_pan() -> AxisCalibration:
    return AxisCalibration(channel=0, name="pan")


def default_tilt() -> AxisCalibration:
    return AxisCalibration(channel=1, name="tilt")


@dataclass(frozen=True)
class MotionLimits:
    """Slew limits of the commanded angle: rate (deg/s), acceleration (deg/s²); 0 means unlimited."""

    rate_dps: float = 90.0
    accel_dps2: float = 400.0

    def __post_init__(self) -> None:
        if (
            self.rate_dps < 0
            or self.accel_dps2 < 0
            or not all(math.isfinite(v) for v in (self.rate_dps, self.accel_dps2))
        ):
            raise PanTiltConfigError(
                f"rate and acceleration limits must be finite and >= 0, got {self.rate_dps:g} deg/s, "
                f"{self.accel_dps2:g} deg/s²"
            )
