"""Failsafes: what the vehicle does by itself when something has failed, and crash detection.

Each failsafe is configurable (``[failsafe]``, :class:`FailsafeParams`) and
answers one cause (:class:`FailsafeCause`); the stage it has reached is the
health group's ``failsafe`` byte (:class:`FailsafeAction`: 0 none, 1 hover,
2 landing, 3 returning home). The transitions, as a table
(:data:`TRANSITIONS`), evaluated once per step and at every fault change:

* **flight-critical failure** (engine out, tail rotor lost, attitude sensor
  off) -> land at once;
* **GPS lost** (off or stuck) -> hover on the estimate (attitude and height
  hold; the position dead-reckons) -> after ``gps_land_after_s`` land;
* **ground link lost** -- no frame/heartbeat from a watched ground link for
  its timeout (DSP: ``dsp_link_timeout_s``, opt-in, 0 = off, because the
  source's Bridge may stay silent while a queue is flown; MAVLink:
  ``mavlink_link_timeout_s``, as ``COM_DL_LOSS_T``) -> hover -> after
  ``link_hover_s`` the link's action: ``land`` or ``rtl`` (return home at the
  current height, then land). An injected link loss is noticed only this
  way: it silences the links, as a real outage would.

A failsafe only engages in the air and never interrupts a landing already
under way. If its cause goes away while it is still hovering, it ends (the
vehicle keeps hovering until the ground station resumes); a landing or a
return, once begun, is flown to the end. The stronger stage wins: land >
return > hover.

**Crash**: a touchdown faster than ``crash_speed_m_s``, or a roll or pitch
beyond ``crash_angle_deg`` -> crashed: motors off, every command refused
(DSP error 24) until restart.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

__all__ = ["FailsafeParams", "FailsafeAction", "FailsafeCause", "LinkAction", "TRANSITIONS"]


class FailsafeAction(enum.IntEnum):
    """The health group's ``failsafe`` byte."""

    NONE = 0
    HOVER = 1
    LANDING = 2
    RETURNING = 3


class FailsafeCause(str, enum.Enum):
    CRITICAL_FAILURE = "flight-critical failure"
    GPS_LOST = "GPS lost"
    LINK_LOST = "ground link lost"


class LinkAction(str, enum.Enum):
    LAND = "land"
    RTL = "rtl"


TRANSITIONS: dict[FailsafeCause, tuple[FailsafeAction, str | None]] = {
    FailsafeCause.CRITICAL_FAILURE: (FailsafeAction.LANDING, None),
    FailsafeCause.GPS_LOST: (FailsafeAction.HOVER, "gps_land_after_s"),
    FailsafeCause.LINK_LOST: (FailsafeAction.HOVER, "link_hover_s"),
}
"""Each cause's first stage and the :class:`FailsafeParams` field timing the next (landing, or the link's action)."""


@dataclass(frozen=True)
class FailsafeParams:
    """The ``[failsafe]`` section (times in simulated seconds).

    ``crash_speed_m_s``: a touchdown faster than this is a crash;
    ``crash_angle_deg``: so is a roll or pitch beyond this.
    ``gps_land_after_s``: hover this long on a lost GPS, then land.
    ``dsp_link_timeout_s``: the DSP link counts as lost after this long
    without a frame from the PC (0: never -- the default, as the source);
    ``mavlink_link_timeout_s``: the same for ground-station heartbeats (0: never).
    ``link_hover_s``: hover this long once the link is lost, then
    ``dsp_link_action`` / ``mavlink_link_action`` (``land`` or ``rtl``).
    """

    crash_speed_m_s: float = 3.0
    crash_angle_deg: float = 60.0
    gps_land_after_s: float = 10.0
    dsp_link_timeout_s: float = 0.0
    mavlink_link_timeout_s: float = 0.0
    link_hover_s: float = 5.0
    dsp_link_action: str = "land"
    mavlink_link_action: str = "rtl"

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {value!r}")
        if not self.crash_speed_m_s > 0 or not 0 < self.crash_angle_deg <= 180:
            raise ValueError(f"crash_speed_m_s must be > 0 and crash_angle_deg in (0, 180], got "
                             f"{self.crash_speed_m_s!r} and {self.crash_angle_deg!r}")
        for name in ("dsp_link_action", "mavlink_link_action"):
            if getattr(self, name) not in {a.value for a in LinkAction}:
                raise ValueError(f"{name} must be 'land' or 'rtl', got {getattr(self, name)!r}")
