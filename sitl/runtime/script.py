"""A scripted scenario: vehicle calls at given simulated times.

The participant that makes runs reproducible without a ground station: the
same schedule, configuration and seed give the same flight in lockstep and
at any speed-up. Refusals are recorded in ``refusals``, not raised.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from sitl.core.errors import DspError
from sitl.runtime.participant import Participant, Role
from sitl.runtime.simulation import Simulation
from sitl.core.vehicle import Vehicle

__all__ = ["Script"]


class Script(Participant):
    """Runs each ``(time_s, action)`` once simulated time reaches ``time_s``."""

    name = "script"
    role = Role.ENVIRONMENT

    def __init__(self, schedule: Iterable[tuple[float, Callable[[Vehicle], object]]]) -> None:
        self._schedule = sorted(schedule, key=lambda item: item[0])
        self._next = 0
        self.refusals: list[tuple[float, DspError]] = []

    @property
    def done(self) -> bool:
        return self._next >= len(self._schedule)

    def before_step(self, sim: Simulation) -> None:
        vehicle = sim.vehicle
        now_ms = vehicle.dsp_time_ms
        while self._next < len(self._schedule) and self._schedule[self._next][0] * 1000 <= now_ms + 1e-9:
            time_s, action = self._schedule[self._next]
            self._next += 1
            try:
                action(vehicle)
            except DspError as exc:
                self.refusals.append((time_s, exc))
