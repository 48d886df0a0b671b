"""Many independent vehicles in lockstep: the airframes stepped together, the logic run on events.

:class:`~sitl.runtime.simulation.Simulation` runs a vehicle's logic and its
participants every step. Most steps of an offline flight change nothing but
the airframe's state: no waypoint is taken or reached, no failure expires, no
participant has anything to do. :class:`BatchRun` flies *lanes* (a vehicle
and its participants each) so that only the airframes fly those steps -- all
of them at once, in C when :mod:`model.kernel` is available -- and runs a
lane's logic only after a step that needs it: the vehicle's
:class:`~sitl.core.vehicle.Watch` (a waypoint reached, the ground touched, a
crash, a deadline) or a participant's
:meth:`~sitl.runtime.participant.Participant.attention_step`.

A lane's logic runs in the order :class:`Simulation` runs it:
``end_step`` of the step just flown, the events to every participant's
``after_step``, then ``before_step`` and ``begin_step`` of the next step,
so a lane flies exactly as :class:`Simulation` would fly it in lockstep (a
test flies the same runs both ways). What it cannot do: paced clocks,
``call_soon`` and transports (they poll every step; use :class:`Simulation`).

The airframes are stepped by a group (:class:`SteppedGroup` steps each in
Python; :func:`make_group` picks the compiled group when every airframe is
compiled). A group also keeps each lane's flight log (:data:`LOG_COLUMNS`,
one row per step) for participants that measure the flight afterwards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from model.kernel import airframe_layout
from sitl.core.vehicle import Vehicle
from sitl.runtime.participant import Participant, Role

__all__ = ["BatchRun", "Lane", "SteppedGroup", "make_group", "settled", "LOG_COLUMNS", "LaneReport", "log_row"]

LOG_COLUMNS = tuple(name.lower() for name in airframe_layout.LOG)
"""A flight log's columns (model/kernel/airframe_layout.py LOG): the true position and horizontal
velocity (mm, mm/s), the inputs commanded (servo units), the reference's horizontal velocity (mm/s)
and 1 where an input saturated."""
_LOG_WIDTH = len(LOG_COLUMNS)


def log_row(airframe) -> tuple[float, ...]:
    """One :data:`LOG_COLUMNS` row of ``airframe`` after a step."""
    o, r = airframe.outputs(), airframe.reference()
    return (o[0], o[1], o[2], o[3], o[4], *airframe.inputs(), r[3], r[4], float(airframe.saturated))


class Lane:
    """One vehicle and its participants: the host its participants see (``vehicle``, ``stop``, ...)."""

    recorder = None
    keeps_log = True
    """The run keeps the flight log (:attr:`log`): participants need not log each step."""

    def __init__(self, vehicle: Vehicle, participants: Sequence[Participant] = ()) -> None:
        self.vehicle = vehicle
        self.participants = sorted(participants, key=lambda p: getattr(p, "role", Role.TRANSPORT))
        """In the order :class:`~sitl.runtime.simulation.Simulation` runs them (the roles': the
        recorder first, so its first row is the state before anything acted)."""
        self.stop_reason = ""
        self.stopping = False
        self.settle_mm = 0.0  # watch_settled's tolerance for the next steps (0: none)
        wanted = [p.events_wanted for p in self.participants]
        self._prompt_events = None if None in wanted else tuple(t for types in wanted for t in types)
        """The event types some participant must see right after the step (None: every type)."""
        self._logs: np.ndarray | None = None  # the group's logs, this lane's row of them (set by the run)
        self._index = 0

    @property
    def log(self) -> np.ndarray | None:
        """The flight log so far (rows x LOG_COLUMNS; row k after step k + 1); None before the run."""
        if self._logs is None:
            return None
        return self._logs[self._index, :min(self.vehicle.steps, self._logs.shape[1])]

    def watch_settled(self, tolerance_mm: float) -> None:
        """Run the participants again after the first step at whose end the altitude reference rests
        and the vehicle is within ``tolerance_mm`` of it, climbing slower than that per second
        (checked by the group with the airframe alone; asked afresh before each step)."""
        self.settle_mm = tolerance_mm

    def stop(self, reason: str = "stopped") -> None:
        """End this lane's flight after the current step (the others fly on)."""
        if not self.stopping:
            self.stop_reason, self.stopping = reason, True


@dataclass(frozen=True)
class LaneReport:
    """How one lane ended: steps flown, simulated seconds, and why it stopped."""

    steps: int
    sim_time_s: float
    stop_reason: str


class SteppedGroup:
    """Steps a list of airframes one by one (any airframe); the reference for the compiled group.

    :meth:`fly` steps the airframes of ``lanes`` (indices) until a step after
    which one of them needs its logic run, and returns those indices. Watches
    are per lane, set with :meth:`set_watch`.
    """

    def __init__(self, airframes: Sequence, log_steps: int) -> None:
        n = len(airframes)
        self.airframes = list(airframes)
        self.logs = np.zeros((n, max(1, log_steps), _LOG_WIDTH))
        self.steps = np.zeros(n, dtype=np.int64)
        self._watches: list = [None] * n

    def step_count(self, i: int) -> int:
        """The steps airframe ``i`` has flown."""
        return int(self.steps[i])

    def set_watch(self, i: int, watch, at_step: float, settle_mm: float = 0.0) -> None:
        """Lane ``i``'s vehicle watch, with ``at_step`` the earliest step its participants ask for too,
        and ``settle_mm`` (0: none) the tolerance of :meth:`Lane.watch_settled`."""
        self._watches[i] = (watch, min(watch.at_step, at_step), settle_mm)

    def fly(self, lanes: np.ndarray) -> list[int]:
        """Step the airframes of ``lanes`` together until some need their logic; their indices."""
        airframes, logs, steps, watches = self.airframes, self.logs, self.steps, self._watches
        capacity = logs.shape[1]
        while True:
            flagged = []
            for i in lanes.tolist():
                af = airframes[i]
                af.step()
                s = int(steps[i]) + 1
                steps[i] = s
                if s <= capacity:
                    logs[i, s - 1] = log_row(af)
                watch, at, settle = watches[i]
                if (s >= at or (watch.arrived and af.arrived) or (watch.ground and af.on_ground) or
                        (settle > 0.0 and settled(af, settle)) or
                        (watch.crash and (af.touchdown_mm_s < -watch.crash_speed_mm_s
                                          or af.tilt_steps > watch.crash_tilt_steps))):
                    flagged.append(i)
            if flagged:
                return flagged


def settled(airframe, tolerance_mm: float) -> bool:
    """The altitude reference rests and the vehicle is within ``tolerance_mm`` of it, slower than that per s."""
    o, ref = airframe.outputs(), airframe.reference()
    return ref[5] == 0.0 and abs(o[2] - ref[2]) <= tolerance_mm and abs(o[5]) <= tolerance_mm


def make_group(airframes: Sequence, log_steps: int):
    """The group that steps ``airframes``: compiled when every one is (model.kernel), else Python."""
    if airframes and all(getattr(af, "compiled", False) for af in airframes):
        from model.kernel.airframe import CompiledGroup

        return CompiledGroup(airframes, log_steps)
    return SteppedGroup(airframes, log_steps)


class BatchRun:
    """Flies ``lanes`` in lockstep until every lane has stopped (see the module docstring).

    ``max_steps`` bounds each lane's flight (and its log); a lane still flying
    then is stopped with that reason.
    """

    def __init__(self, lanes: Sequence[Lane], max_steps: int, group=None) -> None:
        if not lanes:
            raise ValueError("a batch run needs at least one lane")
        self.lanes = list(lanes)
        self.max_steps = int(max_steps)
        self.group = group if group is not None else make_group([l.vehicle.airframe for l in lanes], self.max_steps)

    def stop(self, reason: str = "stopped") -> None:
        """End every lane's flight after its current step (a signal's stop: see ``tools.cli``)."""
        for lane in self.lanes:
            lane.stop(reason)

    def run(self) -> list[LaneReport]:
        lanes, group = self.lanes, self.group
        for i, lane in enumerate(lanes):
            lane._logs, lane._index = group.logs, i
            for p in lane.participants:
                p.start(lane)
            self._begin(i, lane)
        flying = np.array([i for i, lane in enumerate(lanes) if not lane.stopping], dtype=np.int64)
        try:
            while flying.size:
                stopped = []
                for i in group.fly(flying):
                    lane = lanes[i]
                    vehicle = lane.vehicle
                    vehicle.steps = group.step_count(i)
                    vehicle.end_step()
                    events = vehicle.take_events()
                    for p in lane.participants:
                        p.after_step(lane, events)
                    if vehicle.steps >= self.max_steps and not lane.stopping:
                        lane.stop(f"{self.max_steps} steps flown")
                    if lane.stopping:
                        stopped.append(i)
                    else:
                        self._begin(i, lane)
                if stopped:
                    flying = flying[~np.isin(flying, stopped)]
        finally:
            for lane in lanes:
                for p in reversed(lane.participants):
                    p.close(lane)
        return [LaneReport(lane.vehicle.steps, lane.vehicle.steps * lane.vehicle.period_ms / 1000.0,
                           lane.stop_reason) for lane in lanes]

    def _begin(self, i: int, lane: Lane) -> None:
        """Lane ``i``'s logic before the next step, and the watch the group flies it under."""
        vehicle = lane.vehicle
        for p in lane.participants:
            p.before_step(lane)
        vehicle.begin_step()
        at = self.max_steps
        events = vehicle.events
        if events:
            prompt = lane._prompt_events
            if prompt is None or any(isinstance(e, prompt) for e in events):
                at = vehicle.steps + 1  # they reach the participants after the step, as in Simulation
        lane.settle_mm = 0.0
        for p in lane.participants:
            at = min(at, p.attention_step(lane))
        self.group.set_watch(i, vehicle.watch(), at, lane.settle_mm)
