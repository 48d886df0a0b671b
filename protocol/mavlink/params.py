"""The MAVLink parameter protocol: list, read and set the vehicle's parameters.

Two names follow the chosen flavour, because clients hard-code them (see
:mod:`protocol.mavlink.flavour`): the take-off altitude (``MIS_TAKEOFF_ALT``
in m for PX4, ``PILOT_TKOFF_ALT`` in cm for ArduPilot) and the cruise speed
(``MPC_XY_CRUISE`` in m/s, ``WPNAV_SPEED`` in cm/s). The rest are this
vehicle's own, in SI units:

==================  =======  ================================================
``HERO_BUF_CAP``    int32    waypoint buffer capacity (1..255)
``HERO_TKOFF_H``    m        take-off height (the same value as the flavour's)
``HERO_TOL_XY``     m        tolerance box, horizontal half-side
``HERO_TOL_Z``      m        tolerance box, vertical half-side
``HERO_SPEED_CAP``  m/s      cap on any commanded horizontal speed
``HERO_CLIMB``      m/s      climb and descent rate
``HERO_SERVO_LAG``  1        servo lag factor alpha of the MARVIN plant (1 = none)
==================  =======  ================================================

A PARAM_SET takes effect in the vehicle at once (:mod:`sitl.core.tuning`) and
the value in force is echoed to every ground station; a refused value is
answered with the unchanged one. Integers travel byte-wise in the float
field (PX4, generic) or C-cast (ArduPilot), as AUTOPILOT_VERSION announces.
Unknown names get no answer, as on PX4 and ArduPilot.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from sitl.core import tuning
from sitl.core.vehicle import Vehicle

from .dialect import mavlink as mav
from .dialect import param_id_text
from .flavour import Flavour

__all__ = ["ParamDef", "ParamTable", "make_param_table"]

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT32 = mav.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamDef:
    """One parameter: its wire name and type, and its value in wire units."""

    name: str
    type: int
    get: Callable[[Vehicle], float]
    set: Callable[[Vehicle, float], None]


def _tunable(name: str, scale: float) -> tuple[Callable, Callable]:
    """Getter and setter of a tunable seen through ``scale`` model units per wire unit."""
    return (lambda v: tuning.get_tuning(v, name) / scale,
            lambda v, value: tuning.set_tuning(v, name, value * scale))


class ParamTable:
    """The parameters of one vehicle and their encoding on the wire."""

    def __init__(self, defs: list[ParamDef], c_cast: bool) -> None:
        self.defs = list(defs)
        self.index = {d.name: i for i, d in enumerate(self.defs)}
        self.c_cast = c_cast

    def __len__(self) -> int:
        return len(self.defs)

    def add(self, d: ParamDef) -> None:
        """One more parameter, at the end (a microservice's own, e.g. ``SYS_FAILURE_EN``)."""
        if d.name in self.index:
            raise ValueError(f"parameter {d.name} defined twice")
        self.index[d.name] = len(self.defs)
        self.defs.append(d)

    def encode(self, d: ParamDef, value: float) -> float:
        """The float that carries ``value`` of ``d`` in PARAM_VALUE/PARAM_SET."""
        if d.type == REAL32:
            return float(value)
        if self.c_cast:
            return float(int(round(value)))
        return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]

    def decode(self, d: ParamDef, wire: float) -> float:
        """The value a PARAM_SET float carries for ``d`` (NaN if it cannot be one)."""
        if d.type == REAL32:
            return float(wire)
        if self.c_cast:
            return float(wire) if math.isfinite(wire) and wire == int(wire) else math.nan
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    def value_message(self, vehicle: Vehicle, i: int):
        d = self.defs[i]
        value = self.encode(d, d.get(vehicle))
        return mav.MAVLink_param_value_message(d.name.encode("ascii"), value, d.type, len(self.defs), i)

    def all_values(self, vehicle: Vehicle) -> list:
        """PARAM_REQUEST_LIST's answer: every PARAM_VALUE, in index order."""
        return [self.value_message(vehicle, i) for i in range(len(self.defs))]

    def lookup(self, param_id, param_index: int) -> int | None:
        """The index PARAM_REQUEST_READ asks for (by index, or by name when index is -1)."""
        if param_index >= 0:
            return param_index if param_index < len(self.defs) else None
        return self.index.get(param_id_text(param_id))

    def set(self, vehicle: Vehicle, param_id, wire_value: float) -> tuple[int | None, str | None]:
        """PARAM_SET: apply it; returns (index or None if unknown, refusal reason or None)."""
        i = self.index.get(param_id_text(param_id))
        if i is None:
            return None, f"unknown parameter {param_id_text(param_id)!r}"
        d = self.defs[i]
        value = self.decode(d, wire_value)
        if not math.isfinite(value):
            return i, f"{d.name}: {wire_value!r} is not a valid value"
        try:
            d.set(vehicle, value)
        except (ValueError, TypeError) as exc:
            return i, f"{d.name}: {exc}"
        return i, None


def make_param_table(flavour: Flavour) -> ParamTable:
    """The parameters ``flavour``'s clients expect, then the vehicle's own."""
    tk = flavour.takeoff_param_scale
    cr = flavour.cruise_param_scale
    defs = [
        ParamDef(flavour.takeoff_param, REAL32, *_tunable("takeoff_height_mm", 1000.0 / tk)),
        ParamDef(flavour.cruise_param, REAL32, *_tunable("waypoint_speed_mm_s", 1000.0 / cr)),
        ParamDef("HERO_BUF_CAP", INT32, *_tunable("buffer_capacity", 1.0)),
        ParamDef("HERO_TKOFF_H", REAL32, *_tunable("takeoff_height_mm", 1000.0)),
        ParamDef("HERO_TOL_XY", REAL32, *_tunable("tolerance_xy_mm", 1000.0)),
        ParamDef("HERO_TOL_Z", REAL32, *_tunable("tolerance_z_mm", 1000.0)),
        ParamDef("HERO_SPEED_CAP", REAL32, *_tunable("speed_cap_mm_s", 1000.0)),
        ParamDef("HERO_CLIMB", REAL32, *_tunable("climb_rate_mm_s", 1000.0)),
        ParamDef("HERO_SERVO_LAG", REAL32, *_tunable("servo_alpha", 1.0)),
    ]
    return ParamTable(defs, c_cast=flavour.param_c_cast)
