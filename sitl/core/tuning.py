"""Live tuning of a running vehicle: the settings a ground station may read and change in flight.

The MAVLink parameter protocol (and anything else that tunes a vehicle while
it flies) reads and writes these by name. Each change is validated by the
dataclass that owns the value -- an invalid value raises ``ValueError`` and
changes nothing -- and takes effect at the next control step, in the
vehicle and in its airframe's guidance alike. Units are the model's (mm,
mm/s, servo lag factor); call only from the simulation thread.

=====================  ======================================================
``buffer_capacity``    waypoints the DSP buffer holds (1..255)
``waypoint_speed_mm_s``  the waypoint-speed port: speed of waypoints without one
``takeoff_height_mm``  height of a take-off without an explicit one
``tolerance_xy_mm``    half-side of the tolerance box, horizontal
``tolerance_z_mm``     half-side of the tolerance box, vertical
``speed_cap_mm_s``     the cap on any commanded horizontal speed
``climb_rate_mm_s``    climb and descent rate of the altitude reference
``servo_alpha``        servo lag of the MARVIN plant (1 = none); not on the primitive model
=====================  ======================================================
"""

from __future__ import annotations

import math
from dataclasses import replace

from sitl.core.vehicle import Vehicle

__all__ = ["TUNABLES", "get_tuning", "set_tuning"]

_GUIDANCE = ("takeoff_height_mm", "tolerance_xy_mm", "tolerance_z_mm", "speed_cap_mm_s", "climb_rate_mm_s")
TUNABLES = ("buffer_capacity", "waypoint_speed_mm_s", *_GUIDANCE, "servo_alpha")


def get_tuning(vehicle: Vehicle, name: str) -> float:
    """The current value of the tunable ``name``."""
    if name == "buffer_capacity":
        return vehicle.config.buffer_capacity
    if name == "waypoint_speed_mm_s":
        return vehicle.waypoint_speed_mm_s
    if name in _GUIDANCE:
        return getattr(vehicle.guidance, name)
    if name == "servo_alpha":
        return vehicle.airframe.params.servo_alpha
    raise KeyError(name)


def set_tuning(vehicle: Vehicle, name: str, value: float) -> float:
    """Set the tunable ``name``; returns the value now in force. ValueError if refused."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise ValueError(f"{name}: {value!r} is not a finite number")
    if name == "buffer_capacity":
        if value != int(value):
            raise ValueError(f"buffer_capacity must be an integer, got {value!r}")
        vehicle.retune(buffer_capacity=int(value))
    elif name == "waypoint_speed_mm_s":
        speed = int(round(value))
        try:
            vehicle.set_waypoint_speed(speed)
        except Exception as exc:  # the DSP's refusal, as a value error for the caller
            raise ValueError(str(exc)) from None
    elif name == "takeoff_height_mm":
        limit = vehicle.config.max_altitude_m * 1e3
        if not 0 < value <= limit:
            raise ValueError(f"take-off height {value:g} mm outside (0, {limit:g}]")
        vehicle.retune(guidance=replace(vehicle.guidance, takeoff_height_mm=float(value)))
    elif name in _GUIDANCE:
        vehicle.retune(guidance=replace(vehicle.guidance, **{name: float(value)}))
    elif name == "servo_alpha":
        vehicle.retune(servo_alpha=float(value))
    else:
        raise KeyError(name)
    return get_tuning(vehicle, name)
