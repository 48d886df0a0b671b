"""The DSP's logic: virtual ports, the waypoint buffer and flow control, hover,
take-off and landing, errors and DSP time -- one object driven by typed calls.

This is the simulator's vehicle core. It knows nothing of bytes: the DSP and
MAVLink transports translate their messages into these calls and report the
:class:`~sitl.core.errors.DspError` a refused call raises. The semantics follow
``dsp-protocol.md``: a bounded buffer whose fullness is the flow-control
flag, the waypoint-speed port applying to the waypoint flown now, ``flying``
set only when a take-off is complete and cleared only on touchdown.

Units: the model frame (x North, y West, z Up, mm) inside; the DSP's units
(1e-7 deg, mm, mm/s, rad, rad/s, rpm) in :class:`DspState`.
"""

from __future__ import annotations

import enum
import functools
import math
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import NamedTuple

from model.airframe import Airframe
from model.params import EnvelopeParams, GuidanceParams
from model.wind import Gust, WindField, WindParams
from model.units import W360, Home, normalize_rad, normalize_steps, rad_to_steps, steps_to_rad
from sitl.core import events as ev
from sitl.core.errors import DspError, ErrorCode
from sitl.core.failsafe import TRANSITIONS, FailsafeAction, FailsafeCause, FailsafeParams, LinkAction
from sitl.core.faults import Failure, FailureType, FailureUnit, FaultSet, HealthBit

__all__ = ["Vehicle", "Watch", "MAX_BUFFER_CAPACITY", "VehicleConfig", "Waypoint", "DspState", "FlightPhase", "LANDING_TARGET_MM"]

_STRENGTH = {FailsafeAction.NONE: 0, FailsafeAction.HOVER: 1, FailsafeAction.RETURNING: 2, FailsafeAction.LANDING: 3}
"""Which failsafe stage overrides which: land > return home > hover."""
_CRITICAL = (FailureUnit.ENGINE, FailureUnit.TAIL_ROTOR, FailureUnit.ATTITUDE_SENSOR)
"""Failures that leave no choice but to land at once."""

PASS_THROUGH_TURN_DEG = 45.0
"""The sharpest turn a path (or its heading) may take at a waypoint without stopping there."""
_PASS_THROUGH_COS = math.cos(math.radians(PASS_THROUGH_TURN_DEG))

_STEPS_PER_DEG = W360 / 360.0
MAX_BUFFER_CAPACITY = 255
"""The most waypoints the buffer may be configured to hold (the DSP's queued count is a byte)."""

LANDING_TARGET_MM = -500.0
"""A landing descends towards this height, below the ground, so touchdown is certain."""


class FlightPhase(str, enum.Enum):
    LANDED = "landed"
    TAKING_OFF = "taking_off"
    FLYING = "flying"
    LANDING = "landing"


_FLYING, _LANDED, _TAKING_OFF, _LANDING = (FlightPhase.FLYING, FlightPhase.LANDED, FlightPhase.TAKING_OFF,
                                           FlightPhase.LANDING)
_NO_FAILSAFE, _RETURNING = FailsafeAction.NONE, FailsafeAction.RETURNING

@dataclass(frozen=True)
class VehicleConfig:
    """The DSP's own settings.

    ``buffer_capacity``: waypoints the buffer holds (flow control drops to 0
    when full). ``period_ms``: the control period. ``default_speed_mm_s``:
    the waypoint-speed port at start-up. ``max_distance_m`` and
    ``max_altitude_m``: waypoints further from home or higher are refused
    with error 10.
    """

    buffer_capacity: int = 16
    period_ms: int = 50
    default_speed_mm_s: int = 1000
    max_distance_m: float = 20000.0
    max_altitude_m: float = 1000.0

    def __post_init__(self) -> None:
        if not (isinstance(self.buffer_capacity, int) and 1 <= self.buffer_capacity <= MAX_BUFFER_CAPACITY):
            raise ValueError(f"buffer_capacity must be an integer in 1..{MAX_BUFFER_CAPACITY}, "
                             f"got {self.buffer_capacity!r}")
        if not (isinstance(self.period_ms, int) and 1 <= self.period_ms <= 1000):
            raise ValueError(f"period_ms must be an integer in 1..1000, got {self.period_ms!r}")
        if not (isinstance(self.default_speed_mm_s, int) and 1 <= self.default_speed_mm_s <= 2**31 - 1):
            raise ValueError(f"default_speed_mm_s must be an integer in 1..2^31-1, got {self.default_speed_mm_s!r}")
        for name in ("max_distance_m", "max_altitude_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class Waypoint:
    """A target in the model frame (mm) with its heading (steps; None keeps the yaw).

    ``speed_mm_s`` binds a speed to this waypoint (None: the waypoint-speed
    port in force while it is flown, as the real DSP does); ``hold_s`` is a
    hover at the waypoint before the next one; ``acceptance_mm`` replaces the
    tolerance box by a horizontal radius; ``tag`` is the transport's own
    (e.g. a MAVLink mission sequence number); ``seq`` is assigned on acceptance.
    """

    x_mm: float
    y_mm: float
    z_mm: float
    heading_steps: float | None = None
    speed_mm_s: float | None = None
    hold_s: float = 0.0
    acceptance_mm: float | None = None
    tag: object = None
    seq: int = -1

    @functools.cached_property
    def vertex(self) -> tuple[float, float, float, float | None]:
        """(x, y, z mm, heading steps or None): the waypoint as the airframe's orders take it."""
        return (self.x_mm, self.y_mm, self.z_mm, self.heading_steps)


@dataclass(frozen=True)
class DspState:
    """The DSP's state message content (``dsp-protocol.md``, state groups), in its units."""

    dsp_time_ms: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    v_north_mm_s: int
    v_east_mm_s: int
    v_up_mm_s: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    wx_rad_s: float
    wy_rad_s: float
    wz_rad_s: float
    rotor_rpm: int
    servos: tuple[int, int, int, int, int]
    flying: bool
    waypoint_reached: bool
    hover: bool
    queued: int
    capacity: int
    faults: int = 0
    """The health group's fault bits (``sitl.core.faults.HealthBit``)."""
    failsafe: int = 0
    """The health group's failsafe stage (``sitl.core.failsafe.FailsafeAction``)."""


@dataclass
class _LinkWatch:
    """A ground link whose silence for ``timeout_ms`` counts as lost (from its first frame on)."""

    timeout_ms: int
    action: LinkAction
    last_ms: int | None = None
    lost: bool = False


def _clamp_int(value: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(round(value))))


class Watch(NamedTuple):
    """When a vehicle's logic must run again (:meth:`Vehicle.watch`); steps count as ``Vehicle.steps``.

    After each step the logic (:meth:`Vehicle.end_step`, then the next
    :meth:`Vehicle.begin_step`) must run when ``at_step`` steps have been
    flown (``math.inf``: never by itself), when ``arrived`` is set and the
    airframe arrived, when ``ground`` is set and it is on the ground, or when
    ``crash`` is set and the step touched down faster than
    ``crash_speed_mm_s`` or tilted beyond ``crash_tilt_steps``. Otherwise
    the logic would do nothing and the step may be flown by the airframe alone.
    """

    arrived: bool
    ground: bool
    crash: bool
    at_step: float
    crash_speed_mm_s: float
    crash_tilt_steps: float


class Vehicle:
    """The simulated DSP and its helicopter.

    Refused calls raise :class:`DspError` with the protocol's code and detail
    and change nothing. ``step()`` advances one control period.
    """

    def __init__(self, airframe: Airframe, *, home: Home, config: VehicleConfig = VehicleConfig(),
                 guidance: GuidanceParams = GuidanceParams(), wind: WindField | None = None,
                 failsafe: FailsafeParams = FailsafeParams(), robot_id: int = 1,
                 envelope: EnvelopeParams = EnvelopeParams()) -> None:
        self.airframe = airframe
        self.home = home
        self.config = config
        self.guidance = guidance
        self.envelope = envelope
        self._speed_requested: float | None = None  # the speed last put in force, as asked
        self.wind = wind
        """The air the helicopter flies in (``model.wind``), None for none; the airframe samples it
        every step (:meth:`~model.airframe.Airframe.fly_in`)."""
        airframe.fly_in(wind)
        self.robot_id = robot_id
        self.period_ms = config.period_ms
        self.steps = 0
        self.waypoint_speed_mm_s = config.default_speed_mm_s
        self.phase = FlightPhase.FLYING if not airframe.on_ground else FlightPhase.LANDED
        self.armed = self.phase is FlightPhase.FLYING
        self.hover = False
        self.buffer: deque[Waypoint] = deque()
        self.active: Waypoint | None = None
        self._last_reached = False
        self._hold_until_ms: int | None = None
        self._leg_end: tuple[float, float] | None = None  # the last waypoint flown to: where the next leg starts
        self._active_start: tuple[float, float] | None = None  # where the leg to the active waypoint began
        self._chain: list[Waypoint] = []  # the queued waypoints the active one flows into (_chain_from)
        self._chain_open = False  # the chain runs to the end of the buffer: a new waypoint may extend it
        self._next_seq = 0
        self.events: list[ev.Event] = []
        self._may_send = True
        self.failsafe_params = failsafe
        self.faults = FaultSet()
        """The failures injected and in force (``sitl.core.faults``)."""
        self.failsafe = FailsafeAction.NONE
        """The failsafe stage reached (the health group's ``failsafe``)."""
        self.failsafe_cause: FailsafeCause | None = None
        self.crashed = False
        """Crashed: motors off, every command refused until restart."""
        self._failsafe_next_ms: int | None = None
        self._failure_ends_ms: dict = {}
        self._links: dict[str, _LinkWatch] = {}
        self._health = 0

    # -- time ---------------------------------------------------------------
    @property
    def dsp_time_ms(self) -> int:
        """Milliseconds of simulated time since start (wraps as u32 on the wire)."""
        return self.steps * self.period_ms

    @property
    def time_s(self) -> float:
        return self.steps * self.period_ms / 1000.0

    # -- status ---------------------------------------------------------------
    @property
    def flying(self) -> bool:
        return self.phase in (FlightPhase.FLYING, FlightPhase.LANDING)

    @property
    def taking_off(self) -> bool:
        """A take-off is under way (the DSP's port 10121 reads 1)."""
        return self.phase is FlightPhase.TAKING_OFF

    @property
    def landing(self) -> bool:
        """A landing is under way (the DSP's port 10122 reads 1)."""
        return self.phase is FlightPhase.LANDING

    @property
    def takeoff_height_mm(self) -> float:
        """Height of a take-off without an explicit one (mm): the guidance's, its one owner."""
        return self.guidance.takeoff_height_mm

    @property
    def takeoff_target_mm(self) -> float | None:
        """The height the take-off under way climbs to (mm); None when not taking off."""
        return self._target_height_mm if self.phase is FlightPhase.TAKING_OFF else None

    @property
    def queued_waypoints(self) -> tuple[Waypoint, ...]:
        """The waypoints waiting in the buffer, oldest first (read-only copy; not the active one)."""
        return tuple(self.buffer)

    @property
    def outstanding_waypoints(self) -> tuple[Waypoint, ...]:
        """The active waypoint (if any) followed by the queued ones."""
        return ((self.active,) if self.active is not None else ()) + tuple(self.buffer)

    @property
    def position_mm(self) -> tuple[float, float, float]:
        """Where the vehicle believes it is (its estimate; the truth with ``--estimator truth``):
        model frame, x North, y West, z Up, mm. What every ground-facing report uses."""
        x, y, z = self.airframe.estimated_outputs()[:3]
        return float(x), float(y), float(z)

    @property
    def capacity(self) -> int:
        return self.config.buffer_capacity

    @property
    def queued(self) -> int:
        return len(self.buffer)

    @property
    def may_send(self) -> bool:
        """The flow-control flag: the buffer has room for another waypoint."""
        return len(self.buffer) < self.config.buffer_capacity

    @property
    def waypoint_reached(self) -> bool:
        """The last waypoint received has been reached (nothing active or queued after it)."""
        return self._last_reached and self.active is None and not self.buffer

    def _emit(self, event_type, *args) -> None:
        self.events.append(event_type(self.dsp_time_ms, *args))

    def take_events(self) -> list[ev.Event]:
        """The events since the last call, oldest first."""
        out, self.events = self.events, []
        return out

    def _set_phase(self, phase: FlightPhase) -> None:
        if phase is not self.phase:
            old, self.phase = self.phase, phase
            self._emit(ev.PhaseChanged, old.value, phase.value)

    def _set_armed(self, armed: bool) -> None:
        if armed != self.armed:
            self.armed = armed
            self._emit(ev.ArmingChanged, armed)

    def _check_flow(self) -> None:
        may = self.may_send
        if may != self._may_send:
            self._may_send = may
            self._emit(ev.FlowControlChanged, may)

    def retune(self, *, buffer_capacity: int | None = None, guidance: GuidanceParams | None = None,
               servo_alpha: float | None = None, envelope: EnvelopeParams | None = None) -> None:
        """Change settings in flight (a ground station's parameters), from the next step on.

        Each value is validated by the dataclass that owns it; a refused one
        raises ValueError and changes nothing. A smaller buffer keeps every
        waypoint already accepted: flow control stays 0 until it has drained.
        """
        config = self.config if buffer_capacity is None else replace(self.config, buffer_capacity=buffer_capacity)
        guidance = self.guidance if guidance is None else guidance
        old_alpha = self.airframe.servo_alpha
        self.airframe.retune(guidance, servo_alpha, envelope)
        changes = [*_changed(self.config, config), *_changed(self.guidance, guidance),
                   *_changed(self.envelope, envelope or self.envelope)]
        if servo_alpha is not None and servo_alpha != old_alpha:
            changes.append(f"servo_alpha {_shown(old_alpha)} -> {_shown(servo_alpha)}")
        self.config, self.guidance = config, guidance
        if envelope is not None:
            self.envelope = envelope
            self._speed_requested = None  # judge the speed in force against the new envelope
        if changes:  # (whoever shows or records the settings hears of it: the recorder's target box)
            self._emit(ev.Retuned, "retuned: " + ", ".join(changes))
        self._check_flow()

    # -- settings -------------------------------------------------------------
    def set_waypoint_speed(self, speed_mm_s: int) -> None:
        """The waypoint speed (the DSP's port 10119): mm/s, > 0; applies to the waypoint flown now."""
        self._refuse_if_crashed()
        if not (isinstance(speed_mm_s, int) and 1 <= speed_mm_s <= 2**31 - 1):
            raise DspError(ErrorCode.VALUE_OUT_OF_RANGE, 0,
                           f"waypoint speed must be 1..2^31-1 mm/s, got {speed_mm_s}")
        self.waypoint_speed_mm_s = speed_mm_s

    # -- arming, take-off and landing -------------------------------------------
    def arm(self) -> None:
        """Arm the motors; only on the ground (the DSP arms by itself on take-off)."""
        self._refuse_if_crashed()
        if self.phase is not FlightPhase.LANDED:
            raise DspError(ErrorCode.TAKEOFF_REFUSED, 0, "already in the air")
        self._set_armed(True)

    def disarm(self, force: bool = False) -> None:
        """Disarm on the ground; in the air only with ``force`` (the motors stop: it falls)."""
        if self.phase is FlightPhase.LANDED:
            self._set_armed(False)
            return
        if not force:
            raise DspError(ErrorCode.LANDING_REFUSED, 0, "in the air: land first or force")
        self._drop_waypoints()
        self.airframe.idle()
        self._set_phase(FlightPhase.LANDING)
        self._set_armed(False)

    def take_off(self, height_mm: float | None = None) -> None:
        """Climb to ``height_mm`` (default: the take-off height); only on the ground. Ends a hover."""
        self._refuse_if_crashed()
        if self.phase is not FlightPhase.LANDED:
            raise DspError(ErrorCode.TAKEOFF_REFUSED, 0, f"take-off refused: {self.phase.value}")
        height = self.takeoff_height_mm if height_mm is None else height_mm
        if not (math.isfinite(height) and 0 < height <= self.config.max_altitude_m * 1e3):
            raise DspError(ErrorCode.VALUE_OUT_OF_RANGE, 0,
                           f"take-off height {height} mm outside (0, {self.config.max_altitude_m * 1e3:g}]")
        self._clear_hover()
        self._set_armed(True)
        self._target_height_mm = height
        self._set_phase(FlightPhase.TAKING_OFF)
        self.airframe.vertical(height)

    def land(self) -> None:
        """Land where the vehicle is, dropping every waypoint; only while flying. Ends a hover.

        Asking again while already landing changes nothing.
        """
        self._refuse_if_crashed()
        if self.phase is FlightPhase.LANDING:
            return
        if self.phase is not FlightPhase.FLYING:
            raise DspError(ErrorCode.LANDING_REFUSED, 0, f"landing refused: {self.phase.value}")
        self._drop_waypoints()
        self._clear_hover()
        self._set_phase(FlightPhase.LANDING)
        self.airframe.vertical(LANDING_TARGET_MM)

    # -- hover, resume, clear -------------------------------------------------
    def set_hover(self, hover: bool) -> None:
        """HOVER (True): hold around the current position, keep all waypoints; RESUME (False)."""
        self._refuse_if_crashed()
        if hover == self.hover:
            return
        self.hover = hover
        self._emit(ev.HoverChanged, hover)
        if self.phase is FlightPhase.LANDED:
            return
        if hover:
            self.airframe.hold()
        else:
            self._resume_order()

    def _clear_hover(self) -> None:
        # take-off and landing are explicit orders: they end a hover
        if self.hover:
            self.hover = False
            self._emit(ev.HoverChanged, False)

    def _resume_order(self) -> None:
        if self.phase is FlightPhase.TAKING_OFF:
            self.airframe.vertical(self._target_height_mm)
        elif self.phase is FlightPhase.LANDING and self.armed:
            self.airframe.vertical(LANDING_TARGET_MM)
        elif self.phase is FlightPhase.FLYING and self.active is not None:
            self._fly_to(self.active, self._active_start)

    def clear_waypoints(self) -> int:
        """Drop the queued waypoints and the active one; returns how many were dropped."""
        self._refuse_if_crashed()
        count = self._drop_waypoints()
        if self.phase is FlightPhase.FLYING:
            self.airframe.hold()
        return count

    def _drop_waypoints(self) -> int:
        count = len(self.buffer) + (self.active is not None)
        self.buffer.clear()
        self.active = None
        self._hold_until_ms = None
        self._leg_end = self._active_start = None
        self._chain, self._chain_open = [], False
        self._last_reached = False
        if count:
            self._emit(ev.WaypointsCleared, count)
        self._check_flow()
        return count

    # -- waypoints ------------------------------------------------------------
    def check_waypoint(self, waypoint: Waypoint) -> None:
        """Raise the DspError (error 10) :meth:`push_waypoint` would for ``waypoint``'s values; no side effects.

        The one place for the waypoint limits: finite coordinates and heading,
        altitude 0..``max_altitude_m``, at most ``max_distance_m`` from home,
        a bound speed > 0. The buffer's room is not checked (that is flow control).
        """
        self._refuse_if_crashed()
        values = (waypoint.x_mm, waypoint.y_mm, waypoint.z_mm)
        if not all(math.isfinite(v) for v in values) or (
                waypoint.heading_steps is not None and not math.isfinite(waypoint.heading_steps)):
            raise DspError(ErrorCode.BAD_WAYPOINT, 0, "waypoint coordinates are not finite")
        if waypoint.z_mm < 0 or waypoint.z_mm > self.config.max_altitude_m * 1e3:
            raise DspError(ErrorCode.BAD_WAYPOINT, 0,
                           f"waypoint altitude {waypoint.z_mm / 1e3:g} m outside 0..{self.config.max_altitude_m:g} m")
        if math.hypot(waypoint.x_mm, waypoint.y_mm) > self.config.max_distance_m * 1e3:
            raise DspError(ErrorCode.BAD_WAYPOINT, 0,
                           f"waypoint is more than {self.config.max_distance_m:g} m from home")
        if waypoint.speed_mm_s is not None and not (math.isfinite(waypoint.speed_mm_s) and waypoint.speed_mm_s > 0):
            raise DspError(ErrorCode.BAD_WAYPOINT, 0, f"waypoint speed {waypoint.speed_mm_s!r} is not > 0")

    def push_waypoint(self, waypoint: Waypoint) -> Waypoint:
        """Queue a waypoint (model frame); returns it with its ``seq``.

        Error 10 if a coordinate is not finite or out of range, error 7 if the
        buffer is full; a refused waypoint is not queued.
        """
        self.check_waypoint(waypoint)
        if not self.may_send:
            raise DspError(ErrorCode.BUFFER_FULL, 0, f"buffer full ({self.capacity} waypoints)")
        heading = None if waypoint.heading_steps is None else normalize_steps(waypoint.heading_steps)
        w = waypoint  # (built directly: dataclasses.replace costs more than the rest of the push)
        accepted = Waypoint(w.x_mm, w.y_mm, w.z_mm, heading, w.speed_mm_s, w.hold_s, w.acceptance_mm, w.tag,
                            self._next_seq)
        self._next_seq += 1
        self.buffer.append(accepted)
        if (self.active is not None and self.phase is FlightPhase.FLYING and self._chain_open
                and not self.hover and self._hold_until_ms is None):
            # the leg being flown now has one more successor: it may flow further before it stops
            chain = self._chain
            prev = chain[-1] if chain else self.active
            start = ((chain[-2].x_mm, chain[-2].y_mm) if len(chain) > 1 else
                     (self.active.x_mm, self.active.y_mm) if chain else self._active_start)
            if start is not None and self._flows_on(prev, start, accepted):
                chain.append(accepted)
                self.airframe.set_ahead(self._as_ahead(chain))
            else:
                self._chain_open = False
        self._last_reached = False
        self._emit(ev.WaypointAccepted, accepted.seq, accepted)
        self._check_flow()
        return accepted

    def geo_waypoint(self, lat_e7: int, lon_e7: int, alt_mm: float, heading_rad: float, **extra) -> Waypoint:
        """A waypoint from the protocol's geographic fields (1e-7 deg, mm above home, rad)."""
        if not all(math.isfinite(v) for v in (lat_e7, lon_e7, alt_mm, heading_rad)):
            raise DspError(ErrorCode.BAD_WAYPOINT, 0, "waypoint coordinates are not finite")
        if abs(lat_e7) > 900_000_000 or abs(lon_e7) > 1_800_000_000:
            raise DspError(ErrorCode.BAD_WAYPOINT, 0, f"latitude {lat_e7 / 1e7} or longitude {lon_e7 / 1e7} out of range")
        x, y, z = self.home.to_model(lat_e7 / 1e7, lon_e7 / 1e7, alt_mm)
        return Waypoint(x, y, z, rad_to_steps(normalize_rad(heading_rad)), **extra)

    def enu_waypoint(self, east_m: float, north_m: float, up_m: float, heading_rad: float, **extra) -> Waypoint:
        """A waypoint from the Control Center frame (m from home, rad)."""
        if not all(math.isfinite(v) for v in (east_m, north_m, up_m, heading_rad)):
            raise DspError(ErrorCode.BAD_WAYPOINT, 0, "waypoint coordinates are not finite")
        x, y, z = Home.enu_to_model(east_m, north_m, up_m)
        return Waypoint(x, y, z, rad_to_steps(normalize_rad(heading_rad)), **extra)

    def _fly_to(self, wp: Waypoint, start: tuple[float, float] | None) -> None:
        """Order the airframe to ``wp`` on the leg that begins at ``start`` (None: where it is)."""
        if start is None:
            start = self.airframe.estimated_outputs()[:2]  # where it believes it is
        if self._chain and self._chain[0] is wp:  # flowing on: the rest of the chain still holds
            del self._chain[0]
        else:
            self._chain_from(wp, start)
        self.airframe.goto(wp.x_mm, wp.y_mm, wp.z_mm, wp.heading_steps, wp.acceptance_mm,
                           self._as_ahead(self._chain))
        self._active_start, self._leg_end = start, (wp.x_mm, wp.y_mm)

    def _chain_from(self, wp: Waypoint, start: tuple[float, float]) -> None:
        """The queued waypoints the flight may flow into after ``wp`` without stopping, in order:
        the chain of :meth:`_flows_on` through the head of the buffer (kept, and extended as
        waypoints arrive, while it runs to the buffer's end)."""
        chain = []
        for nxt in self.buffer:
            if not self._flows_on(wp, start, nxt):
                break
            chain.append(nxt)
            start, wp = (wp.x_mm, wp.y_mm), nxt
        self._chain = chain
        self._chain_open = len(chain) == len(self.buffer)

    @staticmethod
    def _as_ahead(chain) -> tuple:
        """The chain as the airframe takes it: (x, y, z mm, heading steps or None) each."""
        return tuple([w.vertex for w in chain])

    def _flows_on(self, wp: Waypoint, start: tuple[float, float], nxt: Waypoint) -> bool:
        """Whether the flight may pass through ``wp`` (on the leg from ``start``) into ``nxt`` without stopping.

        Only when nothing holds at ``wp``, the path turns by at most
        PASS_THROUGH_TURN_DEG there, and the next leg needs no phase 1: the
        same altitude (inside the tolerance box) and a heading change the
        guidance turns on the way (at most PASS_THROUGH_TURN_DEG).
        """
        if wp.hold_s > 0:
            return False
        g = self.guidance
        if abs(nxt.z_mm - wp.z_mm) > g.tolerance_z_mm:
            return False
        if nxt.heading_steps is not None and (wp.heading_steps is None or abs(
                math.remainder(nxt.heading_steps - wp.heading_steps, W360))
                > PASS_THROUGH_TURN_DEG / 360.0 * W360):
            return False
        ax, ay = wp.x_mm - start[0], wp.y_mm - start[1]
        bx, by = nxt.x_mm - wp.x_mm, nxt.y_mm - wp.y_mm
        na, nb = math.hypot(ax, ay), math.hypot(bx, by)
        if na < 1e-6 or nb < 1e-6:
            return True
        return (ax * bx + ay * by) / (na * nb) >= _PASS_THROUGH_COS

    # -- errors ---------------------------------------------------------------
    def inject_error(self, code: int, detail: int = 0) -> None:
        """Report a DSP fault (the source's error generator).

        It reaches every transport as an :class:`~sitl.core.events.ErrorInjected`
        event, the vehicle's error queue, so each sends it on its channel.
        """
        if not 0 <= code <= 0xFFFF or not 0 <= detail <= 0xFFFF:
            raise ValueError(f"error code and detail must be 0..65535, got {code}, {detail}")
        self._emit(ev.ErrorInjected, code, detail)

    # -- one control period -------------------------------------------------------
    def step(self) -> None:
        """Advance one control period: take a waypoint if due, fly, update flags."""
        self.begin_step()
        self.airframe.step()
        self.steps += 1
        self.end_step()

    def begin_step(self) -> None:
        """The first half of :meth:`step`, before the airframe flies: take the next waypoint
        when one is due and put the speed it asks for in force."""
        if self.phase is _FLYING and not self.hover and self.failsafe is not _RETURNING:
            if self._hold_until_ms is not None and self.dsp_time_ms >= self._hold_until_ms:
                self._hold_until_ms = None
                self.active = None
            if self.active is None and self._hold_until_ms is None and self.buffer:
                self.active = self.buffer.popleft()
                self._emit(ev.WaypointStarted, self.active.seq, self.active)
                self._check_flow()
                self._fly_to(self.active, self._leg_end)
        active = self.active
        requested = (active.speed_mm_s if active is not None and active.speed_mm_s is not None
                     else self.waypoint_speed_mm_s)
        if requested != self._speed_requested:
            self._speed_requested = requested
            flown = self.envelope.clamp_speed(requested)
            if flown < requested:
                self._emit(ev.SpeedClamped, requested, flown)
            self.airframe.speed_mm_s = flown

    def watch(self) -> "Watch":
        """What the next :meth:`step` can act on besides the airframe's flags (see :class:`Watch`).

        Between two calls of its logic an event-driven loop steps only the
        airframe (:mod:`sitl.runtime.batch`): this says after which step the
        logic must run again. Call it after :meth:`begin_step` (and any call
        that changes the vehicle), before the airframe flies the step.
        """
        phase, hover, failsafe = self.phase, self.hover, self.failsafe
        period = self.period_ms
        next_step = self.steps + 1
        at = math.inf
        flying = phase is _FLYING and not hover and failsafe is not _RETURNING
        if flying and self._hold_until_ms is not None:
            at = -(-self._hold_until_ms // period)  # the steps after which begin_step ends the hold
        elif flying and self.active is None and self.buffer:
            at = next_step  # begin_step takes a waypoint
        active = self.active
        requested = (active.speed_mm_s if active is not None and active.speed_mm_s is not None
                     else self.waypoint_speed_mm_s)
        if requested != self._speed_requested or failsafe is not _NO_FAILSAFE or self._health or self._links:
            at = next_step
        for end in self._failure_ends_ms.values():
            at = min(at, -(-end // period))
        arrived = ((phase is _TAKING_OFF and not hover) or failsafe is _RETURNING or
                   (phase is _FLYING and active is not None and self._hold_until_ms is None and not hover))
        p = self.failsafe_params
        falling = self.crashed and phase is not _LANDED
        return Watch(arrived, phase is _LANDING or falling, phase is not _LANDED and not self.crashed, at,
                     p.crash_speed_m_s * 1000.0, p.crash_angle_deg * _STEPS_PER_DEG)

    def end_step(self) -> None:
        """The second half of :meth:`step`, after the airframe has flown (``steps`` counted):
        crash, take-off, landing and arrival, failure expiry, ground-link watches, failsafes."""
        af = self.airframe
        phase = self.phase
        if not self.crashed and phase is not _LANDED:
            self._detect_crash()
        if self.crashed:  # a wreck has no flight logic: falling (in the phase of its crash) until down
            if self.phase is not _LANDED and af.on_ground:
                self._set_phase(FlightPhase.LANDED)
        elif phase is _TAKING_OFF:
            if af.arrived and not self.hover:
                self._set_phase(FlightPhase.FLYING)
                af.hold()
        elif phase is _LANDING:
            if af.on_ground:
                af.idle()
                self._set_phase(FlightPhase.LANDED)
                self._set_armed(False)
        elif (phase is _FLYING and self.active is not None and self._hold_until_ms is None
              and not self.hover and af.arrived):
            active = self.active
            self._emit(ev.WaypointReached, active.seq, active)
            self._last_reached = True
            if active.hold_s > 0:
                self._hold_until_ms = self.dsp_time_ms + int(round(active.hold_s * 1000))
            else:
                self.active = None
        if self._failure_ends_ms or self._links:
            self._expire_and_watch()
        if self.failsafe is not _NO_FAILSAFE or self._health:
            if self.failsafe is _RETURNING and af.arrived:
                self._engage(FailsafeAction.LANDING, self.failsafe_cause)
            self._check_failsafes()

    @property
    def wind_mm_s(self) -> tuple[float, float, float]:
        """The air velocity the helicopter flew in during the last step (truth; model frame, mm/s)."""
        return self.airframe.air_mm_s

    @property
    def estimated_wind_mm_s(self) -> tuple[float, float, float] | None:
        """The air velocity the on-board estimator infers (model frame, mm/s); None without one."""
        return self.airframe.estimated_wind_mm_s()

    # -- readings ---------------------------------------------------------------
    def dsp_state(self) -> DspState:
        """The state in the DSP's units: what the vehicle believes (its estimate), not the truth."""
        x, y, z, vx, vy, vz, Bx, By, Bz, Wx, Wy, Wz, Wr = self.airframe.estimated_outputs()
        lat, lon = self.home.to_geographic(x, y)
        servos = tuple(_clamp_int(v, -32768, 32767) for v in self.airframe.inputs())
        return DspState(
            dsp_time_ms=self.dsp_time_ms & 0xFFFFFFFF,
            lat_e7=_clamp_int(lat * 1e7, -900_000_000, 900_000_000),
            lon_e7=_clamp_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
            alt_mm=_clamp_int(z, -2**31, 2**31 - 1),
            v_north_mm_s=_clamp_int(vx, -2**31, 2**31 - 1),
            v_east_mm_s=_clamp_int(-vy, -2**31, 2**31 - 1),
            v_up_mm_s=_clamp_int(vz, -2**31, 2**31 - 1),
            roll_rad=steps_to_rad(Bx), pitch_rad=steps_to_rad(By),
            yaw_rad=normalize_rad(steps_to_rad(Bz)),
            wx_rad_s=steps_to_rad(Wx), wy_rad_s=steps_to_rad(Wy), wz_rad_s=steps_to_rad(Wz),
            rotor_rpm=_clamp_int(Wr, 0, 0xFFFF),
            servos=servos,  # type: ignore[arg-type]
            flying=self.flying,
            waypoint_reached=self.waypoint_reached,
            hover=self.hover,
            queued=min(len(self.buffer), 255),
            capacity=self.capacity,
            faults=self._health,
            failsafe=int(self.failsafe),
        )

    # -- the air ---------------------------------------------------------------------
    def change_wind(self, params: WindParams) -> None:
        """Mean wind and turbulence from the next step on (the gusts already blowing go on)."""
        self._air().set(params)
        self._emit(ev.WindChanged, params.speed_m_s, params.from_deg, params.turbulence,
                   f"wind {params.speed_m_s:g} m/s from {params.from_deg:g} deg, turbulence {params.turbulence}")

    def add_gust(self, gust: Gust) -> None:
        """A (1 - cos) gust, blowing from its start time."""
        wind = self._air()
        wind.add_gust(gust)
        p = wind.params
        self._emit(ev.WindChanged, p.speed_m_s, p.from_deg, p.turbulence,
                   f"gust {gust.amplitude_m_s:g} m/s from {gust.from_deg:g} deg for {gust.duration_s:g} s")

    def _air(self) -> WindField:
        if self.wind is None:
            raise ValueError("this vehicle was built without air (no WindField): build it with build_vehicle")
        return self.wind

    # -- failures, failsafes, crash ------------------------------------------------
    @property
    def health_bits(self) -> int:
        """The health group's ``faults``: failures in force, a lost ground link, the crash.

        Kept up to date at every change (each one is a ``FaultChanged`` event), so reading it is
        free: the recorder reads it every step, the transports with every report."""
        return self._health

    def _current_health_bits(self) -> int:
        bits = self.faults.health_bits()
        if any(w.lost for w in self._links.values()):
            bits |= 1 << HealthBit.GROUND_LINK
        if self.crashed:
            bits |= 1 << HealthBit.CRASHED
        return bits

    @property
    def link_down(self) -> bool:
        """An injected ground-link loss is in force: every transport drops everything, both ways."""
        return (FailureUnit.GROUND_LINK, 0) in self.faults.active

    def inject_failure(self, failure: Failure) -> None:
        """Make ``failure`` happen now (replacing one of the same unit and instance)."""
        self.faults.active[failure.key] = failure
        if failure.duration_s is not None:
            self._failure_ends_ms[failure.key] = self.dsp_time_ms + int(round(failure.duration_s * 1000))
        else:
            self._failure_ends_ms.pop(failure.key, None)
        self._faults_changed()

    def clear_failure(self, unit: FailureUnit, instance: int = 0) -> bool:
        """End the failure of ``unit`` (servo ``instance``); returns whether there was one."""
        found = self.faults.active.pop((unit, instance), None) is not None
        self._failure_ends_ms.pop((unit, instance), None)
        if found:
            self._faults_changed()
        return found

    def clear_failures(self) -> int:
        """End every failure; returns how many there were."""
        count = len(self.faults.active)
        self.faults.active.clear()
        self._failure_ends_ms.clear()
        if count:
            self._faults_changed()
        return count

    def watch_ground_link(self, name: str, timeout_s: float, action: LinkAction) -> None:
        """Count the ground link ``name`` as lost after ``timeout_s`` without :meth:`ground_link_heard`.

        The watch starts with the first frame heard; its loss engages the
        link failsafe, whose last stage is ``action``.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"a link timeout must be > 0 s, got {timeout_s!r}")
        self._links[name] = _LinkWatch(int(round(timeout_s * 1000)), LinkAction(action))

    def ground_link_heard(self, name: str) -> None:
        """The ground link ``name`` delivered a frame (a heartbeat) now."""
        watch = self._links.get(name)
        if watch is not None:
            watch.last_ms = self.dsp_time_ms
            if watch.lost:
                watch.lost = False
                self._health_changed()
                self._check_failsafes()

    def _refuse_if_crashed(self) -> None:
        if self.crashed:
            raise DspError(ErrorCode.REFUSED_CRASHED, 0, "the vehicle has crashed: restart the simulator")

    def _faults_changed(self) -> None:
        self.airframe.set_faults(self.faults.actuators(), self.faults.sensors())
        self._health_changed()
        self._check_failsafes()

    def _health_changed(self) -> None:
        new = self._current_health_bits()
        changed, self._health = new ^ self._health, new
        for bit in HealthBit:
            if changed & (1 << bit):
                self._emit(ev.FaultChanged, int(bit), bool(new & (1 << bit)), bit.name.lower())

    def _expire_and_watch(self) -> None:
        now = self.dsp_time_ms
        for key, end in list(self._failure_ends_ms.items()):
            if now >= end:
                self.clear_failure(*key)
        lost = False
        for watch in self._links.values():
            silent = watch.last_ms is not None and now - watch.last_ms >= watch.timeout_ms
            if silent != watch.lost:
                watch.lost, lost = silent, True
        if lost:
            self._health_changed()

    def _link_lost(self) -> bool:
        """A watched ground link has been silent for its timeout.

        An injected loss (``link_down``) is not detected by itself: it only
        silences the links, which their watches then notice.
        """
        return any(w.lost for w in self._links.values())

    def _link_action(self) -> FailsafeAction:
        actions = {w.action for w in self._links.values() if w.lost}
        rtl = LinkAction.RTL in actions and LinkAction.LAND not in actions
        return FailsafeAction.RETURNING if rtl else FailsafeAction.LANDING

    def _check_failsafes(self) -> None:
        """Engage, advance or end the failsafes (see ``sitl.core.failsafe``)."""
        if self.crashed:
            return
        if self.phase is FlightPhase.LANDED:
            self.failsafe, self.failsafe_cause, self._failsafe_next_ms = FailsafeAction.NONE, None, None
            return
        causes = []
        if any(self.faults.has(unit) for unit in _CRITICAL):
            causes.append(FailsafeCause.CRITICAL_FAILURE)
        gps = self.faults.active.get((FailureUnit.GPS, 0))
        if gps is not None and gps.type is not FailureType.NOISY:
            causes.append(FailsafeCause.GPS_LOST)
        if self._link_lost():
            causes.append(FailsafeCause.LINK_LOST)
        if self.failsafe is FailsafeAction.HOVER:
            if self.failsafe_cause not in causes:
                self._emit(ev.FailsafeEnded, self.failsafe.name.lower(), self.failsafe_cause.value)
                self.failsafe, self.failsafe_cause, self._failsafe_next_ms = FailsafeAction.NONE, None, None
            elif self._failsafe_next_ms is not None and self.dsp_time_ms >= self._failsafe_next_ms:
                nxt = self._link_action() if self.failsafe_cause is FailsafeCause.LINK_LOST else FailsafeAction.LANDING
                self._engage(nxt, self.failsafe_cause)
        for cause in causes:
            stage = TRANSITIONS[cause][0]
            if _STRENGTH[stage] > _STRENGTH[self.failsafe] and self.phase is not FlightPhase.LANDING:
                self._engage(stage, cause)

    def _engage(self, action: FailsafeAction, cause: FailsafeCause | None) -> None:
        af = self.airframe
        if action is FailsafeAction.HOVER:
            if not self.hover:
                self.set_hover(True)
            delay = getattr(self.failsafe_params, TRANSITIONS[cause][1])
            self._failsafe_next_ms = self.dsp_time_ms + int(round(delay * 1000))
        elif action is FailsafeAction.LANDING:
            self._drop_waypoints()
            self._clear_hover()
            self._set_phase(FlightPhase.LANDING)
            af.vertical(LANDING_TARGET_MM)
            self._failsafe_next_ms = None
        else:  # return home at the height flown, then land
            self._drop_waypoints()
            self._clear_hover()
            self._set_phase(FlightPhase.FLYING)
            af.goto(0.0, 0.0, max(af.estimated_outputs()[2], 1000.0), None)
            self._failsafe_next_ms = None
        self.failsafe, self.failsafe_cause = action, cause
        self._emit(ev.FailsafeEngaged, int(action), action.name.lower(), cause.value if cause else "")

    def _detect_crash(self) -> None:
        af = self.airframe
        p = self.failsafe_params
        touchdown = af.touchdown_mm_s
        if touchdown < -p.crash_speed_m_s * 1000.0:
            self._crash(-touchdown, 0.0)
            return
        tilt = af.tilt_steps
        if tilt > p.crash_angle_deg * _STEPS_PER_DEG:  # (Watch.crash_tilt_steps)
            self._crash(0.0, tilt / _STEPS_PER_DEG)

    def collide(self, other_id: int, closing_mm_s: float) -> None:
        """Struck by robot ``other_id`` of its fleet, closing at ``closing_mm_s``: crashed as by a
        touchdown at that speed (a second collision of a crashed vehicle changes nothing)."""
        if not self.crashed:
            self._crash(max(closing_mm_s, 0.0), 0.0, other_id)

    def _crash(self, impact_mm_s: float, tilt_deg: float, other_id: int = 0) -> None:
        """Crashed: motors off, disarmed, waypoints dropped, every command refused from now on.
        Struck in the air (a collision, a tilt), it falls, still in the phase it was in (the air:
        flying, taking off or landing), until it is on the ground, then ``LANDED`` (:meth:`end_step`)."""
        self._drop_waypoints()
        self._clear_hover()
        self.airframe.idle()
        if self.airframe.on_ground:
            self._set_phase(FlightPhase.LANDED)
        self._set_armed(False)
        self.failsafe, self.failsafe_cause, self._failsafe_next_ms = FailsafeAction.NONE, None, None
        self.crashed = True
        self._emit(ev.Crashed, impact_mm_s, tilt_deg, other_id)
        self._health_changed()


def _changed(old, new) -> list[str]:
    """``"name old -> new"`` for each field of two instances of one dataclass that differs."""
    return [f"{f.name} {_shown(getattr(old, f.name))} -> {_shown(getattr(new, f.name))}" for f in fields(old)
            if getattr(old, f.name) != getattr(new, f.name)]


def _shown(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)
