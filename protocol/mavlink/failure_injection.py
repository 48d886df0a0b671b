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

This module holds the link's switch and the failures it defers; the
command's handler is :mod:`~protocol.mavlink.command_table`'s, with the
other commands'.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from sitl.core.faults import Failure

from .params import INT32, ParamDef

if TYPE_CHECKING:
    from sitl.core.vehicle import Vehicle

__all__ = ["FailureInjection", "ENABLE_PARAM"]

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
