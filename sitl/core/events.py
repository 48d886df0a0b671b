"""What the vehicle tells its transports and the recorder, as typed events.

The vehicle appends events as they happen (``Vehicle.take_events()`` drains
them); every transport and the recorder see the same sequence. ``time_ms`` is
the DSP time at which the event happened.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = [
    "Event", "WaypointAccepted", "WaypointStarted", "WaypointReached", "WaypointsCleared",
    "PhaseChanged", "HoverChanged", "FlowControlChanged", "ArmingChanged", "ErrorInjected",
]


@dataclass(frozen=True)
class Event:
    time_ms: int


@dataclass(frozen=True)
class WaypointAccepted(Event):
    seq: int
    waypoint: Any


@dataclass(frozen=True)
class WaypointStarted(Event):
    seq: int
    waypoint: Any


@dataclass(frozen=True)
class WaypointReached(Event):
    seq: int
    waypoint: Any


@dataclass(frozen=True)
class WaypointsCleared(Event):
    count: int


@dataclass(frozen=True)
class PhaseChanged(Event):
    old: str
    new: str


@dataclass(frozen=True)
class HoverChanged(Event):
    hover: bool


@dataclass(frozen=True)
class FlowControlChanged(Event):
    may_send: bool


@dataclass(frozen=True)
class ArmingChanged(Event):
    armed: bool


@dataclass(frozen=True)
class ErrorInjected(Event):
    code: int
    detail: int
