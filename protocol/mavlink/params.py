"""The MAVLink parameter protocol: list, read and set the vehicle's parameters, each with a range and a unit.

Some names follow the chosen flavour, because clients hard-code them (see
:mod:`protocol.mavlink.flavour`); the rest are this vehicle's own:

==================  ===========  ===================  =====================================================
name                unit         range                meaning
==================  ===========  ===================  =====================================================
``MIS_TAKEOFF_ALT`` m            0.5 .. 100           take-off height (PX4, generic; ``PILOT_TKOFF_ALT``
                                                      in cm, 50 .. 10000, for ArduPilot)
``MPC_XY_CRUISE``   m/s          0.1 .. 20            waypoint speed (``WPNAV_SPEED``, cm/s, for ArduPilot)
``RTL_RETURN_ALT``  m            0 .. 100             return altitude above home; 0: the current one
                                                      (``RTL_ALT``, cm, 0 .. 10000, for ArduPilot)
``ARMING_CHECK``    bitmask      0 .. 2^20            ArduPilot only: accepted, every check passes here
``HERO_BUF_CAP``    waypoints    1 .. 255             waypoint buffer capacity
``HERO_TKOFF_H``    m            0.5 .. 100           take-off height (the same value as the flavour's)
``HERO_TOL_XY``     m            0.1 .. 10            tolerance box, horizontal half-side
``HERO_TOL_Z``      m            0.05 .. 5            tolerance box, vertical half-side
``HERO_SPEED_CAP``  m/s          0.1 .. 20            the envelope's cruise speed: the cap on any commanded speed
``HERO_CLIMB``      m/s          0.1 .. 3             climb and descent rate
``HERO_SERVO_LAG``  1            0.1 .. 1             servo lag factor alpha of the MARVIN plant (1 = none)
``SYS_FAILURE_EN``  boolean      0 .. 1               MAV_CMD_INJECT_FAILURE allowed (PX4's name; default 0;
                                                      :mod:`~protocol.mavlink.failure_injection`)
==================  ===========  ===================  =====================================================

Within these ranges every take-off completes (tests/test_mavlink_params.py
flies each extreme); a take-off that still does not complete in time is
reported and held (:mod:`~protocol.mavlink.flight`). A PARAM_SET takes
effect at once (:mod:`sitl.core.tuning`) and the value in force is echoed to
every ground station. A value out of range, not a number or of the wrong
kind is refused: PARAM_ERROR (VALUE_OUT_OF_RANGE; DOES_NOT_EXIST for an
unknown name) so clients report a clean rejection, the full reason in
STATUSTEXT (chunked), and the unchanged PARAM_VALUE. Integers travel
byte-wise in the float field (PX4, generic) or C-cast (ArduPilot), as
AUTOPILOT_VERSION announces.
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


@dataclass
class LinkSettings:
    """Settings the MAVLink front-end owns itself (not the vehicle's): in wire-independent units."""

    return_alt_mm: float = 10_000.0
    """RTL climbs to this height above home first (0: returns at the current altitude)."""
    arming_check: int = 1


@dataclass(frozen=True)
class ParamDef:
    """One parameter: its wire name and type, its value in wire units, its range (wire units) and unit."""

    name: str
    type: int
    get: Callable[[Vehicle], float]
    set: Callable[[Vehicle, float], None]
    lo: float
    hi: float
    unit: str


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

    def check(self, name: str, value: float) -> str | None:
        """None if ``value`` (wire units, decoded) is a value parameter ``name`` can take, else why not."""
        i = self.index.get(name)
        if i is None:
            return f"unknown parameter {name!r}"
        d = self.defs[i]
        if not (math.isfinite(value) and d.lo <= value <= d.hi):
            return f"{d.name}: {value:g} {d.unit} is outside its range {d.lo:g}..{d.hi:g} {d.unit}"
        return None

    def set(self, vehicle: Vehicle, param_id, wire_value: float) -> tuple[int | None, str | None]:
        """PARAM_SET: apply it; returns (index or None if unknown, refusal reason or None)."""
        i = self.index.get(param_id_text(param_id))
        if i is None:
            return None, f"unknown parameter {param_id_text(param_id)!r}"
        d = self.defs[i]
        value = self.decode(d, wire_value)
        if not math.isfinite(value):
            return i, f"{d.name}: {wire_value!r} is not a valid value; range {d.lo:g}..{d.hi:g} {d.unit}"
        if not d.lo <= value <= d.hi:
            return i, f"{d.name}: {value:g} {d.unit} is outside its range {d.lo:g}..{d.hi:g} {d.unit}"
        try:
            d.set(vehicle, value)
        except (ValueError, TypeError) as exc:
            return i, f"{d.name}: {exc}"
        return i, None


def _setting(settings: LinkSettings, name: str, scale: float, kind=float) -> tuple[Callable, Callable]:
    return (lambda v: getattr(settings, name) / scale,
            lambda v, value: setattr(settings, name, kind(value * scale)))


def make_param_table(flavour: Flavour, settings: LinkSettings | None = None) -> ParamTable:
    """The parameters ``flavour``'s clients expect, then the vehicle's own (see the module docstring)."""
    settings = settings if settings is not None else LinkSettings()
    tk = flavour.takeoff_param_scale
    cr = flavour.cruise_param_scale
    rt = flavour.return_alt_param_scale
    tk_unit, cr_unit, rt_unit = ("m", "m/s", "m") if tk == 1 else ("cm", "cm/s", "cm")
    defs = [
        ParamDef(flavour.takeoff_param, REAL32, *_tunable("takeoff_height_mm", 1000.0 / tk), 0.5 * tk, 100 * tk,
                 tk_unit),
        ParamDef(flavour.cruise_param, REAL32, *_tunable("waypoint_speed_mm_s", 1000.0 / cr), 0.1 * cr, 20 * cr,
                 cr_unit),
        ParamDef(flavour.return_alt_param, INT32 if flavour.return_alt_param_int else REAL32,
                 *_setting(settings, "return_alt_mm", 1000.0 / rt), 0.0, 100 * rt, rt_unit),
        ParamDef("HERO_BUF_CAP", INT32, *_tunable("buffer_capacity", 1.0), 1, 255, "waypoints"),
        ParamDef("HERO_TKOFF_H", REAL32, *_tunable("takeoff_height_mm", 1000.0), 0.5, 100.0, "m"),
        ParamDef("HERO_TOL_XY", REAL32, *_tunable("tolerance_xy_mm", 1000.0), 0.1, 10.0, "m"),
        ParamDef("HERO_TOL_Z", REAL32, *_tunable("tolerance_z_mm", 1000.0), 0.05, 5.0, "m"),
        ParamDef("HERO_SPEED_CAP", REAL32, *_tunable("cruise_speed_mm_s", 1000.0), 0.1, 20.0, "m/s"),
        ParamDef("HERO_CLIMB", REAL32, *_tunable("climb_rate_mm_s", 1000.0), 0.1, 3.0, "m/s"),
        ParamDef("HERO_SERVO_LAG", REAL32, *_tunable("servo_alpha", 1.0), 0.1, 1.0, "1"),
    ]
    if flavour.arming_check_param:
        defs.insert(3, ParamDef("ARMING_CHECK", INT32, *_setting(settings, "arming_check", 1.0, int), 0, 2**20,
                                "bitmask"))
    return ParamTable(defs, c_cast=flavour.param_c_cast)
