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
    "SpeedClamped",
    "FaultChanged", "FailsafeEngaged", "FailsafeEnded", "Crashed", "WindChanged", "Retuned",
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


@dataclass(frozen=True)
class SpeedClamped(Event):
    """The speed put in force (a waypoint's own, or the waypoint-speed port's) is above the
    envelope's cruise speed: ``flown_mm_s`` is flown instead of ``requested_mm_s``. Emitted
    once each time such a speed comes into force; the port keeps reading what was written."""

    requested_mm_s: float
    flown_mm_s: float


@dataclass(frozen=True)
class FaultChanged(Event):
    """A bit of the health group's ``faults`` (``sitl.core.faults.HealthBit``) came on or went off."""

    bit: int
    active: bool
    name: str


@dataclass(frozen=True)
class FailsafeEngaged(Event):
    """A failsafe reached ``action`` (1 hover, 2 landing, 3 returning home; ``name``) because of ``cause``."""

    action: int
    name: str
    cause: str


@dataclass(frozen=True)
class FailsafeEnded(Event):
    """A hovering failsafe ended because its cause went away (the vehicle keeps hovering)."""

    name: str
    cause: str


@dataclass(frozen=True)
class Crashed(Event):
    """The vehicle crashed: touchdown at ``impact_mm_s`` (vertical, > 0; 0 if the tilt) or ``tilt_deg``;
    or, ``other_id`` > 0, it collided with that robot of its fleet, closing at ``impact_mm_s``."""

    impact_mm_s: float
    tilt_deg: float
    other_id: int = 0

    @property
    def cause(self) -> str:
        """What struck it, in the words every channel uses: ``collision with robot 2 at 4.00 m/s``,
        ``touchdown at 9.70 m/s`` or ``tilt 62 deg``."""
        if self.other_id:
            return f"collision with robot {self.other_id} at {self.impact_mm_s / 1e3:.2f} m/s"
        if self.impact_mm_s > 0:
            return f"touchdown at {self.impact_mm_s / 1e3:.2f} m/s"
        return f"tilt {self.tilt_deg:.0f} deg"


@dataclass(frozen=True)
class WindChanged(Event):
    """The mean wind or the turbulence changed, or a gust was added (``text`` says how)."""

    speed_m_s: float
    from_deg: float
    turbulence: str
    text: str


@dataclass(frozen=True)
class Retuned(Event):
    """Settings changed in flight (``Vehicle.retune``: a parameter set, a tuning command);
    ``text`` names each changed value with its old and new value."""

    text: str
