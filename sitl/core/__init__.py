"""The vehicle core: the DSP's logic, driven by typed calls, knowing nothing of bytes or runtime.

Public API (what protocols and the runtime may use):

* :class:`~sitl.core.vehicle.Vehicle` and its value types
  (:class:`~sitl.core.vehicle.VehicleConfig`, :class:`~sitl.core.vehicle.Waypoint`,
  :class:`~sitl.core.vehicle.DspState`, :class:`~sitl.core.vehicle.FlightPhase`);
* :mod:`~sitl.core.events` -- what the vehicle tells its transports and the recorder;
* :mod:`~sitl.core.errors` -- the DSP's error codes and :class:`~sitl.core.errors.DspError`;
* :mod:`~sitl.core.tuning` -- the settings a ground station may change in flight.

The core imports only :mod:`model` (and numpy); nothing of the runtime, the
protocols, the tools, pyserial, pymavlink or rerun (a test checks it). Names
are loaded on first use, so ``sitl.core.errors`` alone does not pull in numpy.
"""

from __future__ import annotations

import importlib

__all__ = ["Vehicle", "VehicleConfig", "Waypoint", "DspState", "FlightPhase", "DspError", "ErrorCode"]

_HOMES = {"Vehicle": "vehicle", "VehicleConfig": "vehicle", "Waypoint": "vehicle", "DspState": "vehicle",
          "FlightPhase": "vehicle", "DspError": "errors", "ErrorCode": "errors"}


def __getattr__(name: str):
    try:
        module = _HOMES[name]
    except KeyError:
        raise AttributeError(f"module 'sitl.core' has no attribute {name!r}") from None
    return getattr(importlib.import_module(f"sitl.core.{module}"), name)
