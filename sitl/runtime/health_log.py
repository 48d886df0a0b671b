"""The operator's log of what goes wrong: faults, failsafes, the crash, wind changes.

A participant that writes the vehicle's health events to the ``sitl.health``
logger whatever the transport (or none), so a run driven by the console or a
scenario file tells its operator what happened. The transports report the
same events on their own channels (DSP errors 20..23, MAVLink STATUSTEXT).
"""

from __future__ import annotations

import logging

from sitl.core import events as ev
from sitl.runtime.participant import Participant, Role

__all__ = ["HealthLog"]

log = logging.getLogger("sitl.health")


class HealthLog(Participant):
    """Logs its vehicle's health events (in a fleet the log line names the robot: the fleet steps it
    :class:`~sitl.runtime.participant.acting_for` its vehicle)."""

    name = "health log"
    role = Role.ENVIRONMENT

    def after_step(self, sim, events) -> None:
        for e in events:
            t = e.time_ms / 1000.0
            if isinstance(e, ev.FaultChanged):
                log.warning("%.2f s: fault %s %s", t, e.name, "detected" if e.active else "cleared")
            elif isinstance(e, ev.FailsafeEngaged):
                log.warning("%.2f s: failsafe engaged: %s (%s)", t, e.name, e.cause)
            elif isinstance(e, ev.FailsafeEnded):
                log.info("%.2f s: failsafe %s ended: %s is over", t, e.name, e.cause)
            elif isinstance(e, ev.Crashed):
                log.error("%.2f s: crashed (%s): motors off, commands refused until restart", t, e.cause)
            elif isinstance(e, ev.WindChanged):
                log.info("%.2f s: %s", t, e.text)
