"""PX4's failure injection over MAVLink: ``MAV_CMD_INJECT_FAILURE`` behind ``SYS_FAILURE_EN``.

The command's param1..3 are PX4's failure unit, failure type and instance
(as MAVSDK's ``failure`` plugin sends them), translated by
:func:`sitl.core.faults.from_px4` to this helicopter's failures and handed
to the same core API the console and scenario files use
(``Vehicle.inject_failure`` / ``clear_failure``). Failure type OK (0) clears
the unit's failure.

Answers, as PX4 gives them:

* ``SYS_FAILURE_EN`` 0 (the default, as PX4's): DENIED, with a STATUSTEXT.
  MAVSDK reads the parameter itself and, for a PX4 autopilot, answers
  ``DISABLED`` without sending the command;
* a unit, type or instance this helicopter does not have: UNSUPPORTED, the
  reason in STATUSTEXT;
* otherwise ACCEPTED. A ground-link failure (FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL)
  takes effect at the next step, after its COMMAND_ACK has gone out: once it
  is in force nothing reaches or leaves the vehicle over any link, so it can
  only be cleared by the console, a scenario or a timed loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from sitl.core.faults import Failure, FailureUnit, UnsupportedFailure, from_px4

from .commands import ACCEPTED, DENIED, UNSUPPORTED, Refused
from .params import INT32, ParamDef

if TYPE_CHECKING:
    from sitl.core.vehicle import Vehicle

    from .command_table import CommandContext
    from .vehicle_link import VehicleLink

__all__ = ["FailureInjection", "ENABLE_PARAM", "inject_failure"]

ENABLE_PARAM = "SYS_FAILURE_EN"
"""The parameter that allows ``MAV_CMD_INJECT_FAILURE`` (int32: 0 no, 1 yes), named as PX4's."""


@dataclass
class FailureInjection:
    """The link's failure-injection switch and the failures waiting for the next step."""

    enabled: bool = False
    pending: list[Failure] = field(default_factory=list)
    """Accepted ground-link failures, applied by :meth:`apply_pending` before the next step."""

    def param(self) -> ParamDef:
        """``SYS_FAILURE_EN`` for the link's parameter table."""
        return ParamDef(ENABLE_PARAM, INT32, lambda v: float(self.enabled), self._set_enabled, 0, 1, "boolean")

    def _set_enabled(self, vehicle: "Vehicle", value: float) -> None:
        self.enabled = value == 1.0  # the table has checked the range: 0 or 1

    def apply_pending(self, vehicle: "Vehicle") -> None:
        for failure in self.pending:
            vehicle.inject_failure(failure)
        self.pending.clear()


def inject_failure(link: "VehicleLink", ctx: "CommandContext") -> int:
    """MAV_CMD_INJECT_FAILURE: param1 failure unit, param2 failure type, param3 instance (PX4's values)."""
    injection: FailureInjection = link.failure_injection
    if not injection.enabled:
        raise Refused(DENIED, f"Failure injection disabled ({ENABLE_PARAM} 0)")
    unit, kind, instance = ctx.p(1), ctx.p(2), ctx.p(3)
    if not all(math.isfinite(p) for p in (unit, kind, instance)):
        raise Refused(UNSUPPORTED, f"Failure injection: {unit!r}/{kind!r}/{instance!r} are not numbers")
    try:
        request = from_px4(int(unit), int(kind), int(instance))
    except UnsupportedFailure as exc:
        raise Refused(UNSUPPORTED, f"Failure injection: {exc}") from None
    vehicle = link.vehicle
    if request.failure is None:
        vehicle.clear_failure(request.unit, request.instance)
    elif request.unit is FailureUnit.GROUND_LINK:
        injection.pending.append(request.failure)
    else:
        vehicle.inject_failure(request.failure)
    return ACCEPTED
