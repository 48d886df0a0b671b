"""Closed-loop test patterns: waypoint lists in the model frame (mm), from home.

Every pattern starts and ends at its origin (the take-off point) at one
altitude, so its path is a closed polyline through the origin.
"""

from __future__ import annotations

import math

__all__ = ["PATTERNS", "pattern_points"]

FIGURE8_POINTS = 64
"""Waypoints along the figure-eight (about 0.4 m apart for 8 x 8 m)."""


def _figure8(size_mm: float) -> list[tuple[float, float]]:
    # Lemniscate of Gerono: x = a sin t, y = b sin t cos t -> 2a wide, b tall;
    # x North, y West; the crossing point is the origin.
    a, b = size_mm / 2, size_mm
    return [(a * math.sin(t), b * math.sin(t) * math.cos(t))
            for t in (2 * math.pi * k / FIGURE8_POINTS for k in range(1, FIGURE8_POINTS + 1))]


def _square(size_mm: float) -> list[tuple[float, float]]:
    s = size_mm
    return [(s, 0.0), (s, s), (0.0, s), (0.0, 0.0)]


def _line(size_mm: float) -> list[tuple[float, float]]:
    return [(size_mm, 0.0), (0.0, 0.0)]


PATTERNS = {"figure8": _figure8, "square": _square, "line": _line}


def pattern_points(name: str, size_mm: float, altitude_mm: float) -> list[tuple[float, float, float]]:
    """The waypoints of pattern ``name`` (size in mm) at ``altitude_mm``, origin excluded."""
    try:
        shape = PATTERNS[name]
    except KeyError:
        raise ValueError(f"unknown pattern {name!r}; choose one of {sorted(PATTERNS)}") from None
    return [(x, y, altitude_mm) for x, y in shape(size_mm)]
