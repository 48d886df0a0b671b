"""Separation events: what a vehicle of a fleet is told about the others near it.

The fleet's separation monitor (:mod:`sitl.runtime.separation`) adds these to
the events of the step in which they happen, for *each* of the two vehicles
involved, so every transport and the recorder see them as they see the
vehicle's own events. ``time_ms`` is the DSP time of the step.

A protocol turns them into its own reports: MAVLink a ``STATUSTEXT``
(warning for a near miss, critical for a collision); the DSP has no near-miss
report, and a collision crashes both vehicles
(:meth:`~sitl.core.vehicle.Vehicle.collide`), which it reports as error 23.
"""

from __future__ import annotations

from dataclasses import dataclass

from sitl.core.events import Event

__all__ = ["NearMiss", "Collision"]


@dataclass(frozen=True)
class NearMiss(Event):
    """Robot ``other_id`` came closer than the near-miss distance: ``distance_m`` between rotor hubs."""

    other_id: int
    distance_m: float

    def describe(self) -> str:
        return f"near miss: robot {self.other_id} at {self.distance_m:.2f} m"


@dataclass(frozen=True)
class Collision(Event):
    """Robot ``other_id`` came closer than the collision distance, closing at ``closing_speed_m_s``."""

    other_id: int
    distance_m: float
    closing_speed_m_s: float

    def describe(self) -> str:
        return (f"collision with robot {self.other_id}: {self.distance_m:.2f} m apart, "
                f"closing at {self.closing_speed_m_s:.2f} m/s")
