"""Flies a stored MAVLink mission through the vehicle's bounded waypoint buffer.

The mission stays here; the vehicle only ever holds what its buffer can
take. :meth:`MissionExecutor.pump` (once per step, while the mission runs)
pushes the next items as flow control allows, each waypoint tagged with a
:class:`MissionTag` -- its mission sequence number and where the feed stood
-- so the vehicle's WaypointStarted/WaypointReached events map back to
MISSION_CURRENT and MISSION_ITEM_REACHED, and the feed can restart from the
item being flown after a pause, a reposition or a change of the current item.
A 1,000-item mission flies through a 16-waypoint buffer.

What each item becomes is listed in :mod:`~protocol.mavlink.mission_items`.

A mission started on the ground begins with a take-off: its NAV_TAKEOFF
item, or -- PX4 and generic, when the first item is a waypoint -- an
implicit one to the take-off altitude. DO items are reported reached when
the next navigation item starts (or when the mission ends), so every item
consumed gets its MISSION_ITEM_REACHED, the last one included.

The executor reports what happened as typed *notices* (:class:`ItemReached`,
:class:`CurrentChanged`, :class:`Text`) that the link turns into MAVLink; it
never touches bytes. Where the feed stands between items is one explicit
:class:`Stage` (feeding, approaching a landing item, landing on one, landed
by the mission), never a set of flags.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

from sitl.core.errors import DspError
from sitl.core.events import Event, PhaseChanged, WaypointReached, WaypointStarted
from sitl.core.vehicle import FlightPhase, Vehicle, Waypoint

from .dialect import mavlink as mav
from .flavour import Flavour
from .mission import MissionItem
from .mission_items import (ARRIVED_MM, CHANGE_SPEED, JUMP, LAND, RTL, TAKEOFF, CurrentChanged, FeedContext,
                            FEEDING, ItemReached, MissionTag, Notice, Stage, StageKind, Text, context_at, height_mm,
                            item_waypoint, next_nav_command, speed_after)

__all__ = ["MissionExecutor"]

log = logging.getLogger("sitl.mavlink")


class MissionExecutor:
    """Runs a stored mission on a vehicle; ``notices`` says what to report."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour) -> None:
        self.vehicle = vehicle
        self.flavour = flavour
        self.first = 1 if flavour.mission_home_slot else 0
        self.items: tuple[MissionItem, ...] = ()
        self.notices: list[Notice] = []
        self.state = mav.MISSION_STATE_NO_MISSION
        self.running = False
        self.current = self.first
        self.cursor = FeedContext(self.first)
        self.stage = FEEDING
        self.climbing: int | None = None
        """The NAV_TAKEOFF item being flown: reached when the take-off completes."""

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
        self.stage, self.climbing = FEEDING, None
        self.cursor = FeedContext(self.first)
        self._set_current(self.first)
        self.state = mav.MISSION_STATE_NOT_STARTED if self.flyable else mav.MISSION_STATE_NO_MISSION

    def first_nav_is_takeoff(self) -> bool:
        """Whether the first navigation item from the current one (following jumps) is a NAV_TAKEOFF."""
        seq = self.current if self.state != mav.MISSION_STATE_COMPLETE else self.first
        return next_nav_command(self.items, seq) == TAKEOFF

    # -- control from the link ---------------------------------------------------------------
    def start(self) -> None:
        """Run the mission (mode MISSION): from the current item, or from the start once completed."""
        if not self.flyable:
            return
        if self.state == mav.MISSION_STATE_COMPLETE:
            self.cursor = FeedContext(self.first)
            self.stage = FEEDING
            self._set_current(self.first)
        elif self.state == mav.MISSION_STATE_NOT_STARTED and not self._ours_outstanding():
            self.cursor = context_at(self.items, self.first, self.current, self.cursor.jumps)
        self.running = True
        if self.state != mav.MISSION_STATE_ACTIVE:
            self.notices.append(Text(mav.MAV_SEVERITY_INFO, "Mission started"))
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
        elif self.stage.kind in (StageKind.APPROACHING, StageKind.APPROACHED, StageKind.LANDING):
            self.cursor = context_at(self.items, self.first, self.stage.seq, self.cursor.jumps)
        if self.stage.kind is not StageKind.LANDED:
            self.stage = FEEDING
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
        if self.stage.kind is not StageKind.LANDED:
            self.stage = FEEDING
        self.cursor = context_at(self.items, self.first, seq, jumps)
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
            if self.stage.kind in (StageKind.APPROACHING, StageKind.APPROACHED):
                self.stage = FEEDING
            self.cursor = replace(restart, speed_mm_s=speed_mm_s)
        else:
            self.cursor = replace(self.cursor, speed_mm_s=speed_mm_s)

    # -- feeding ---------------------------------------------------------------------------------
    def pump(self) -> None:
        """Feed the vehicle's buffer as far as the mission and flow control allow (simulation thread)."""
        if not self.running or self.state == mav.MISSION_STATE_COMPLETE:
            return
        v = self.vehicle
        kind = self.stage.kind
        if kind is StageKind.APPROACHING:
            return
        if kind is StageKind.APPROACHED:
            self._land(self.stage.seq)
            return
        if kind is StageKind.LANDING:
            if v.phase is not FlightPhase.LANDED:
                return
            self._reached(self.stage.seq)
            self.stage = Stage(StageKind.LANDED)
        if v.phase is FlightPhase.LANDED and not v.armed:
            if self.stage.kind is not StageKind.LANDED:
                return
            if next_nav_command(self.items, self.cursor.seq) != TAKEOFF:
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
                self.cursor = replace(c, seq=c.seq + 1, speed_mm_s=speed_after(item, c.speed_mm_s),
                                      pending=c.pending + (c.seq,))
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
        self.notices.append(Text(mav.MAV_SEVERITY_WARNING, "Mission loops without a waypoint; ended"))
        self._complete()

    def _take_off(self, item: MissionItem) -> bool:
        """On the ground: take off for ``item`` (its own take-off, or an implicit one); False to wait."""
        v, c = self.vehicle, self.cursor
        if self._ours_outstanding():
            return False
        if item.command == TAKEOFF:
            height = v.takeoff_height_mm if not math.isfinite(item.z) else height_mm(item, v)
            seq = c.seq
        elif item.command in (LAND, RTL):  # nothing to do on the ground: consumed
            self._report_pending(c.pending)
            self._set_current(c.seq)
            self._reached(c.seq)
            self.cursor = replace(c, seq=c.seq + 1, pending=())
            return True
        elif self.flavour.mission_needs_takeoff_item or self.stage.kind is StageKind.LANDED:
            self._complete()
            return False
        else:
            height, seq = v.takeoff_height_mm, None
        if v.hover:
            v.set_hover(False)
        try:
            v.take_off(height)
        except DspError as exc:
            self.notices.append(Text(mav.MAV_SEVERITY_ERROR, f"Mission take-off refused: {exc.reason}"))
            self.running = False
            self.state = mav.MISSION_STATE_PAUSED
            return False
        self.stage = FEEDING
        x, y, _ = v.position_mm
        if seq is not None:
            self._report_pending(c.pending)
            self._set_current(seq)
            self.climbing = seq
            self.cursor = replace(c, seq=seq + 1, position=(x, y, height), pending=())
        else:
            self.cursor = replace(c, position=(x, y, height))
        return True

    def _push(self, item: MissionItem) -> None:
        v, c = self.vehicle, self.cursor
        wp = item_waypoint(item, c, v)
        x, y, z = wp.x_mm, wp.y_mm, wp.z_mm
        try:
            v.push_waypoint(wp)
        except DspError as exc:
            self.notices.append(Text(mav.MAV_SEVERITY_ERROR, f"Mission item {c.seq}: {exc.reason}"))
            self.cursor = replace(c, seq=c.seq + 1, pending=c.pending + (c.seq,))
            return
        self.cursor = FeedContext(c.seq + 1, c.speed_mm_s, (x, y, z), c.jumps, ())

    def _start_landing_item(self, item: MissionItem) -> None:
        """NAV_LAND or RTL: after the waypoints before it, an approach (if needed), then a landing."""
        v, c = self.vehicle, self.cursor
        if self._ours_outstanding() or v.phase is not FlightPhase.FLYING:
            return
        here = v.position_mm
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
                self.notices.append(Text(mav.MAV_SEVERITY_ERROR, f"Mission item {c.seq}: {exc.reason}"))
                self._land(c.seq)
                return
            self.stage = Stage(StageKind.APPROACHING, c.seq)
        else:
            self._land(c.seq)

    def _land(self, seq: int) -> None:
        v = self.vehicle
        if v.hover:
            v.set_hover(False)
        try:
            v.land()
        except DspError as exc:
            self.notices.append(Text(mav.MAV_SEVERITY_ERROR, f"Mission landing refused: {exc.reason}"))
        self.stage = Stage(StageKind.LANDING, seq)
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
                        if self.stage == Stage(StageKind.APPROACHING, tag.seq):
                            self.stage = Stage(StageKind.APPROACHED, tag.seq)
                    else:
                        self._reached(tag.seq)
            elif isinstance(e, PhaseChanged):
                if e.new == FlightPhase.FLYING and self.climbing is not None:
                    self._reached(self.climbing)
                    self.climbing = None

    # -- helpers ---------------------------------------------------------------------------------
    def _tags(self):
        return (wp.tag for wp in self.vehicle.outstanding_waypoints)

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

    def _set_current(self, seq: int) -> None:
        if seq != self.current:
            self.current = seq
            self.notices.append(CurrentChanged(seq))

    def _reached(self, seq: int) -> None:
        self.notices.append(ItemReached(seq))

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
        self.stage = FEEDING
        self.notices.append(Text(mav.MAV_SEVERITY_INFO, "Mission finished"))
        self.notices.append(CurrentChanged(self.current))

    def take_notices(self) -> list[Notice]:
        out, self.notices = self.notices, []
        return out
