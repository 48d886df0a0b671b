"""Mission items as the vehicle sees them: which it can fly, where they are, and the tags of their waypoints.

:func:`check_item` decides at upload time whether the vehicle can fly an
item; the waypoint limits themselves (altitude, distance from home, finite
values) are the vehicle's own (:meth:`Vehicle.check_waypoint
<sitl.core.vehicle.Vehicle.check_waypoint>`), asked here, never copied.
:class:`FeedContext` and :class:`MissionTag` are what the executor hangs on
the waypoints it pushes so that the vehicle's events map back to items;
:class:`Stage` and the notices (:class:`ItemReached`, :class:`CurrentChanged`,
:class:`Text`) are the executor's typed state and output.

Items and what they become:

* NAV_WAYPOINT (16): a waypoint; param1 hold (s), param2 acceptance radius
  (m, 0 = the tolerance box), param4 yaw (deg clockwise from North, NaN = keep).
  Latitude and longitude 0 mean "where the previous item ended".
* NAV_LOITER_TIME (19): a waypoint held for param1 seconds.
* NAV_DELAY (93): a hold of param1 seconds where the previous item ended
  (what MAVSDK makes of ``loiter_time_s``).
* NAV_TAKEOFF (22): on the ground, a take-off to its altitude (NaN: the
  take-off parameter) and the feed goes on during the climb; in the air it
  is passed (consumed, reported reached in order): PX4 and ArduPilot also
  ignore a take-off item once airborne.
* NAV_LAND (21): once the waypoints before it are reached, a waypoint at its
  position (if it has one) at the current altitude, then a landing; reached
  on touchdown. The mission ends there unless a NAV_TAKEOFF follows.
* NAV_RETURN_TO_LAUNCH (20): a waypoint home at the altitude the previous
  item ended at, then a landing; reached on touchdown.
* DO_CHANGE_SPEED (178): binds its speed (param2, m/s; -1 no change, -2 the
  default) to every following waypoint -- the waypoint carries it, so the
  speed of a waypoint already in the buffer is never changed by a later item.
  Climb and descent speed types are accepted and have no effect.
* DO_JUMP (177): jump to item param1, param2 times (-1: for ever); the
  repeat counters restart with the mission.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from model.units import normalize_rad, rad_to_steps

from sitl.core.errors import DspError
from sitl.core.vehicle import Vehicle, Waypoint

from .dialect import mavlink as mav
from .flavour import Flavour
from .mission import GLOBAL_FRAMES, MissionItem

__all__ = ["check_item", "height_mm", "FeedContext", "MissionTag", "SUPPORTED_COMMANDS", "NAV_COMMANDS",
           "WAYPOINT", "LOITER_TIME", "RTL", "LAND", "TAKEOFF", "DELAY", "JUMP", "CHANGE_SPEED", "ARRIVED_MM",
           "speed_after", "item_waypoint", "past_do_item", "first_outstanding_context", "next_nav_command", "context_at", "Notice", "ItemReached",
           "CurrentChanged", "Text", "Stage", "StageKind", "FEEDING"]

WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT
LOITER_TIME = mav.MAV_CMD_NAV_LOITER_TIME
RTL = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
LAND = mav.MAV_CMD_NAV_LAND
TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
DELAY = mav.MAV_CMD_NAV_DELAY
JUMP = mav.MAV_CMD_DO_JUMP
CHANGE_SPEED = mav.MAV_CMD_DO_CHANGE_SPEED

NAV_COMMANDS = frozenset({WAYPOINT, LOITER_TIME, RTL, LAND, TAKEOFF, DELAY})
SUPPORTED_COMMANDS = NAV_COMMANDS | {JUMP, CHANGE_SPEED}
_POSITIONED = frozenset({WAYPOINT, LOITER_TIME, LAND, TAKEOFF})
_RELATIVE_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_AMSL_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})

ARRIVED_MM = 500.0
"""A LAND or RTL target closer than this horizontally needs no approach waypoint."""


def _command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name.replace("MAV_CMD_", "") if entry is not None else f"command {command}"


def height_mm(item: MissionItem, vehicle: Vehicle) -> float:
    """The item's altitude as height above home (mm)."""
    if item.frame in _AMSL_FRAMES:
        return (item.z - vehicle.home.alt_m) * 1e3
    return item.z * 1e3


def speed_after(item: MissionItem, speed_mm_s: float | None) -> float | None:
    """The bound speed after a DO_CHANGE_SPEED item (None: the waypoint-speed port)."""
    if item.param1 not in (0.0, 1.0):
        return speed_mm_s  # climb and descent speeds: no effect
    if item.param2 == -2.0:
        return None
    return speed_mm_s if item.param2 == -1.0 else item.param2 * 1e3


def _nan_or(value: float, ok) -> bool:
    return math.isnan(value) or (math.isfinite(value) and ok(value))


def _check_position(item: MissionItem, vehicle: Vehicle) -> tuple[int, str] | None:
    cmd = item.command
    if item.frame not in _RELATIVE_FRAMES | _AMSL_FRAMES or item.frame not in GLOBAL_FRAMES:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported"
    if not -900_000_000 <= item.x <= 900_000_000:
        return mav.MAV_MISSION_INVALID_PARAM5_X, f"latitude {item.x / 1e7:g} out of range"
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return mav.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {item.y / 1e7:g} out of range"
    x = y = 0.0
    if item.x or item.y:
        x, y, _ = vehicle.home.to_model(item.x / 1e7, item.y / 1e7, 0.0)
        try:  # the horizontal limits alone: at height 0 only the distance can fail
            vehicle.check_waypoint(Waypoint(x, y, 0.0))
        except DspError as exc:
            return mav.MAV_MISSION_INVALID_PARAM5_X, exc.reason
    if cmd == LAND or (cmd == TAKEOFF and math.isnan(item.z)):
        return None  # a landing keeps its altitude; a NaN take-off uses the parameter
    z_mm = height_mm(item, vehicle)
    if cmd == TAKEOFF and not z_mm > 0:
        return mav.MAV_MISSION_INVALID_PARAM7, f"take-off altitude {item.z:g} m is not above home"
    try:
        vehicle.check_waypoint(Waypoint(x, y, z_mm))
    except DspError as exc:
        return mav.MAV_MISSION_INVALID_PARAM7, exc.reason
    return None


def check_item(item: MissionItem, count: int, vehicle: Vehicle, flavour: Flavour) -> tuple[int, str] | None:
    """None if ``vehicle`` can fly ``item`` of a ``count``-item mission, else (MAV_MISSION_RESULT, reason)."""
    if flavour.mission_home_slot and item.seq == 0:
        return None  # ArduPilot's home slot: stored, never flown
    cmd = item.command
    if cmd not in SUPPORTED_COMMANDS:
        return mav.MAV_MISSION_UNSUPPORTED, f"{_command_name(cmd)} not supported"
    p1, p2 = item.param1, item.param2
    if cmd in _POSITIONED:
        problem = _check_position(item, vehicle)
        if problem is not None:
            return problem
    if cmd == WAYPOINT:
        if not (_nan_or(p1, lambda v: v >= 0)):
            return mav.MAV_MISSION_INVALID_PARAM1, f"hold time {p1:g} s is negative"
        if not (_nan_or(p2, lambda v: v >= 0)):
            return mav.MAV_MISSION_INVALID_PARAM2, f"acceptance radius {p2:g} m is negative"
        if math.isinf(item.param4):
            return mav.MAV_MISSION_INVALID_PARAM4, "yaw is infinite"
    elif cmd in (LOITER_TIME, DELAY):
        if not (math.isfinite(p1) and p1 >= 0):
            return mav.MAV_MISSION_INVALID_PARAM1, f"time {p1:g} s is not >= 0"
        if cmd == DELAY and any(math.isfinite(p) and p >= 0 for p in (item.param2, item.param3, item.param4)):
            return mav.MAV_MISSION_INVALID_PARAM2, "a delay until a time of day is not supported"
    elif cmd == CHANGE_SPEED:
        if not (math.isfinite(p1) and int(p1) == p1 and 0 <= p1 <= 3):
            return mav.MAV_MISSION_INVALID_PARAM1, f"speed type {p1:g} unknown"
        if not (math.isfinite(p2) and (p2 > 0 or p2 in (-1.0, -2.0))):
            return mav.MAV_MISSION_INVALID_PARAM2, f"speed {p2:g} m/s is not > 0, -1 or -2"
    elif cmd == JUMP:
        first = 1 if flavour.mission_home_slot else 0
        if not (math.isfinite(p1) and int(p1) == p1 and first <= p1 < count and int(p1) != item.seq):
            return mav.MAV_MISSION_INVALID_PARAM1, f"jump target {p1:g} not in {first}..{count - 1}"
        if not (math.isfinite(p2) and int(p2) == p2 and p2 >= -1):
            return mav.MAV_MISSION_INVALID_PARAM2, f"repeat count {p2:g} is not >= -1"
    return None


@dataclass(frozen=True)
class FeedContext:
    """Where the feed stands: enough to restart it from item ``seq``."""

    seq: int
    speed_mm_s: float | None = None
    position: tuple[float, float, float] | None = None
    """Where the previous navigation item ends (model frame, mm); None: where the vehicle is."""
    jumps: tuple[tuple[int, int], ...] = ()
    """Repeats left of the DO_JUMPs already met, as (seq, left)."""
    pending: tuple[int, ...] = ()
    """DO items consumed since the last navigation item, reported reached when the next one starts."""


@dataclass(frozen=True)
class MissionTag:
    """The tag of a waypoint the executor pushed: its mission item and the feed before it."""

    seq: int
    context: FeedContext
    approach: bool = False
    """The approach of a NAV_LAND or RTL item (its reached is the touchdown, not this)."""


def item_waypoint(item: MissionItem, context: FeedContext, vehicle: Vehicle) -> Waypoint:
    """The waypoint a NAV_WAYPOINT, NAV_LOITER_TIME or NAV_DELAY item becomes, fed from ``context``.

    Latitude and longitude 0 (and every DELAY) mean where the previous item
    ended; a NaN altitude keeps the previous item's.
    """
    here = context.position if context.position is not None else vehicle.position_mm
    if item.command == DELAY:
        x, y, z = here
    else:
        if item.x or item.y:
            x, y, _ = vehicle.home.to_model(item.x / 1e7, item.y / 1e7, 0.0)
        else:
            x, y = here[0], here[1]
        z = height_mm(item, vehicle) if math.isfinite(item.z) else here[2]
    heading = acceptance = None
    if item.command == WAYPOINT:
        hold = item.param1 if math.isfinite(item.param1) else 0.0
        if math.isfinite(item.param2) and item.param2 > 0:
            acceptance = item.param2 * 1e3
        if math.isfinite(item.param4):
            heading = rad_to_steps(normalize_rad(-math.radians(item.param4)))
    else:  # LOITER_TIME, DELAY
        hold = item.param1
    return Waypoint(x, y, z, heading, speed_mm_s=context.speed_mm_s, hold_s=hold, acceptance_mm=acceptance,
                    tag=MissionTag(context.seq, context))


def past_do_item(item: MissionItem, c: FeedContext) -> FeedContext:
    """The feed after a DO_CHANGE_SPEED (its speed bound from now on) or a DO_JUMP (its counter, its target)."""
    pending = c.pending + (c.seq,)
    if item.command == CHANGE_SPEED:
        return replace(c, seq=c.seq + 1, speed_mm_s=speed_after(item, c.speed_mm_s), pending=pending)
    jumps = dict(c.jumps)
    left = jumps.get(c.seq, int(item.param2))
    if left == 0:
        return replace(c, seq=c.seq + 1, pending=pending)
    jumps[c.seq] = left - 1 if left > 0 else -1
    return replace(c, seq=int(item.param1), jumps=tuple(sorted(jumps.items())), pending=pending)


def first_outstanding_context(vehicle: Vehicle) -> FeedContext | None:
    """The feed context of the first mission waypoint still active or queued in the vehicle (None if none)."""
    for wp in vehicle.outstanding_waypoints:
        if isinstance(wp.tag, MissionTag):
            return replace(wp.tag.context, pending=())
    return None


def next_nav_command(items: tuple[MissionItem, ...], seq: int) -> int | None:
    """The command of the first navigation item from ``seq`` on, following jumps (None if none)."""
    seen = set()
    while 0 <= seq < len(items) and seq not in seen:
        seen.add(seq)
        item = items[seq]
        if item.command in NAV_COMMANDS:
            return item.command
        seq = int(item.param1) if item.command == JUMP and item.param2 != 0 else seq + 1
    return None


def context_at(items: tuple[MissionItem, ...], first: int, seq: int, jumps: tuple) -> FeedContext:
    """A feed starting at ``seq``: the speed the items before it set, from where the vehicle is."""
    speed = None
    for item in items[first:seq]:
        if item.command == CHANGE_SPEED:
            speed = speed_after(item, speed)
    return FeedContext(seq, speed, None, jumps, ())


@dataclass(frozen=True)
class ItemReached:
    """Mission item ``seq`` is done (MISSION_ITEM_REACHED)."""

    seq: int


@dataclass(frozen=True)
class CurrentChanged:
    """The current item changed to ``seq`` (MISSION_CURRENT)."""

    seq: int


@dataclass(frozen=True)
class Text:
    """Something to tell the ground stations (STATUSTEXT)."""

    severity: int
    text: str


Notice = ItemReached | CurrentChanged | Text


class StageKind(enum.Enum):
    """Where the feed stands between items."""

    FEEDING = "feeding"
    """Pushing items as flow control allows."""
    APPROACHING = "approaching"
    """Flying the approach waypoint of a NAV_LAND/RTL item; nothing more is fed."""
    APPROACHED = "approached"
    """That approach was reached: the landing starts at the next pump."""
    LANDING = "landing"
    """Landing for a NAV_LAND/RTL item; it is reached on touchdown."""
    LANDED = "landed"
    """On the ground after a mission landing: only a following NAV_TAKEOFF goes on."""


@dataclass(frozen=True)
class Stage:
    """The feed's stage and the landing item it concerns (-1 for none)."""

    kind: StageKind
    seq: int = -1


FEEDING = Stage(StageKind.FEEDING)
