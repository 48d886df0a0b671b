"""Flies a stored MAVLink mission through the vehicle's bounded waypoint buffer.

The mission stays here; the vehicle only ever holds what its buffer can
take. :meth:`MissionExecutor.pump` (once per step, while the mission runs)
pushes the next items as flow control allows, each waypoint tagged with a
:class:`MissionTag` -- its mission sequence number and where the feed stood
-- so the vehicle's WaypointStarted/WaypointReached events map back to
MISSION_CURRENT and MISSION_ITEM_REACHED, and the feed can restart from the
item being flown after a pause, a reposition or a change of the current item.
A 1,000-item mission flies through a 16-waypoint buffer.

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

A mission started on the ground begins with a take-off: its NAV_TAKEOFF
item, or -- PX4 and generic, when the first item is a waypoint -- an
implicit one to the take-off altitude. DO items are reported reached when
the next navigation item starts (or when the mission ends), so every item
consumed gets its MISSION_ITEM_REACHED, the last one included.

The executor reports what happened as *notices* (``("reached", seq)``,
``("current", seq)``, ``("text", severity, text)``) that the link turns
into MAVLink; it never touches bytes.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

from model.units import normalize_rad, rad_to_steps
from sitl.core.errors import DspError
from sitl.core.events import Event, PhaseChanged, WaypointReached, WaypointStarted
from sitl.core.vehicle import FlightPhase, Vehicle, Waypoint

from .dialect import mavlink as mav
from .flavour import Flavour
from .mission import GLOBAL_FRAMES, MissionItem

__all__ = ["MissionExecutor", "MissionTag", "FeedContext", "check_item", "SUPPORTED_COMMANDS",
           "NAV_COMMANDS"]

log = logging.getLogger("sitl.mavlink")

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


# -- checking items as they arrive --------------------------------------------------------
def check_item(item: MissionItem, count: int, vehicle: Vehicle, flavour: Flavour) -> tuple[int, str] | None:
    """None if ``vehicle`` can fly ``item`` of a ``count``-item mission, else (MAV_MISSION_RESULT, reason)."""
    if flavour.mission_home_slot and item.seq == 0:
        return None  # ArduPilot's home slot: stored, never flown
    cmd = item.command
    if cmd not in SUPPORTED_COMMANDS:
        return mav.MAV_MISSION_UNSUPPORTED, f"{_command_name(cmd)} not supported"
    p1, p2 = item.param1, item.param2
    if cmd in _POSITIONED:
        if item.frame not in _RELATIVE_FRAMES | _AMSL_FRAMES:
            return mav.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported"
        if item.frame not in GLOBAL_FRAMES:
            return mav.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported"
        if not -900_000_000 <= item.x <= 900_000_000:
            return mav.MAV_MISSION_INVALID_PARAM5_X, f"latitude {item.x / 1e7:g} out of range"
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mav.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {item.y / 1e7:g} out of range"
        if item.x or item.y:
            x, y, _ = vehicle.home.to_model(item.x / 1e7, item.y / 1e7, 0.0)
            limit = vehicle.config.max_distance_m
            if math.hypot(x, y) > limit * 1e3:
                return mav.MAV_MISSION_INVALID_PARAM5_X, f"more than {limit:g} m from home"
        if cmd == TAKEOFF and not math.isfinite(item.z):
            pass  # NaN: the take-off parameter
        elif cmd != LAND:
            z_mm = _height_mm(item, vehicle)
            limit = vehicle.config.max_altitude_m
            if not math.isfinite(z_mm) or not (0 < z_mm if cmd == TAKEOFF else 0 <= z_mm) or z_mm > limit * 1e3:
                return mav.MAV_MISSION_INVALID_PARAM7, f"altitude {item.z:g} m outside 0..{limit:g} m"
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


def _nan_or(value: float, ok) -> bool:
    return math.isnan(value) or (math.isfinite(value) and ok(value))


def _height_mm(item: MissionItem, vehicle: Vehicle) -> float:
    """The item's altitude as height above home (mm)."""
    if item.frame in _AMSL_FRAMES:
        return (item.z - vehicle.home.alt_m) * 1e3
    return item.z * 1e3


# -- feeding ----------------------------------------------------------------------------------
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


class MissionExecutor:
    """Runs a stored mission on a vehicle; ``notices`` says what to report."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour) -> None:
        self.vehicle = vehicle
        self.flavour = flavour
        self.first = 1 if flavour.mission_home_slot else 0
        self.items: tuple[MissionItem, ...] = ()
        self.notices: list[tuple] = []
        self.state = mav.MISSION_STATE_NO_MISSION
        self.running = False
        self.current = self.first
        self.cursor = FeedContext(self.first)
        self._barrier: tuple[str, int] | None = None  # ("approach" | "land", seq)
        self._land_due: int | None = None
        self._takeoff_seq: int | None = None
        self._after_landing = False

    # -- the stored mission ---------------------------------------------------------------
    @property
    def flyable(self) -> bool:
        """Whether the mission has anything to fly (ArduPilot's home slot alone is not)."""
        return len(self.items) > self.first

    @property
    def total(self) -> int:
        """MISSION_CURRENT's total: the items, without ArduPilot's home slot; UINT16_MAX if none."""
        return len(self.items) - self.first if self.flyable else 0xFFFF

    def load(self, items: tuple[MissionItem, ...]) -> None:
        """A new mission (an upload completed, or a clear): any mission flight stops."""
        self._drop_ours()
        self.items = tuple(items)
        self.running = False
        self._barrier = self._land_due = self._takeoff_seq = None
        self._after_landing = False
        self.cursor = FeedContext(self.first)
        self._set_current(self.first)
        self.state = mav.MISSION_STATE_NOT_STARTED if self.flyable else mav.MISSION_STATE_NO_MISSION

    def first_nav_is_takeoff(self) -> bool:
        """Whether the first navigation item from the current one (following jumps) is a NAV_TAKEOFF."""
        seq = self.current if self.state != mav.MISSION_STATE_COMPLETE else self.first
        return self._next_nav_command(seq) == TAKEOFF

    def _next_nav_command(self, seq: int) -> int | None:
        seen = set()
        while 0 <= seq < len(self.items) and seq not in seen:
            seen.add(seq)
            item = self.items[seq]
            if item.command in NAV_COMMANDS:
                return item.command
            seq = int(item.param1) if item.command == JUMP and item.param2 != 0 else seq + 1
        return None

    # -- control from the link ---------------------------------------------------------------
    def start(self) -> None:
        """Run the mission (mode MISSION): from the current item, or from the start once completed."""
        if not self.flyable:
            return
        if self.state == mav.MISSION_STATE_COMPLETE:
            self.cursor = FeedContext(self.first)
            self._barrier = None
            self._set_current(self.first)
        elif self.state == mav.MISSION_STATE_NOT_STARTED and not self._ours_outstanding():
            self.cursor = self._context_at(self.current, self.cursor.jumps)
        self.running = True
        if self.state != mav.MISSION_STATE_ACTIVE:
            self.notices.append(("text", mav.MAV_SEVERITY_INFO, "Mission started"))
        self.state = mav.MISSION_STATE_ACTIVE

    def pause(self) -> None:
        """Hold (the link sets the hover flag): the waypoints in the buffer stay for the resume."""
        self.running = False
        if self.state == mav.MISSION_STATE_ACTIVE:
            self.state = mav.MISSION_STATE_PAUSED

    def suspend(self) -> None:
        """Another mode takes the vehicle: the mission's waypoints leave the buffer; it resumes at the current item."""
        self.running = False
        restart = self._first_outstanding_context()
        self._drop_ours()
        if restart is not None:
            self.cursor = restart
        elif self._barrier is not None:
            self.cursor = self._context_at(self._barrier[1], self.cursor.jumps)
        self._barrier = self._land_due = None
        if self.state == mav.MISSION_STATE_ACTIVE:
            self.state = mav.MISSION_STATE_PAUSED

    def set_current(self, seq: int, reset: bool = False) -> str | None:
        """DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT; None if done, else the reason it is refused.

        ``seq`` -1 keeps the current item (with ``reset``: only the jump counters restart).
        """
        if seq == -1:
            seq = self.current
        if not self.first <= seq < len(self.items):
            return f"no mission item {seq} (mission has {len(self.items)})"
        jumps = () if reset else self.cursor.jumps
        was_running = self.running
        self._drop_ours()
        self._barrier = self._land_due = None
        self.cursor = self._context_at(seq, jumps)
        self._set_current(seq)
        if self.state == mav.MISSION_STATE_COMPLETE or reset:
            self.state = mav.MISSION_STATE_ACTIVE if was_running else mav.MISSION_STATE_PAUSED
        self.running = was_running
        return None

    def change_speed(self, speed_mm_s: float | None) -> None:
        """DO_CHANGE_SPEED as a command: from the item being flown on, until the next speed item.

        The waypoints already in the buffer carry their speed, so they are
        fed again from the current one with the new speed.
        """
        restart = self._first_outstanding_context()
        if restart is not None:
            self._drop_ours()
            if self._barrier is not None and self._barrier[0] == "approach":
                self._barrier = self._land_due = None
            self.cursor = replace(restart, speed_mm_s=speed_mm_s)
        else:
            self.cursor = replace(self.cursor, speed_mm_s=speed_mm_s)

    # -- feeding ---------------------------------------------------------------------------------
    def pump(self) -> None:
        """Feed the vehicle's buffer as far as the mission and flow control allow (simulation thread)."""
        if not self.running or self.state == mav.MISSION_STATE_COMPLETE:
            return
        v = self.vehicle
        if self._barrier is not None:
            kind, seq = self._barrier
            if kind == "approach":
                if self._land_due is None:
                    return
                self._land(seq)
                return
            if v.phase is not FlightPhase.LANDED:
                return
            self._barrier = None
            self._reached(seq)
            self._after_landing = True
        if v.phase is FlightPhase.LANDED and not v.armed:
            if not self._after_landing:
                return
            if self._next_nav_command(self.cursor.seq) != TAKEOFF:
                self._complete()
                return
        if v.phase is FlightPhase.LANDING:
            return
        guard = 4 * len(self.items) + 16
        while guard > 0:
            guard -= 1
            c = self.cursor
            if c.seq >= len(self.items):
                if not self._ours_outstanding():
                    self._complete()
                return
            item = self.items[c.seq]
            cmd = item.command
            if cmd == CHANGE_SPEED:
                speed = c.speed_mm_s
                if item.param1 in (0.0, 1.0):
                    speed = None if item.param2 == -2.0 else speed if item.param2 == -1.0 else item.param2 * 1e3
                self.cursor = replace(c, seq=c.seq + 1, speed_mm_s=speed, pending=c.pending + (c.seq,))
                continue
            if cmd == JUMP:
                jumps = dict(c.jumps)
                left = jumps.get(c.seq, int(item.param2))
                if left != 0:
                    jumps[c.seq] = left - 1 if left > 0 else -1
                    nxt = int(item.param1)
                else:
                    nxt = c.seq + 1
                self.cursor = replace(c, seq=nxt, jumps=tuple(sorted(jumps.items())), pending=c.pending + (c.seq,))
                continue
            if v.phase is FlightPhase.LANDED:
                if not self._take_off(item):
                    return
                continue
            if cmd == TAKEOFF:  # airborne: passed
                self.cursor = replace(c, seq=c.seq + 1, pending=c.pending + (c.seq,))
                continue
            if cmd in (LAND, RTL):
                self._start_landing_item(item)
                return
            if not v.may_send:
                return
            self._push(item)
        self.notices.append(("text", mav.MAV_SEVERITY_WARNING, "Mission loops without a waypoint; ended"))
        self._complete()

    def _take_off(self, item: MissionItem) -> bool:
        """On the ground: take off for ``item`` (its own take-off, or an implicit one); False to wait."""
        v, c = self.vehicle, self.cursor
        if self._ours_outstanding():
            return False
        if item.command == TAKEOFF:
            height = v.takeoff_height_mm if not math.isfinite(item.z) else _height_mm(item, v)
            seq = c.seq
        elif item.command in (LAND, RTL):  # nothing to do on the ground: consumed
            self._report_pending(c.pending)
            self._set_current(c.seq)
            self._reached(c.seq)
            self.cursor = replace(c, seq=c.seq + 1, pending=())
            return True
        elif self.flavour.mission_needs_takeoff_item or self._after_landing:
            self._complete()
            return False
        else:
            height, seq = v.takeoff_height_mm, None
        if v.hover:
            v.set_hover(False)
        try:
            v.take_off(height)
        except DspError as exc:
            self.notices.append(("text", mav.MAV_SEVERITY_ERROR, f"Mission take-off refused: {exc.reason}"[:50]))
            self.running = False
            self.state = mav.MISSION_STATE_PAUSED
            return False
        self._after_landing = False
        x, y = v.airframe.outputs()[:2]
        if seq is not None:
            self._report_pending(c.pending)
            self._set_current(seq)
            self._takeoff_seq = seq
            self.cursor = replace(c, seq=seq + 1, position=(x, y, height), pending=())
        else:
            self.cursor = replace(c, position=(x, y, height))
        return True

    def _resolve(self, item: MissionItem) -> tuple[float, float, float]:
        """The model-frame target of a positioned item (0, 0 = where the previous item ended)."""
        v, c = self.vehicle, self.cursor
        here = c.position if c.position is not None else tuple(v.airframe.outputs()[:3])
        if item.x or item.y:
            x, y, _ = v.home.to_model(item.x / 1e7, item.y / 1e7, 0.0)
        else:
            x, y = here[0], here[1]
        if item.command == DELAY:
            return here[0], here[1], here[2]
        z = _height_mm(item, v) if math.isfinite(item.z) else here[2]
        return x, y, z

    def _push(self, item: MissionItem) -> None:
        v, c = self.vehicle, self.cursor
        x, y, z = self._resolve(item)
        heading = None
        hold = 0.0
        acceptance = None
        if item.command == WAYPOINT:
            hold = item.param1 if math.isfinite(item.param1) else 0.0
            if math.isfinite(item.param2) and item.param2 > 0:
                acceptance = item.param2 * 1e3
            if math.isfinite(item.param4):
                heading = rad_to_steps(normalize_rad(-math.radians(item.param4)))
        else:  # LOITER_TIME, DELAY
            hold = item.param1
        tag = MissionTag(c.seq, c)
        wp = Waypoint(x, y, z, heading, speed_mm_s=c.speed_mm_s, hold_s=hold, acceptance_mm=acceptance, tag=tag)
        try:
            v.push_waypoint(wp)
        except DspError as exc:
            self.notices.append(("text", mav.MAV_SEVERITY_ERROR, f"Mission item {c.seq}: {exc.reason}"[:50]))
            self.cursor = replace(c, seq=c.seq + 1, pending=c.pending + (c.seq,))
            return
        self.cursor = FeedContext(c.seq + 1, c.speed_mm_s, (x, y, z), c.jumps, ())

    def _start_landing_item(self, item: MissionItem) -> None:
        """NAV_LAND or RTL: after the waypoints before it, an approach (if needed), then a landing."""
        v, c = self.vehicle, self.cursor
        if self._ours_outstanding() or v.phase is not FlightPhase.FLYING:
            return
        here = v.airframe.outputs()
        z = c.position[2] if c.position is not None else here[2]
        if item.command == RTL:
            target = (0.0, 0.0)
        elif item.x or item.y:
            target = v.home.to_model(item.x / 1e7, item.y / 1e7, 0.0)[:2]
        else:
            target = None
        self._report_pending(c.pending)
        self._set_current(c.seq)
        self.cursor = replace(c, pending=())
        if target is not None and math.hypot(target[0] - here[0], target[1] - here[1]) > ARRIVED_MM:
            tag = MissionTag(c.seq, replace(c, pending=()), approach=True)
            try:
                v.push_waypoint(Waypoint(target[0], target[1], max(z, 0.0), None, speed_mm_s=c.speed_mm_s,
                                         tag=tag))
            except DspError as exc:
                self.notices.append(("text", mav.MAV_SEVERITY_ERROR, f"Mission item {c.seq}: {exc.reason}"[:50]))
                self._land(c.seq)
                return
            self._barrier = ("approach", c.seq)
            self._land_due = None
        else:
            self._land(c.seq)

    def _land(self, seq: int) -> None:
        v = self.vehicle
        if v.hover:
            v.set_hover(False)
        try:
            v.land()
        except DspError as exc:
            self.notices.append(("text", mav.MAV_SEVERITY_ERROR, f"Mission landing refused: {exc.reason}"[:50]))
        self._barrier = ("land", seq)
        self._land_due = None
        self.cursor = FeedContext(seq + 1, self.cursor.speed_mm_s, None, self.cursor.jumps, ())

    # -- vehicle events -------------------------------------------------------------------------
    def on_events(self, events: list[Event]) -> None:
        """Map the vehicle's events of one step to notices (simulation thread)."""
        for e in events:
            if isinstance(e, WaypointStarted):
                tag = e.waypoint.tag
                if isinstance(tag, MissionTag) and not tag.approach:
                    self._report_pending(tag.context.pending)
                    self._set_current(tag.seq)
            elif isinstance(e, WaypointReached):
                tag = e.waypoint.tag
                if isinstance(tag, MissionTag):
                    if tag.approach:
                        if self._barrier == ("approach", tag.seq):
                            self._land_due = tag.seq
                    else:
                        self._reached(tag.seq)
            elif isinstance(e, PhaseChanged):
                if e.new == FlightPhase.FLYING.value and self._takeoff_seq is not None:
                    self._reached(self._takeoff_seq)
                    self._takeoff_seq = None

    # -- helpers ---------------------------------------------------------------------------------
    def _tags(self):
        v = self.vehicle
        if v.active is not None:
            yield v.active.tag
        for wp in v.buffer:
            yield wp.tag

    def _ours_outstanding(self) -> bool:
        return any(isinstance(t, MissionTag) for t in self._tags())

    def _first_outstanding_context(self) -> FeedContext | None:
        for t in self._tags():
            if isinstance(t, MissionTag):
                return replace(t.context, pending=())
        return None

    def _drop_ours(self) -> None:
        if self._ours_outstanding():
            self.vehicle.clear_waypoints()

    def _context_at(self, seq: int, jumps: tuple) -> FeedContext:
        """A feed starting at ``seq``: the speed the items before it set, from where the vehicle is."""
        speed = None
        for item in self.items[self.first:seq]:
            if item.command == CHANGE_SPEED and item.param1 in (0.0, 1.0):
                speed = None if item.param2 == -2.0 else speed if item.param2 == -1.0 else item.param2 * 1e3
        return FeedContext(seq, speed, None, jumps, ())

    def _set_current(self, seq: int) -> None:
        if seq != self.current:
            self.current = seq
            self.notices.append(("current", seq))

    def _reached(self, seq: int) -> None:
        self.notices.append(("reached", seq))

    def _report_pending(self, pending: tuple[int, ...]) -> None:
        for seq in pending:
            self._reached(seq)

    def _complete(self) -> None:
        self._report_pending(self.cursor.pending)
        self.cursor = replace(self.cursor, pending=())
        last = len(self.items) - 1
        if self.current != last and self.cursor.seq >= len(self.items):
            self._set_current(last)
        self.state = mav.MISSION_STATE_COMPLETE
        self._after_landing = False
        self.notices.append(("text", mav.MAV_SEVERITY_INFO, "Mission finished"))
        self.notices.append(("current", self.current))

    def take_notices(self) -> list[tuple]:
        out, self.notices = self.notices, []
        return out
