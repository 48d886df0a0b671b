"""The airframes ``--model NAME`` can choose, by name.

Every airframe implements :class:`model.airframe.Airframe`; this table is the
only place that knows them all.
"""

from __future__ import annotations

from model.airframe import Airframe
from model.marvin import MarvinAirframe
from model.primitive import PrimitiveAirframe

__all__ = ["AIRFRAMES", "make_airframe"]


def make_airframe(name: str, **kwargs) -> Airframe:
    """The airframe called ``name`` (a key of :data:`AIRFRAMES`)."""
    try:
        factory = AIRFRAMES[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(AIRFRAMES)}") from None
    return factory(**kwargs)


def _primitive(**kwargs) -> Airframe:
    kwargs.pop("flown", None)  # (build_vehicle refuses a plant error: the kinematic model has no constants)
    kwargs.pop("control", None)
    kwargs.pop("gain_table", None)
    kwargs.pop("navigation", None)
    return PrimitiveAirframe(**kwargs)


AIRFRAMES = {"marvin": MarvinAirframe, "primitive": _primitive}
