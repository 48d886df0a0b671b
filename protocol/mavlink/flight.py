"""What the flight modes do to the vehicle: the actions of the mode machine, arming, take-off, go-to.

:class:`Flight` owns the :class:`~protocol.mavlink.modes.ModeMachine` and
the :class:`~protocol.mavlink.executor.MissionExecutor` and is the only
part of the MAVLink front-end that moves the vehicle. Every mode change goes
through :meth:`Flight.request`: the machine decides (or refuses), the
action runs, the machine commits. Hold sets the DSP's hover flag (a paused
mission keeps its place); mission feeds the stored mission; take-off, land
and return use the vehicle's take-off and landing; guided (DO_REPOSITION)
flies to one point. A landing cannot be aborted (the DSP has no such
command). The mode reported is always the one the vehicle is in, including
the automatic changes (after a take-off PX4 holds, ArduPilot stays guided).

Refusals raise :class:`~protocol.mavlink.commands.Refused` (or the vehicle's
:class:`~sitl.core.errors.DspError`) before anything changes; what the
ground stations should be told is queued as notices (:meth:`take_notices`).
"""

from __future__ import annotations

import enum
import logging
import math

from sitl.core.errors import DspError, describe
from sitl.core.events import ArmingChanged, ErrorInjected, Event, PhaseChanged, WaypointReached
from sitl.core.vehicle import FlightPhase, Vehicle, Waypoint

from .commands import ACCEPTED, DENIED, TEMPORARILY_REJECTED, Refused
from .dialect import mavlink as mav
from .executor import MissionExecutor
from .flavour import Flavour, Mode
from .mission_items import ARRIVED_MM, Notice, Text
from .modes import MODE_REQUEST, Action, ModeMachine, Request

__all__ = ["Flight", "FlightTag", "FORCE_DISARM_MAGIC"]

log = logging.getLogger("sitl.mavlink")

FORCE_DISARM_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4 and ArduPilot)."""


class FlightTag(enum.Enum):
    """Tags of the waypoints the modes push (the mission's carry a MissionTag)."""

    GUIDED = "guided"
    RTL = "rtl"


class Flight:
    """The modes and the vehicle calls behind them (simulation thread only)."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour) -> None:
        self.vehicle = vehicle
        self.flavour = flavour
        self.executor = MissionExecutor(vehicle, flavour)
        self.machine = ModeMachine(flavour.initial_mode)
        self.notices: list[Notice] = []
        self._actions = {
            Action.NOTHING: lambda: None, Action.HOLD: self._hold, Action.START_MISSION: self._start_mission,
            Action.ENTER_TAKEOFF: self._enter_takeoff, Action.TAKE_OFF: lambda: self._take_off(None),
            Action.LAND_MODE: self._land_mode, Action.LAND_NOW: self._land_now,
            Action.RETURN_MODE: self._return_mode, Action.RETURN_NOW: self._return_now,
            Action.GUIDED: self._guided, Action.AFTER_TAKEOFF: self._after_takeoff, Action.RESUME: self._resume,
        }

    @property
    def mode(self) -> Mode:
        return self.machine.mode

    def _text(self, severity: int, text: str) -> None:
        self.notices.append(Text(severity, text))

    def take_notices(self) -> list[Notice]:
        """The executor's notices and this one's, oldest first."""
        out = self.executor.take_notices() + self.notices
        self.notices = []
        return out

    # -- the machine ------------------------------------------------------------------------
    def request(self, request: Request) -> int:
        """Move the machine (raises Refused or DspError, changing nothing, if it cannot)."""
        transition = self.machine.plan(self.vehicle.phase, request)
        self._actions[transition.action]()
        previous = self.machine.commit(request, transition.mode)
        if previous is not None:
            log.info("mode %s -> %s", previous.value, self.machine.mode.value)
        return ACCEPTED

    def enter(self, mode: Mode) -> int:
        """Ask for ``mode`` (SET_MODE, DO_SET_MODE, ...)."""
        return self.request(MODE_REQUEST[mode])

    def _set_mode(self, mode: Mode) -> None:
        """A mode change an action decides itself (after a take-off, a take-off in guided)."""
        if mode is not self.machine.mode:
            log.info("mode %s -> %s", self.machine.mode.value, mode.value)
        self.machine.mode = mode

    def _react(self, request: Request) -> None:
        """A request of the vehicle's own (not a ground station's): a refusal is reported, never raised."""
        try:
            self.request(request)
        except (Refused, DspError) as exc:
            self._text(mav.MAV_SEVERITY_ERROR, exc.reason)

    # -- actions ----------------------------------------------------------------------------------
    def _hold(self) -> None:
        if self.machine.mode is Mode.MISSION:
            self.executor.pause()
        if self.vehicle.phase is not FlightPhase.LANDED:
            self.vehicle.set_hover(True)

    def _start_mission(self) -> None:
        v, ex = self.vehicle, self.executor
        if not ex.flyable:
            raise Refused(DENIED, "no mission to fly")
        if (v.phase is FlightPhase.LANDED and self.flavour.mission_needs_takeoff_item
                and not ex.first_nav_is_takeoff()):
            raise Refused(DENIED, "Auto: Missing Takeoff Cmd")
        if self._buffer_has(lambda t: isinstance(t, FlightTag)):
            v.clear_waypoints()
        self._unhover()
        ex.start()

    def _enter_takeoff(self) -> None:
        self._leave_mission()
        if self.vehicle.armed:
            self._take_off(None)

    def _land_mode(self) -> None:
        self._leave_mission()
        self._unhover()

    def _land_now(self) -> None:
        self._land_mode()
        self.vehicle.land()

    def _return_mode(self) -> None:
        self._leave_mission()
        self._unhover()

    def _return_now(self) -> None:
        self._return_mode()
        v = self.vehicle
        self._clear_buffer()
        x, y, z = v.position_mm
        if math.hypot(x, y) <= ARRIVED_MM:
            v.land()
            return
        v.push_waypoint(Waypoint(0.0, 0.0, max(z, 0.0), None, tag=FlightTag.RTL))

    def _guided(self) -> None:
        # hover where it is, or go on to the point a paused reposition was flying to
        self._leave_mission()
        if self.vehicle.phase is FlightPhase.FLYING and self._buffer_has(lambda t: t is not FlightTag.GUIDED):
            self._clear_buffer()
        self._unhover()

    def _after_takeoff(self) -> None:
        self._set_mode(self.flavour.after_takeoff)
        if self.machine.mode is Mode.HOLD:
            self.vehicle.set_hover(True)

    def _resume(self) -> None:
        resume = self.machine.resume
        if resume is not None:
            self.enter(resume)

    # -- helpers ------------------------------------------------------------------------------------
    def _unhover(self) -> None:
        if self.vehicle.hover:
            self.vehicle.set_hover(False)

    def _leave_mission(self) -> None:
        ex = self.executor
        if ex.running or self.machine.mode is Mode.MISSION or self._buffer_has(
                lambda t: not isinstance(t, FlightTag)):
            ex.suspend()

    def _buffer_has(self, predicate) -> bool:
        return any(predicate(wp.tag) for wp in self.vehicle.outstanding_waypoints)

    def _clear_buffer(self) -> None:
        if self.vehicle.outstanding_waypoints:
            self.executor.suspend()
            self.vehicle.clear_waypoints()

    def _take_off(self, height_mm: float | None) -> None:
        self._unhover()
        self._clear_buffer()
        self.vehicle.take_off(height_mm)

    # -- commands that are not mode changes -------------------------------------------------------------
    def arm(self) -> int:
        v = self.vehicle
        if v.armed:
            return ACCEPTED
        if v.phase is not FlightPhase.LANDED:
            raise Refused(DENIED, "cannot arm: not on the ground")
        v.arm()
        self.request(Request.ARMED)
        return ACCEPTED

    def disarm(self, force: bool) -> int:
        """Disarm; in the air only with ``force`` (the motors stop: it falls)."""
        v = self.vehicle
        if not v.armed:
            return ACCEPTED
        if v.phase is not FlightPhase.LANDED:
            if not force:
                raise Refused(DENIED, "cannot disarm in the air: land first (or force)")
            self._leave_mission()
        v.disarm(force)
        return ACCEPTED

    def take_off(self, height_m: float | None) -> int:
        """NAV_TAKEOFF to ``height_m`` above home (None: the take-off parameter)."""
        v = self.vehicle
        if v.phase is not FlightPhase.LANDED:
            raise Refused(DENIED, f"take-off refused: {v.phase.value}")
        if self.flavour.takeoff_needs_guided_and_armed:
            if not v.armed:
                raise Refused(TEMPORARILY_REJECTED, "Takeoff: arm first")
            if self.machine.mode is not Mode.GUIDED:
                raise Refused(TEMPORARILY_REJECTED, "Takeoff: switch to GUIDED first")
        if height_m is not None:
            limit = v.config.max_altitude_m
            if not 0 < height_m <= limit:
                raise Refused(DENIED, f"take-off altitude {height_m:g} m outside (0, {limit:g}]")
        self._leave_mission()
        if self.machine.mode is not Mode.GUIDED or not self.flavour.takeoff_needs_guided_and_armed:
            self._set_mode(Mode.TAKEOFF)
        self._take_off(None if height_m is None else height_m * 1e3)
        return ACCEPTED

    def go_to(self, waypoint: Waypoint) -> int:
        """DO_REPOSITION: guided mode, flying to ``waypoint`` (checked by the vehicle first)."""
        v = self.vehicle
        if v.phase is not FlightPhase.FLYING:
            raise Refused(TEMPORARILY_REJECTED, f"reposition refused: {v.phase.value}")
        v.check_waypoint(waypoint)
        self.enter(Mode.GUIDED)
        self._clear_buffer()
        v.push_waypoint(waypoint)
        return ACCEPTED

    def change_speed(self, speed_type: float, speed: float) -> int:
        """DO_CHANGE_SPEED: m/s > 0, -1 no change, -2 the default."""
        if speed_type not in (0.0, 1.0):
            raise Refused(DENIED, f"speed type {speed_type!r}: only air or ground speed")
        if speed == -1.0:
            return ACCEPTED
        v = self.vehicle
        if speed == -2.0:
            v.set_waypoint_speed(v.config.default_speed_mm_s)
            bound = None
        elif math.isfinite(speed) and speed > 0:
            mm_s = int(round(speed * 1e3))
            if not 1 <= mm_s <= 2**31 - 1:
                raise Refused(DENIED, f"speed {speed!r} m/s out of range")
            v.set_waypoint_speed(mm_s)
            bound = float(mm_s)
        else:
            raise Refused(DENIED, f"speed {speed!r} m/s is not > 0, -1 or -2")
        if self.machine.mode is Mode.MISSION or self.executor.running:
            self.executor.change_speed(bound)
        return ACCEPTED

    # -- the step --------------------------------------------------------------------------------------
    def before_step(self) -> None:
        """Feed the mission (mission mode, not holding)."""
        if self.machine.mode is Mode.MISSION and not self.vehicle.hover:
            self.executor.pump()

    def on_events(self, events: list[Event]) -> None:
        """The vehicle's events of one step: the executor's bookkeeping, the machine's own requests, texts."""
        self.executor.on_events(events)
        for e in events:
            if isinstance(e, PhaseChanged):
                if e.new == FlightPhase.FLYING:
                    self._react(Request.AIRBORNE)
                    self._text(mav.MAV_SEVERITY_INFO, "Takeoff complete")
                elif e.new == FlightPhase.LANDED:
                    self._text(mav.MAV_SEVERITY_INFO, "Landed")
                elif e.new == FlightPhase.LANDING:
                    self._text(mav.MAV_SEVERITY_INFO, "Landing")
            elif isinstance(e, WaypointReached):
                if e.waypoint.tag is FlightTag.RTL and self.vehicle.phase is FlightPhase.FLYING:
                    self._react(Request.HOME_REACHED)
            elif isinstance(e, ArmingChanged):
                self._text(mav.MAV_SEVERITY_INFO, "Armed" if e.armed else "Disarmed")
            elif isinstance(e, ErrorInjected):
                self._text(mav.MAV_SEVERITY_ERROR, f"DSP error {e.code} (detail {e.detail}): {describe(e.code)}")
