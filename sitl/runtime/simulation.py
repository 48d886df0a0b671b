"""The simulation loop: one vehicle, one clock, and the participants around it.

A *participant* is anything that takes part in every step without being the
vehicle: a transport (DSP serial, MAVLink), the recorder, a scripted
scenario. All of them run their callbacks in the simulation thread, so the
vehicle is never touched from two threads; transports do their IO in their
own threads and hand typed events over through queues. Other threads reach
the vehicle with :meth:`Simulation.call_soon`.

Life cycle of a run (:meth:`Simulation.run`), enforced here whatever order
the participants were given in:

1. **start**, in :class:`~sitl.runtime.participant.Role` order (recorder,
   environment, transports; stable within a role). A participant's
   ``start`` is all or nothing: if it raises, it has released what it had
   opened, it is not closed, no later participant is started, the ones
   already started are closed (step 3) and the exception propagates.
2. **steps**: run the calls queued by other threads, ``before_step`` of
   every participant (apply what arrived), ``vehicle.step()``, then
   ``after_step`` with the events of that step (send, record), then wait
   for the clock. An exception from any of them ends the run (step 3, then
   it propagates).
3. **close**, every started participant exactly once, in the reverse of the
   start order (transports first, the recorder last, so everything said up
   to the end is recorded), also after an error. A ``close`` that raises is
   logged and named in :attr:`RunReport.close_failures`; the others are
   still closed.

While a paced clock waits, a :meth:`Simulation.call_soon` wakes it and the
queued calls run at once, between two steps, without stepping the physics
(see :mod:`sitl.runtime.clock`): a transport answers a command in well under a
control period. In lockstep the calls run before the next step, as always.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from model.airframes import make_airframe
from model.estimator import TruthEstimator, make_estimator
from model.kernel.build import KernelUnavailable, kernel_enabled
from model.units import Home, rad_to_steps
from model.wind import WindField
from sitl.runtime.clock import Clock, make_clock
from sitl.runtime.config import Config, ConfigError
from sitl.runtime.participant import Participant, Role
from sitl.core.vehicle import MAX_BUFFER_CAPACITY, Vehicle

__all__ = ["Simulation", "StoppableLoop", "RunReport", "build_vehicle", "RANDOM_STREAMS", "random_streams"]

log = logging.getLogger("sitl")

RANDOM_STREAMS = ("sensors", "wind")
"""The independent random streams spawned from ``[sim] seed``, in spawn order (append only)."""


@dataclass(frozen=True)
class RunReport:
    """How a run went: steps, simulated and wall seconds, pace, missed deadlines, failed closes."""

    steps: int
    sim_time_s: float
    wall_s: float
    missed_deadlines: int
    max_lateness_s: float
    close_failures: tuple[str, ...] = ()
    """Names of the participants whose ``close`` raised (each logged with its traceback)."""

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_s if self.wall_s > 0 else float("inf")

    def summary(self) -> str:
        return (f"{self.steps} steps, {self.sim_time_s:.2f} s simulated in {self.wall_s:.2f} s wall "
                f"(x{self.realtime_factor:.1f}), {self.missed_deadlines} missed deadlines"
                + (f" (worst {self.max_lateness_s * 1e3:.1f} ms late)" if self.missed_deadlines else "")
                + (f"; closing failed: {', '.join(self.close_failures)}" if self.close_failures else ""))


def random_streams(seed: int) -> dict[str, np.random.Generator]:
    """One independent generator per name of :data:`RANDOM_STREAMS`, all spawned from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(RANDOM_STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(RANDOM_STREAMS, children)}


def build_vehicle(config: Config, *, home: Home, heading_rad: float = 0.0, robot_id: int = 1,
                  gain_table=None, max_ahead: int = MAX_BUFFER_CAPACITY) -> Vehicle:
    """The vehicle the configuration describes, on the ground at home.

    One seed feeds every random draw: the turbulence and the sensor noise
    get independent streams spawned from it (:func:`random_streams`), so
    changing one never changes the other. ``[sim] kernel`` says whether the
    marvin airframe flies in the compiled kernel (the same numbers); its path is sized for
    ``max_ahead`` waypoints ahead (the most the buffer may ever hold, unless the caller knows
    it will not be retuned).
    """
    try:
        navigation, airframe, wind = _compiled_parts(config, heading_rad, gain_table, max_ahead)
    except KernelUnavailable as exc:
        if config.sim.kernel == "compiled":
            raise ConfigError(f"[sim] kernel = \"compiled\": {exc}") from None
        navigation = airframe = wind = None
    if airframe is None:
        streams = random_streams(config.sim.seed)  # afresh: a refused compiled build may have drawn
        navigation = make_estimator(config.estimator, config.sensors, config.model, config.period_s,
                                    streams["sensors"])
        airframe = _airframe(config, make_airframe, heading_rad, navigation, gain_table)
        wind = WindField(config.wind, config.period_s, streams["wind"])
    return Vehicle(airframe, home=home, config=config.dsp, guidance=config.guidance, wind=wind,
                   failsafe=config.failsafe, robot_id=robot_id, envelope=config.envelope)


def _airframe(config: Config, factory, heading_rad: float, navigation, gain_table, **extra):
    if not config.plant.none and config.sim.model != "marvin":
        raise ConfigError(f"[plant]: the {config.sim.model} model has none of the constants a plant error "
                          "scales; use the marvin model")
    try:
        flown = config.plant.applied(config.model)
    except ValueError as exc:  # a factor that takes a constant out of the model's range
        raise ConfigError(f"[plant] on [model]: {exc}") from None
    try:
        return factory(config.sim.model, heli=config.model, control=config.control, guidance=config.guidance,
                       period_s=config.period_s, yaw_steps=rad_to_steps(heading_rad), navigation=navigation,
                       envelope=config.envelope, gain_table=gain_table, flown=flown, **extra)
    except ValueError as exc:  # e.g. a servo lag the control law cannot stabilise: the configuration's fault
        raise ConfigError(f"[model]/[control]: {exc}") from None


def _compiled_parts(config: Config, heading_rad: float, gain_table, max_ahead: int):
    """(navigation, airframe, wind) in the compiled kernel; (None,) * 3 when not asked for or not
    a compiled model; raises KernelUnavailable when asked for and it cannot hold the configuration."""
    if config.sim.kernel == "python" or config.sim.model != "marvin" or not kernel_enabled():
        return None, None, None
    from model.kernel.airframe import CompiledMarvinAirframe
    from model.kernel.physics import CompiledKalmanEstimator, CompiledSensorSuite, CompiledWindField

    streams = random_streams(config.sim.seed)
    if config.estimator.kind == "truth":
        navigation = TruthEstimator()
    else:
        sensors = CompiledSensorSuite(config.sensors, config.period_s, streams["sensors"])
        navigation = CompiledKalmanEstimator(config.model, config.period_s, config.estimator, sensors)

    def factory(name, **kwargs):
        return CompiledMarvinAirframe(**kwargs)

    airframe = _airframe(config, factory, heading_rad, navigation, gain_table, max_ahead=max_ahead)
    return navigation, airframe, CompiledWindField(config.wind, config.period_s, streams["wind"])


class StoppableLoop:
    """A loop's stop (:class:`Simulation`'s, :class:`~sitl.runtime.fleet.Fleet`'s), asked from any
    thread or from a signal handler: a plain flag and the interrupt of the loop's ``clock``, no lock
    (a handler runs in the main thread, maybe inside the clock's wait: see :mod:`~sitl.runtime.clock`)."""

    clock: Clock
    stop_reason: str = ""
    """Why the loop stopped: the first reason asked, or the duration reached."""
    _stopping: bool = False

    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to finish after the current step (thread-safe, idempotent, safe in a signal
        handler: it takes no lock)."""
        if not self._stopping:
            self.stop_reason = reason
            self._stopping = True
            self.clock.interrupt()

    @property
    def stopping(self) -> bool:
        return self._stopping


class Simulation(StoppableLoop):
    """Runs the vehicle with its participants under a clock until stopped or done."""

    def __init__(self, vehicle: Vehicle, clock: Clock | None = None,
                 participants: Iterable[Participant] = (), duration_s: float = 0.0) -> None:
        self.vehicle = vehicle
        self.clock = clock or make_clock(vehicle.period_ms / 1000.0, 0.0)
        self.participants: list[Participant] = sorted(participants, key=lambda p: getattr(p, "role", Role.TRANSPORT))
        """In the loop's order: the roles' (recorder first, transports last), not the caller's."""
        self.duration_s = duration_s
        self._calls: queue.SimpleQueue[Callable[[Vehicle], None]] = queue.SimpleQueue()
        self.recorder = None
        """The recording participant once it has started (it sets this), else None.

        Transports add their own events to the recording through it
        (``sim.recorder.log_event(text, level, source)``, ``log_error``); the
        recorder's role starts it first and closes it last, so it is there
        for them from their start to their close.
        """

    def call_soon(self, fn: Callable[[Vehicle], None]) -> None:
        """Run ``fn(vehicle)`` in the simulation thread before the next step (thread-safe; safe in a signal handler).

        With a paced clock it runs as soon as the loop is waiting for the next
        deadline -- between two steps, without stepping -- so an answer does
        not wait for the next control period.
        """
        self._calls.put(fn)
        self.clock.notify()

    def _run_calls(self) -> None:
        if self._calls.empty():  # the common case, without raising queue.Empty every step
            return
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                return
            fn(self.vehicle)

    def run(self) -> RunReport:
        """Step until ``duration_s`` of simulated time (0: until :meth:`stop`); see the module's life cycle."""
        vehicle = self.vehicle
        wall0 = time.monotonic()
        steps0 = vehicle.steps
        started: list[Participant] = []
        try:
            for p in self.participants:
                p.start(self)
                started.append(p)
            self._steps()
        finally:
            close_failures = self._close(started)
        steps = vehicle.steps - steps0
        return RunReport(steps, steps * vehicle.period_ms / 1000.0, time.monotonic() - wall0,
                         self.clock.missed_deadlines, self.clock.max_lateness_s, close_failures)

    def _steps(self) -> None:
        """The loop proper: step until the duration is reached, :meth:`stop` or an interrupted clock."""
        vehicle = self.vehicle
        participants = self.participants
        max_steps = round(self.duration_s * 1000 / vehicle.period_ms) if self.duration_s else None
        self.clock.start()
        k = 0
        while not self._stopping:
            if max_steps is not None and k >= max_steps:
                self.stop_reason = f"duration {self.duration_s:g} s reached"
                return
            self._run_calls()
            for p in participants:
                p.before_step(self)
            vehicle.step()
            events = vehicle.take_events()
            for p in participants:
                p.after_step(self, events)
            k += 1
            if not self.clock.wait_for_step(k, self._run_calls):
                return

    def _close(self, started: list[Participant]) -> tuple[str, ...]:
        """Close ``started`` in reverse order, each once, whatever the others do; the names of those that failed.

        An ``Exception`` from one close is logged and the next one closes; a
        ``BaseException`` (Ctrl-C during a close) waits until every
        participant has been closed, then propagates.
        """
        failed = []
        interrupted: BaseException | None = None
        for p in reversed(started):
            try:
                p.close(self)
            except Exception:
                log.exception("closing %s failed", p.name)
                failed.append(p.name)
            except BaseException as exc:
                interrupted = interrupted or exc
                failed.append(p.name)
        if interrupted is not None:
            raise interrupted
        return tuple(failed)
