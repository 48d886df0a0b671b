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
