"""Fleets: N vehicles on one clock, each with its own transports, watched for separation.

``sitl --count N`` builds a :class:`Fleet`. Each vehicle is the single
vehicle ``sitl`` would build (:func:`~sitl.runtime.simulation.build_vehicle`)
with robot id ``first_id + k``, seed ``seed + k`` and its own home, so
vehicle ``k`` of a fleet flies exactly as ``sitl --id first_id+k --seed
seed+k --home HOME_k`` would alone, as long as nobody comes near it.

Every per-vehicle participant (a transport) sees a :class:`VehicleHost`: the
:class:`~sitl.runtime.participant.Host` of one vehicle -- its vehicle, its
queued calls, the fleet's stop, and an event log that files its events under
that vehicle in the fleet's recording. Nothing in a transport changes for a
fleet: a MAVLink transport takes its system id from its vehicle's robot id,
a DSP transport its pty.

Fleet-wide participants (:class:`FleetParticipant`: the fleet recorder)
see the whole fleet and the separation encounters of each step.

Life cycle as :class:`~sitl.runtime.simulation.Simulation`'s: the fleet
participants start first, then each vehicle's participants (in role order);
a start is all or nothing; every started participant is closed once, in
reverse order, also after an error, a failing close named in
``RunReport.close_failures``.

One step of the fleet: run the queued calls, every ``before_step``, step
every vehicle (in index order), measure the separation in the common frame
(the first home's model frame), crash both vehicles of a new collision
(:meth:`~sitl.core.vehicle.Vehicle.collide`: motors off, commands refused;
the DSP reports it as error 23), hand every vehicle's events plus its
:class:`~sitl.core.separation.NearMiss` / :class:`~sitl.core.separation.Collision`
events to its participants, then the fleet participants, then wait for the
clock. Lockstep or paced, the same configuration gives the same flights.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from model.units import Home
from sitl.core.errors import describe
from sitl.core.events import Event
from sitl.core.separation import Collision, NearMiss
from sitl.core.vehicle import Vehicle
from sitl.runtime.clock import Clock, make_clock
from sitl.runtime.config import Config, FleetSettings
from sitl.runtime.participant import EventLog, Participant, Role, acting_for
from sitl.runtime.separation import Encounter, EncounterKind, SeparationMonitor
from sitl.runtime.simulation import RunReport, StoppableLoop, build_vehicle

__all__ = ["Fleet", "FleetMember", "FleetParticipant", "VehicleHost", "fleet_homes", "build_fleet",
           "FLEET_SPAN_M"]

log = logging.getLogger("sitl.fleet")


@dataclass(frozen=True)
class FleetMember:
    """One vehicle of a fleet and where its home lies in the fleet's common frame (mm, model axes)."""

    vehicle: Vehicle
    offset_mm: tuple[float, float, float]

    @property
    def robot_id(self) -> int:
        return self.vehicle.robot_id


FLEET_SPAN_M = 100_000.0
"""How far from the first home another may be, m: the fleet's common frame is the first home's flat
local frame (x North, y West), a good approximation over tens of kilometres, not across the globe."""


def fleet_homes(settings: FleetSettings, base: Home) -> list[Home]:
    """The homes of ``settings.count`` vehicles: listed in ``settings.homes``, or on a line towards
    the East from ``base``, ``settings.spacing_m`` apart (ArduPilot's ``--count`` spreads them too);
    each within :data:`FLEET_SPAN_M` of the first (ValueError naming the setting otherwise)."""
    if settings.homes:
        h = settings.homes
        try:
            homes = [Home(h[3 * k], h[3 * k + 1], h[3 * k + 2]) for k in range(settings.count)]
        except ValueError as exc:
            raise ValueError(f"[fleet] homes: {exc}") from None
        for k, home in enumerate(homes[1:], 2):
            x, y, _ = homes[0].to_model(home.lat_deg, home.lon_deg, 0.0)
            if math.hypot(x, y) / 1e3 > FLEET_SPAN_M:
                raise ValueError(f"[fleet] homes: home {k} is {math.hypot(x, y) / 1e6:.0f} km from the first; "
                                 f"the fleet's common frame spans {FLEET_SPAN_M / 1e3:g} km")
        return homes
    span = (settings.count - 1) * settings.spacing_m
    if span > FLEET_SPAN_M:
        raise ValueError(f"[fleet] spacing_m {settings.spacing_m:g} m puts the last of {settings.count} homes "
                         f"{span / 1e3:g} km from the first; the fleet's common frame spans "
                         f"{FLEET_SPAN_M / 1e3:g} km")
    homes = [base]  # the first is exactly ``base``: vehicle 1 flies as ``sitl --home`` alone would
    for k in range(1, settings.count):
        lat, lon = base.to_geographic(0.0, -k * settings.spacing_m * 1e3)  # model y is West
        homes.append(Home(lat, lon, base.alt_m))
    return homes


def build_fleet(config: Config, *, base_home: Home, first_id: int = 1, heading_rad: float = 0.0,
                gain_table=None) -> list[FleetMember]:
    """The vehicles of ``config.fleet``: ids ``first_id + k``, seeds ``config.sim.seed + k``.

    The common frame is the model frame of the first vehicle's home.
    """
    homes = fleet_homes(config.fleet, base_home)
    origin = homes[0]
    members = []
    for k, home in enumerate(homes):
        cfg = config.override("sim", seed=(config.sim.seed + k) % 2**63)
        vehicle = build_vehicle(cfg, home=home, heading_rad=heading_rad, robot_id=first_id + k,
                                gain_table=gain_table)
        offset = origin.to_model(home.lat_deg, home.lon_deg, (home.alt_m - origin.alt_m) * 1e3)
        members.append(FleetMember(vehicle, offset))
    return members


class _VehicleEventLog:
    """The fleet recording's event log as one vehicle's transports see it (events filed under it)."""

    def __init__(self, log_: "FleetEventLog", robot_id: int) -> None:
        self._log = log_
        self._robot_id = robot_id

    def log_event(self, text: str, level: str = "INFO", source: str = "transport",
                  time_s: float | None = None) -> None:
        self._log.log_vehicle_event(self._robot_id, text, level, source, time_s)

    def log_error(self, code: int, detail: int = 0, *, source: str = "transport", context: str = "",
                  reason: str | None = None) -> None:
        prefix = f"{context}: " if context else ""
        self.log_event(f"{prefix}DSP error {code} (detail {detail}): {reason or describe(code)}", "ERROR", source)


class FleetEventLog(EventLog, Protocol):
    """What a fleet recorder offers the vehicles' transports: events filed per robot id (thread-safe)."""

    def log_vehicle_event(self, robot_id: int, text: str, level: str, source: str,
                          time_s: float | None) -> None: ...


class FleetParticipant:
    """Takes part in every step of the whole fleet (the fleet recorder); runs in the simulation thread."""

    name = "fleet participant"
    role = Role.RECORDER

    def start(self, fleet: "Fleet") -> None:
        """Called once before the first step, before any vehicle's participant starts."""

    def after_step(self, fleet: "Fleet", events: Sequence[list[Event]], encounters: list[Encounter]) -> None:
        """After every vehicle's participants: each vehicle's events (index order) and the new encounters."""

    def close(self, fleet: "Fleet") -> None:
        """Called once, last, also after an error."""


class VehicleHost:
    """The :class:`~sitl.runtime.participant.Host` of one vehicle of a fleet."""

    def __init__(self, fleet: "Fleet", index: int) -> None:
        self._fleet = fleet
        self.index = index
        self.vehicle = fleet.members[index].vehicle
        self.acting = acting_for(self.vehicle.robot_id)
        """Entered around everything done for this vehicle (its participants, its calls): their log
        lines name its robot."""
        self._log: tuple[FleetEventLog | None, EventLog | None] = (None, None)

    @property
    def recorder(self) -> EventLog | None:
        """The fleet recorder's log as this vehicle's (its events filed under it); None without one."""
        rec = self._fleet.recorder
        if rec is not self._log[0]:  # asked every step by the transports: one view per recorder
            self._log = (rec, None if rec is None else _VehicleEventLog(rec, self.vehicle.robot_id))
        return self._log[1]

    @property
    def clock(self) -> Clock:
        return self._fleet.clock

    @property
    def stop_reason(self) -> str:
        return self._fleet.stop_reason

    @property
    def stopping(self) -> bool:
        return self._fleet.stopping

    def call_soon(self, fn: Callable[[Vehicle], object]) -> None:
        self._fleet.call_on(self.index, fn)

    def stop(self, reason: str = "stopped") -> None:
        self._fleet.stop(reason)


class Fleet(StoppableLoop):
    """Runs the members, their participants and the fleet participants under one clock.

    ``participants[k]`` are vehicle ``k``'s (each started with its :class:`VehicleHost`);
    ``fleet_participants`` see the whole fleet.
    """

    def __init__(self, members: Sequence[FleetMember], clock: Clock | None = None,
                 participants: Sequence[Sequence[Participant]] = (),
                 fleet_participants: Sequence[FleetParticipant] = (), *,
                 near_miss_m: float = FleetSettings.near_miss_m, collision_m: float = FleetSettings.collision_m,
                 duration_s: float = 0.0) -> None:
        if not members:
            raise ValueError("a fleet needs at least one vehicle")
        periods = {m.vehicle.period_ms for m in members}
        if len(periods) != 1:
            raise ValueError(f"every vehicle of a fleet steps with one period, got {sorted(periods)} ms")
        self.members = list(members)
        self.period_ms = periods.pop()
        self.clock = clock or make_clock(self.period_ms / 1000.0, 0.0)
        per_vehicle = list(participants) + [()] * (len(self.members) - len(participants))
        if len(per_vehicle) != len(self.members):
            raise ValueError(f"{len(participants)} participant lists for {len(self.members)} vehicles")
        self.participants = [sorted(ps, key=lambda p: getattr(p, "role", Role.TRANSPORT)) for ps in per_vehicle]
        self.fleet_participants = list(fleet_participants)
        self.hosts = [VehicleHost(self, k) for k in range(len(self.members))]
        self.monitor = SeparationMonitor(len(self.members), near_miss_m, collision_m)
        self.duration_s = duration_s
        self.recorder: FleetEventLog | None = None
        """The fleet recorder once it has started (it sets this), else None."""
        self._offsets_m = np.array([m.offset_mm for m in self.members], dtype=np.float64) / 1e3
        self._calls: queue.SimpleQueue[tuple[int | None, Callable[[Vehicle], object]]] = queue.SimpleQueue()

    @property
    def vehicles(self) -> list[Vehicle]:
        return [m.vehicle for m in self.members]

    # -- thread-safe controls ----------------------------------------------------------------
    def call_on(self, index: int, fn: Callable[[Vehicle], object]) -> None:
        """Run ``fn(vehicle k)`` in the simulation thread before the next step (thread-safe)."""
        self._calls.put((index, fn))
        self.clock.notify()

    def call_soon(self, fn: Callable[[Vehicle], object]) -> None:
        """Run ``fn(vehicle)`` for every vehicle, in index order, before the next step (thread-safe)."""
        self._calls.put((None, fn))
        self.clock.notify()

    # -- state ------------------------------------------------------------------------------
    def positions_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Every vehicle's true position and velocity in the common frame (count x 3, m and m/s)."""
        out = np.array([m.vehicle.airframe.outputs()[:6] for m in self.members], dtype=np.float64) / 1e3
        return out[:, 0:3] + self._offsets_m, out[:, 3:6]

    def _run_calls(self) -> None:
        while True:
            try:
                index, fn = self._calls.get_nowait()
            except queue.Empty:
                return
            for host in self.hosts if index is None else (self.hosts[index],):
                with host.acting:
                    fn(host.vehicle)

    def _separation(self) -> tuple[list[Encounter], list[list[Event]]]:
        pos, vel = self.positions_m()
        encounters = self.monitor.update(pos, vel)
        extra: list[list[Event]] = [[] for _ in self.members]
        for e in encounters:
            va, vb = self.members[e.a].vehicle, self.members[e.b].vehicle
            t = va.dsp_time_ms
            if e.kind is EncounterKind.COLLISION:
                va.collide(vb.robot_id, e.closing_speed_m_s * 1000.0)
                vb.collide(va.robot_id, e.closing_speed_m_s * 1000.0)
                extra[e.a].append(Collision(t, vb.robot_id, e.distance_m, e.closing_speed_m_s))
                extra[e.b].append(Collision(t, va.robot_id, e.distance_m, e.closing_speed_m_s))
                log.error("collision: robots %d and %d %.2f m apart at t = %.2f s, closing at %.2f m/s",
                          va.robot_id, vb.robot_id, e.distance_m, t / 1e3, e.closing_speed_m_s)
            else:
                extra[e.a].append(NearMiss(t, vb.robot_id, e.distance_m))
                extra[e.b].append(NearMiss(t, va.robot_id, e.distance_m))
                log.warning("near miss: robots %d and %d %.2f m apart at t = %.2f s",
                            va.robot_id, vb.robot_id, e.distance_m, t / 1e3)
        return encounters, extra

    def run(self) -> RunReport:
        """Step until ``duration_s`` of simulated time (0: until :meth:`stop`)."""
        members, hosts, per_vehicle = self.members, self.hosts, self.participants
        max_steps = round(self.duration_s * 1000 / self.period_ms) if self.duration_s else None
        started_fleet: list[FleetParticipant] = []
        started: list[tuple[Participant, VehicleHost]] = []
        wall0 = time.monotonic()
        k = 0
        self.monitor.observe(self.positions_m()[0])
        try:
            for fp in self.fleet_participants:
                fp.start(self)
                started_fleet.append(fp)
            for host, ps in zip(hosts, per_vehicle):
                with host.acting:
                    for p in ps:
                        p.start(host)
                        started.append((p, host))
            self.clock.start()
            while not self._stopping:
                if max_steps is not None and k >= max_steps:
                    self.stop_reason = f"duration {self.duration_s:g} s reached"
                    break
                self._run_calls()
                for host, ps in zip(hosts, per_vehicle):
                    with host.acting:
                        for p in ps:
                            p.before_step(host)
                for m in members:
                    m.vehicle.step()
                encounters, extra = self._separation()
                events = []
                for m, more in zip(members, extra):
                    taken = m.vehicle.take_events()
                    events.append(taken + more if more else taken)
                for host, ps, evs in zip(hosts, per_vehicle, events):
                    with host.acting:
                        for p in ps:
                            p.after_step(host, evs)
                for fp in self.fleet_participants:
                    fp.after_step(self, events, encounters)
                k += 1
                if not self.clock.wait_for_step(k, self._run_calls):
                    break
        finally:
            close_failures = self._close(started, started_fleet)
        return RunReport(k, k * self.period_ms / 1000.0, time.monotonic() - wall0,
                         self.clock.missed_deadlines, self.clock.max_lateness_s, close_failures)

    def _close(self, started: list[tuple[Participant, VehicleHost]],
               started_fleet: list[FleetParticipant]) -> tuple[str, ...]:
        """Close every started participant once, in reverse start order (vehicles' first, the fleet
        recorder last), whatever the others do; as :meth:`Simulation._close
        <sitl.runtime.simulation.Simulation>`: an Exception is logged and named, a BaseException
        (Ctrl-C) propagates once everything is closed."""
        failed = []
        interrupted: BaseException | None = None
        closers = [(f"{p.name} of robot {host.vehicle.robot_id}", p.close, host, host.acting)
                   for p, host in reversed(started)]
        closers += [(fp.name, fp.close, self, contextlib.nullcontext()) for fp in reversed(started_fleet)]
        for name, close, arg, acting in closers:
            try:
                with acting:
                    close(arg)
            except Exception:
                log.exception("closing %s failed", name)
                failed.append(name)
            except BaseException as exc:
                interrupted = interrupted or exc
                failed.append(name)
        if interrupted is not None:
            raise interrupted
        return tuple(failed)
