"""Units and frames: steps <-> rad, mm <-> m, geographic <-> model frame about home.

The model frame (the source's WCS) has x North, y West, z Up, lengths in mm and
velocities in mm/s. Angles are in *steps*: a full turn is ``W360 = 4096`` steps
(the source's "12^12" is a typo for 2^12). Yaw ``Bz`` is measured from North,
positive counter-clockwise (towards West), normalised to (-W360/2, W360/2].
Headings on the wire are the same angle in radians, normalised to (-pi, pi].

Geographic positions are converted with an equirectangular projection about
home, Earth radius ``EARTH_RADIUS_M``, cos(latitude) taken at home; everything
is computed relative to home so no absolute latitude is ever carried in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "HOME_ALTITUDE_M",
    "W360",
    "RAD_PER_STEP",
    "EARTH_RADIUS_M",
    "steps_to_rad",
    "rad_to_steps",
    "normalize_steps",
    "normalize_rad",
    "sincos_steps",
    "SIN_POLY",
    "COS_POLY",
    "SINCOS_ROUND",
    "SINCOS_HUGE",
    "Home",
]

W360 = 4096
"""Steps in a full turn."""

EARTH_RADIUS_M = 6371e3
"""Radius of the sphere of the equirectangular projection (the source's R_veq)."""

RAD_PER_STEP = 2.0 * math.pi / W360
"""Radians in one step (2 pi / W360)."""
_HALF_TURN = W360 / 2


def steps_to_rad(steps: float) -> float:
    """An angle or angular rate in steps (or steps/s) as radians (rad/s)."""
    return steps * RAD_PER_STEP


def rad_to_steps(rad: float) -> float:
    """An angle or angular rate in radians (rad/s) as steps (steps/s)."""
    return rad / RAD_PER_STEP


def normalize_steps(steps: float) -> float:
    """The same angle in (-W360/2, W360/2] steps."""
    wrapped = math.fmod(steps, W360)
    if wrapped > _HALF_TURN:
        wrapped -= W360
    elif wrapped <= -_HALF_TURN:
        wrapped += W360
    return wrapped


def normalize_rad(rad: float) -> float:
    """The same angle in (-pi, pi] radians."""
    wrapped = math.fmod(rad, 2.0 * math.pi)
    if wrapped > math.pi:
        wrapped -= 2.0 * math.pi
    elif wrapped <= -math.pi:
        wrapped += 2.0 * math.pi
    return wrapped


SIN_POLY = (-0.1666666666666663, 0.008333333333322118, -0.00019841269829589544, 2.7557313621387726e-06,
            -2.5050747763152984e-08, 1.5896230173932965e-10)
"""sin(a) ~ a + a z P(z), z = a * a, P(z) = SIN_POLY[0] + z (SIN_POLY[1] + z (... + z SIN_POLY[5])) (degree
13): the minimax polynomial of the relative error over |a| <= pi/4, found by Remez exchange in 50-digit
arithmetic (its error 3.6e-18 before the coefficients were rounded to doubles)."""
COS_POLY = (0.041666666666666595, -0.0013888888888873056, 2.480158728885172e-05, -2.755731417930169e-07,
            2.0875700842636475e-09, -1.1358536555101926e-11)
"""cos(a) ~ 1 - z / 2 + z z Q(z), z = a * a, Q(z) = COS_POLY[0] + z (... + z COS_POLY[5]) (degree 14): the
minimax polynomial of the relative error over |a| <= pi/4, found the same way (its error 5.6e-20)."""
SINCOS_ROUND = 6755399441055744.0
"""1.5 * 2**52: (u + SINCOS_ROUND) - SINCOS_ROUND is u rounded to the nearest integer (a tie to the
even one) for |u| < 2**51, and the low bits of u + SINCOS_ROUND hold that integer."""
SINCOS_HUGE = 1152921504606846976.0
"""2**60: an angle of more steps than this is first reduced by math.fmod to less than a turn (b / 1024
stays within SINCOS_ROUND's range up to 2**61)."""
_S0, _S1, _S2, _S3, _S4, _S5 = SIN_POLY
_C0, _C1, _C2, _C3, _C4, _C5 = COS_POLY
_QUARTER = W360 / 4


def sincos_steps(b: float) -> tuple[float, float]:
    """(sin, cos) of the angle ``b`` in steps (``W360`` a turn): the compiled kernel's
    ``hero_sincos_steps`` (model/kernel/physics.h) does the same double operations in the same order,
    so both give the same bits.

    The angle is reduced by quarter turns exactly (in steps, before any rounding): b = 1024 q + r,
    q the nearest integer to b / 1024, |r| <= 512; then a = r * RAD_PER_STEP (|a| <= pi/4), the
    polynomials SIN_POLY and COS_POLY of a, and q mod 4 picks and negates them. Multiples of a
    quarter turn are exact, their zeros signed by the quadrant's negation, not by ``b`` (sin(1024) =
    1.0, cos(1024) = -0.0, sin(2048) = -0.0, sin(-0.0) = +0.0). Accuracy, measured over (-2048, 2048]
    (tests/test_trig.py): within 1.75 ulp of the exact sine and cosine of 2 pi b / W360 (1.71
    measured); within 1.0 ulp of math.sin / math.cos of the reduced angle a; off math.sin(b *
    RAD_PER_STEP) and math.cos by less than 2**-51 (3.5 * 2**-53 measured), that argument's own
    rounding (``b * RAD_PER_STEP`` is off the angle by up to 2**-52 rad near a half turn). Any finite
    ``b``; NaN or an infinity gives (nan, nan).
    """
    if not -SINCOS_HUGE <= b <= SINCOS_HUGE:
        if not math.isfinite(b):
            return math.nan, math.nan
        b = math.fmod(b, W360)
    t = b * (1.0 / _QUARTER) + SINCOS_ROUND
    q = t - SINCOS_ROUND
    r = b - q * _QUARTER
    a = r * RAD_PER_STEP
    z = a * a
    s = a + a * z * (_S0 + z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * _S5)))))
    c = 1.0 - 0.5 * z + z * z * (_C0 + z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * _C5)))))
    k = int(q) & 3
    if k == 0:
        return s, c
    if k == 1:
        return c, -s
    if k == 2:
        return -s, -c
    return -c, s


HOME_ALTITUDE_M = (-1000.0, 10000.0)
"""The altitudes above mean sea level a home may have (the ground's, from the Dead Sea shore to above
the highest summit), m."""


@dataclass(frozen=True)
class Home:
    """The origin of the model frame: geographic position (deg, deg, m) of home.

    ``alt_m`` is the home's altitude above mean sea level; model ``z`` is the
    height above home.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0):
            raise ValueError(f"home latitude {self.lat_deg!r} deg is not within [-89, 89]")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude {self.lon_deg!r} deg is not within [-180, 180]")
        if not (math.isfinite(self.alt_m) and HOME_ALTITUDE_M[0] <= self.alt_m <= HOME_ALTITUDE_M[1]):
            raise ValueError(f"home altitude {self.alt_m!r} m is not within [{HOME_ALTITUDE_M[0]:g}, "
                             f"{HOME_ALTITUDE_M[1]:g}] (metres above mean sea level)")

    @property
    def _mm_per_deg_lat(self) -> float:
        return math.radians(1.0) * EARTH_RADIUS_M * 1e3

    @property
    def _mm_per_deg_lon(self) -> float:
        return self._mm_per_deg_lat * math.cos(math.radians(self.lat_deg))

    def to_model(self, lat_deg: float, lon_deg: float, alt_above_home_mm: float) -> tuple[float, float, float]:
        """Geographic point -> model frame (x North, y West, z Up), mm about home."""
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        return (
            (lat_deg - self.lat_deg) * self._mm_per_deg_lat,
            -dlon * self._mm_per_deg_lon,
            alt_above_home_mm,
        )

    def to_geographic(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """Model frame (x North, y West) in mm -> (lat, lon) in degrees."""
        lon = self.lon_deg - y_mm / self._mm_per_deg_lon
        lon = (lon + 180.0) % 360.0 - 180.0
        return self.lat_deg + x_mm / self._mm_per_deg_lat, lon

    @staticmethod
    def enu_to_model(east_m: float, north_m: float, up_m: float) -> tuple[float, float, float]:
        """Control Center frame (x East, y North, z Up, m) -> model frame mm."""
        return north_m * 1e3, -east_m * 1e3, up_m * 1e3

    @staticmethod
    def model_to_enu(x_mm: float, y_mm: float, z_mm: float) -> tuple[float, float, float]:
        """Model frame mm -> Control Center frame (east, north, up) in m."""
        return -y_mm * 1e-3, x_mm * 1e-3, z_mm * 1e-3
