"""``sitl-tools fly``: a closed-loop mission flown offline (the source's control.m).

Take off, fly a pattern through the vehicle's waypoint buffer (respecting
flow control, as a Bridge Module does), report how well it tracked. Runs in
lockstep. Figures (:class:`FlightResult`):

* tracking error: the distance from the vehicle to the pattern's polyline
  (3D), from the end of the take-off until the last waypoint is reached.
  The take-off ends when the vehicle reports flying and has settled: its
  altitude reference has stopped and it is within TAKEOFF_SETTLED_MM of it,
  climbing slower than TAKEOFF_SETTLED_MM per second; only then does the
  pilot send the pattern. The take-off's own error (distance to the vertical line it
  climbs) is reported apart;
* ``commanded_speed_m_s`` (what was asked) and ``cruise_speed_m_s``: the
  vehicle's mean horizontal speed while the reference flies steadily (neither
  accelerating nor braking, faster than half its top speed) -- the speed it
  holds on the legs;
  a commanded speed above the envelope's cruise speed is flown at that speed
  and said on standard error;
* per input, the total variation per second (sum |du| / time, servo units/s)
  and the reversals per second (changes of the direction in which the input
  moves) over the same span: how smooth the inputs are.

``--heading path`` (default) points every waypoint along the leg that
arrives at it, so kappa(yaw) is exercised over the whole turn; ``fixed``
keeps heading 0. With ``--record`` the figures are also written into the
recording (an event at the end of the flight).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from model.params import INPUT_NAMES
from sitl.core.events import WaypointReached
from sitl.core.vehicle import FlightPhase, Waypoint
from sitl.runtime.config import DEFAULT_HOME, Config
from sitl.runtime.batch import LOG_COLUMNS, BatchRun, Lane, log_row, settled
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation, build_vehicle
from tools.cli import stopped_by_signals
from tools.patterns import PATTERNS, pattern_points

__all__ = ["add_arguments", "run", "PatternPilot", "PatternFlight", "FlightResult", "plan_pattern", "fly_pattern",
           "fly_patterns", "path_distances",
           "input_smoothness", "HEADINGS"]

HEADINGS = ("path", "fixed")
TAKEOFF_SETTLED_MM = 20.0
"""The take-off is over when the vehicle flies within this of its resting altitude reference (and this many mm/s)."""
STEADY_ACCEL_FRACTION = 0.05
"""The reference counts as steady while its speed changes by less than this fraction of the
envelope's acceleration (cruise speed is measured there)."""
LANDED_LINGER_S = 10.0
"""A flight that lands before its pattern is flown (a failsafe) ends this long after touchdown."""
CRUISE_FRACTION = 0.5
"""... and flies faster than this fraction of its top speed (the crawl into a stop is not cruising)."""


def path_distances(points: np.ndarray, path: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Distance of each point (N x 3) to the polyline ``path`` (M x 3), same units."""
    a, b = path[:-1], path[1:]
    ab = b - a
    len2 = np.einsum("ij,ij->i", ab, ab)
    len2 = np.where(len2 > 0, len2, 1.0)
    out = np.empty(len(points))
    for start in range(0, len(points), chunk):
        p = points[start:start + chunk, None, :]
        t = np.clip(np.einsum("nmk,mk->nm", p - a, ab) / len2, 0.0, 1.0)
        nearest = a + t[..., None] * ab
        out[start:start + chunk] = np.sqrt(((p - nearest) ** 2).sum(axis=2)).min(axis=1)
    return out


def input_smoothness(inputs: np.ndarray, period_s: float) -> tuple[list[float], list[float]]:
    """Per input column: total variation per second and direction reversals per second.

    A reversal is a move whose direction is opposite to the previous move's
    (steps where the input does not move are skipped).
    """
    duration = max(period_s, (len(inputs) - 1) * period_s)
    du = np.diff(inputs, axis=0)
    tv = (np.abs(du).sum(axis=0) / duration).tolist()
    reversals = []
    for col in du.T:
        moves = np.sign(col[col != 0])
        reversals.append(float(np.count_nonzero(moves[1:] != moves[:-1])) / duration)
    return tv, reversals


@dataclass(frozen=True)
class FlightResult:
    pattern: str
    speed_m_s: float
    commanded_speed_m_s: float
    cruise_speed_m_s: float
    envelope_cruise_m_s: float
    heading: str
    model: str
    kappa: str
    law: str
    completed: bool
    max_tracking_error_m: float
    mean_tracking_error_m: float
    takeoff_max_error_m: float
    duration_s: float
    flight_time_s: float
    wall_s: float
    realtime_factor: float
    saturated_fraction: float
    waypoints: int
    steps: int
    input_total_variation: dict = field(default_factory=dict)
    input_reversals_per_s: dict = field(default_factory=dict)

    def summary(self) -> str:
        status = "completed" if self.completed else "NOT completed"
        tv = ", ".join(f"{k} {v:.0f}" for k, v in self.input_total_variation.items())
        rev = ", ".join(f"{k} {v:.2f}" for k, v in self.input_reversals_per_s.items())
        return (f"{self.pattern} at {self.commanded_speed_m_s:g} m/s (heading {self.heading}, {self.model}, "
                f"law {self.law}, kappa {self.kappa}): {status}\n"
                f"  tracking error after take-off: max {self.max_tracking_error_m:.3f} m, "
                f"mean {self.mean_tracking_error_m:.3f} m (take-off: max {self.takeoff_max_error_m:.3f} m)\n"
                f"  cruise speed {self.cruise_speed_m_s:.2f} m/s (envelope {self.envelope_cruise_m_s:g} m/s)\n"
                f"  {self.waypoints} waypoints in {self.flight_time_s:.1f} s "
                f"({self.duration_s:.1f} s simulated in all, {self.wall_s:.3f} s wall, "
                f"x{self.realtime_factor:.0f} real time)\n"
                f"  inputs saturated {100 * self.saturated_fraction:.1f} % of the time\n"
                f"  input total variation (units/s): {tv}\n"
                f"  input reversals per s: {rev}")


class PatternPilot(Participant):
    """Takes off, feeds the pattern's waypoints as flow control allows, logs the flight.

    Under :class:`~sitl.runtime.simulation.Simulation` it logs a
    :data:`~sitl.runtime.batch.LOG_COLUMNS` row after every step itself;
    under :class:`~sitl.runtime.batch.BatchRun` the run keeps the log and the
    pilot runs only when it has something to do (:meth:`attention_step`).
    ``flying_step``: the steps flown when the take-off was over (see the
    module docstring); ``finished_ms``: when the last waypoint was reached.
    """

    name = "pattern pilot"
    events_wanted = (WaypointReached,)

    def __init__(self, waypoints: list[Waypoint], timeout_s: float) -> None:
        self.pending = list(waypoints)
        self.total = len(waypoints)
        self.timeout_s = timeout_s
        self.reached = 0
        self._rows: list[tuple[float, ...]] = []
        self._host = None  # what the pilot flew in (a Lane keeps the flight log)
        self.flying_step: int | None = None
        self.flying_ms: int | None = None  # the take-off is over (see the module docstring)
        self.finished_ms: int | None = None
        self.last_step = 0
        self._timeout_step: int | None = None
        self._landed_step: int | None = None  # the steps count at which a landed flight ends
        self.on_finish = None  # called with the simulation when the flight ends

    def start(self, sim: Simulation) -> None:
        sim.vehicle.take_off()

    def before_step(self, sim: Simulation) -> None:
        v = sim.vehicle
        if self.flying_ms is not None and self.pending and v.may_send:
            v.push_waypoint(self.pending.pop(0))

    def after_step(self, sim: Simulation, events) -> None:
        v = sim.vehicle
        af = v.airframe
        self.last_step = v.steps
        if self.flying_ms is None and v.phase is FlightPhase.FLYING and settled(af, TAKEOFF_SETTLED_MM):
            self.flying_ms, self.flying_step = v.dsp_time_ms, v.steps
        for e in events:
            if isinstance(e, WaypointReached):
                self.reached += 1
                if self.reached == self.total:
                    self.finished_ms = e.time_ms
                    sim.stop("pattern completed")
        if v.crashed and not sim.stopping:
            sim.stop("crashed")
        elif self.flying_ms is not None and v.phase is FlightPhase.LANDED and not sim.stopping:
            if self._landed_step is None:  # a failsafe's landing: nothing more to fly once it has settled
                self._landed_step = v.steps + round(LANDED_LINGER_S * 1000 / v.period_ms)
            if v.steps >= self._landed_step:
                sim.stop("landed before the pattern was flown")
        if self._host is None:
            self._host = sim
        if not getattr(sim, "keeps_log", False):  # an event-driven run keeps the log itself
            self._rows.append(log_row(af))
        if v.time_s >= self.timeout_s and not sim.stopping:
            sim.stop(f"timeout after {self.timeout_s:g} s")
        if sim.stopping and self.on_finish is not None:
            self.on_finish(sim)
            self.on_finish = None

    def attention_step(self, sim) -> float:
        v = sim.vehicle
        if self.flying_ms is None and v.phase is FlightPhase.FLYING:
            watch = getattr(sim, "watch_settled", None)
            if watch is None:
                return v.steps + 1
            watch(TAKEOFF_SETTLED_MM)  # the run's group checks the settling with the airframe alone
        elif self.flying_ms is not None and self.pending and v.may_send:
            return v.steps + 1
        if self._timeout_step is None:  # the first steps count whose time reaches the timeout
            period = v.period_ms
            k = max(0, math.ceil(self.timeout_s * 1000.0 / period) - 1)
            while k * period / 1000.0 < self.timeout_s:
                k += 1
            self._timeout_step = k
        if self._landed_step is not None:
            return min(self._timeout_step, self._landed_step)
        return self._timeout_step

    def flight_log(self) -> np.ndarray:
        """Every step's LOG_COLUMNS row, from the first step to the last flown (steps x columns)."""
        log = getattr(self._host, "log", None)
        if log is not None:
            return log[:self.last_step]
        return np.asarray(self._rows, float).reshape(-1, len(LOG_COLUMNS))

    @property
    def tracked(self) -> np.ndarray:
        """The rows from the end of the take-off to the end of the flight (none if it never ended)."""
        if self.flying_step is None:
            return np.zeros((0, len(LOG_COLUMNS)))
        return self.flight_log()[self.flying_step - 1:]

    @property
    def takeoff(self) -> np.ndarray:
        """The true positions (mm) during the take-off (every step before its end)."""
        log = self.flight_log()
        end = self.flying_step - 1 if self.flying_step is not None else len(log)
        return log[:end, :3]

    @property
    def saturated_steps(self) -> int:
        return int(self.tracked[:, LOG_COLUMNS.index("saturated")].sum())


def _waypoints(points, speed_mm_s: float, heading: str) -> list[Waypoint]:
    out, prev = [], (0.0, 0.0)
    for x, y, z in points:
        yaw = 0.0
        if heading == "path":
            yaw = math.atan2(y - prev[1], x - prev[0]) / (2 * math.pi) * 4096
        out.append(Waypoint(x, y, z, yaw, speed_mm_s=speed_mm_s))
        prev = (x, y)
    return out


class PatternFlight:
    """One pattern flight made ready (:func:`plan_pattern`): its vehicle, pilot and riders, and
    what its figures are measured against; :meth:`result` turns how it ended into a FlightResult."""

    def __init__(self, config: Config, *, pattern: str, speed_m_s: float, size_m: float,
                 altitude_m: float | None, timeout_s: float | None, heading: str, participants,
                 gain_table, waypoints: list[Waypoint] | None) -> None:
        from model.units import Home

        if heading not in HEADINGS:
            raise ValueError(f"heading must be one of {HEADINGS}, got {heading!r}")
        self.config, self.pattern, self.speed_m_s, self.heading = config, pattern, speed_m_s, heading
        speed_mm_s = speed_m_s * 1e3
        if waypoints is None:
            altitude_mm = config.guidance.takeoff_height_mm if altitude_m is None else altitude_m * 1e3
            points = pattern_points(pattern, size_m * 1e3, altitude_mm)
            waypoints = _waypoints(points, speed_mm_s, heading)
        else:
            altitude_mm = config.guidance.takeoff_height_mm
            waypoints = [w if w.speed_mm_s is not None else replace(w, speed_mm_s=speed_mm_s) for w in waypoints]
            points = [(w.x_mm, w.y_mm, w.z_mm) for w in waypoints]
        self.waypoints, self.altitude_mm = waypoints, altitude_mm
        self.path = np.array([(0.0, 0.0, altitude_mm)] + list(points))
        length_mm = float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1)))
        flown = config.envelope.clamp_speed(speed_mm_s)
        if timeout_s is None:
            timeout_s = 3.0 * length_mm / min(flown, 1000.0) + 120.0
        self.vehicle = build_vehicle(config, home=Home(*DEFAULT_HOME), heading_rad=0.0, gain_table=gain_table,
                                     max_ahead=config.dsp.buffer_capacity)  # fly never retunes the buffer
        for w in waypoints:  # a waypoint the DSP refuses is refused now, before the flight is sized
            self.vehicle.check_waypoint(w)
        self.pilot = PatternPilot(waypoints, timeout_s)
        self.max_steps = math.ceil(timeout_s * 1000.0 / self.vehicle.period_ms) + 1
        """A bound the pilot's timeout always stops the flight within."""
        self.figures: dict = {}
        self.measuring_s = 0.0
        self.pilot.on_finish = self._measure_into_recording
        self.riders = [self.pilot, *participants]

    @property
    def event_driven(self) -> bool:
        """Every rider says when it needs to run (so :class:`~sitl.runtime.batch.BatchRun` may fly it)."""
        return all(type(p).attention_step is not Participant.attention_step for p in self.riders)

    def fly(self, wall0: float | None = None) -> FlightResult:
        """Fly it alone -- event-driven when every rider allows, else step by step (the same flight) --
        and measure it; ``wall0``: when its wall time started (default: now)."""
        wall0 = time.perf_counter() if wall0 is None else wall0
        if self.event_driven:
            run = BatchRun([Lane(self.vehicle, self.riders)], self.max_steps)
            with stopped_by_signals(run.stop):
                report = run.run()[0]
        else:
            run = Simulation(self.vehicle, None, self.riders)
            with stopped_by_signals(run.stop):
                report = run.run()
        return self.result(report.sim_time_s, report.steps, time.perf_counter() - wall0)

    def _figures(self) -> dict:
        return _measure(self.pilot, self.path, self.altitude_mm, self.config.period_s,
                        self.config.envelope.accel_mm_s2)

    def _measure_into_recording(self, sim) -> None:  # while it is open (not counted as simulation time)
        if sim.recorder is not None:
            t0 = time.perf_counter()
            self.figures.update(self._figures())
            sim.recorder.log_event("fly: " + json.dumps(self.figures), "INFO", "fly")
            self.measuring_s = time.perf_counter() - t0

    def result(self, sim_time_s: float, steps: int, wall_s: float) -> FlightResult:
        """The figures of the flight that ended after ``steps`` (``wall_s``: its share of the wall time)."""
        pilot, vehicle, config = self.pilot, self.vehicle, self.config
        wall = wall_s - self.measuring_s
        if not self.figures:
            self.figures.update(self._figures())
        completed = pilot.finished_ms is not None and vehicle.phase is FlightPhase.FLYING
        flight_ms = ((pilot.finished_ms if pilot.finished_ms is not None else vehicle.dsp_time_ms)
                     - (pilot.flying_ms or 0))
        return FlightResult(
            pattern=self.pattern, speed_m_s=self.speed_m_s, commanded_speed_m_s=self.speed_m_s,
            envelope_cruise_m_s=config.envelope.cruise_speed_mm_s / 1e3, heading=self.heading,
            model=config.sim.model, kappa=config.control.kappa if vehicle.airframe.controlled else "none",
            law=config.control.law if vehicle.airframe.controlled else "none",
            completed=completed, duration_s=sim_time_s, flight_time_s=flight_ms / 1e3, wall_s=wall,
            realtime_factor=sim_time_s / wall if wall > 0 else math.inf,
            saturated_fraction=pilot.saturated_steps / max(1, len(pilot.tracked)),
            waypoints=len(self.waypoints), steps=steps, **self.figures,
        )


def plan_pattern(config: Config, *, pattern: str = "figure8", speed_m_s: float = 1.0,
                 size_m: float = 8.0, altitude_m: float | None = None, timeout_s: float | None = None,
                 heading: str = "path", participants=(), gain_table=None,
                 waypoints: list[Waypoint] | None = None) -> PatternFlight:
    """A pattern flight ready to fly (the arguments of :func:`fly_pattern`)."""
    return PatternFlight(config, pattern=pattern, speed_m_s=speed_m_s, size_m=size_m, altitude_m=altitude_m,
                         timeout_s=timeout_s, heading=heading, participants=participants, gain_table=gain_table,
                         waypoints=waypoints)


def fly_pattern(config: Config, **kwargs) -> FlightResult:
    """Fly ``pattern`` in lockstep with ``config`` and measure the tracking (see the module docstring).

    Keywords as :func:`plan_pattern`: ``pattern``, ``speed_m_s``, ``size_m``,
    ``altitude_m``, ``timeout_s``, ``heading``, ``participants``,
    ``gain_table`` (a :class:`model.kappa.GainTable`, e.g. from
    ``--kappa-file``, flown when ``config.control.kappa`` is ``table``),
    ``waypoints`` (a mission file's, model frame, flown instead of the
    pattern, which then only names them; those without a speed fly
    ``speed_m_s``, and the take-off height is the altitude the tracking path
    starts at). When every participant says when it needs to run the flight
    is event-driven (:mod:`sitl.runtime.batch`), else stepped by
    :class:`~sitl.runtime.simulation.Simulation`: the same flight either way.
    """
    return plan_pattern(config, **kwargs).fly()


def fly_patterns(flights: list[PatternFlight]) -> list[FlightResult]:
    """Fly event-driven ``flights`` together in one :class:`~sitl.runtime.batch.BatchRun` (their
    airframes stepped as one group); each flies exactly as alone. Wall time is shared out evenly."""
    if not all(f.event_driven for f in flights):
        raise ValueError("fly_patterns flies event-driven flights only (participants with attention_step)")
    wall0 = time.perf_counter()
    reports = BatchRun([Lane(f.vehicle, f.riders) for f in flights], max(f.max_steps for f in flights)).run()
    share = (time.perf_counter() - wall0) / len(flights)
    return [f.result(r.sim_time_s, r.steps, share) for f, r in zip(flights, reports)]


_X, _VX, _SPC, _REF_VX = (LOG_COLUMNS.index(c) for c in ("x", "vx", "spc", "ref_vx"))


def _measure(pilot: PatternPilot, path: np.ndarray, altitude_mm: float, period_s: float,
             accel_mm_s2: float) -> dict:
    rows = pilot.tracked
    nan = math.nan
    out = {"max_tracking_error_m": nan, "mean_tracking_error_m": nan, "takeoff_max_error_m": nan,
           "cruise_speed_m_s": nan, "input_total_variation": {}, "input_reversals_per_s": {}}
    takeoff = pilot.takeoff
    if len(takeoff):
        climb = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, altitude_mm]])
        out["takeoff_max_error_m"] = float(path_distances(takeoff, climb).max() / 1e3)
    if len(rows) < 2:
        return out
    errors = path_distances(rows[:, _X:_X + 3], path) / 1e3
    out["max_tracking_error_m"], out["mean_tracking_error_m"] = float(errors.max()), float(errors.mean())
    speed = np.hypot(rows[:, _VX], rows[:, _VX + 1])
    ref_speed = np.hypot(rows[:, _REF_VX], rows[:, _REF_VX + 1])
    basis = ref_speed if np.any(ref_speed > 1.0) else speed  # the primitive model has no moving reference
    change = np.abs(np.diff(basis, prepend=basis[0])) / period_s
    steady = ((basis > CRUISE_FRACTION * basis.max()) & (change <= STEADY_ACCEL_FRACTION * accel_mm_s2))
    if np.any(steady):
        out["cruise_speed_m_s"] = float(speed[steady].mean() / 1e3)
    tv, rev = input_smoothness(rows[:, _SPC:_SPC + 5], period_s)
    out["input_total_variation"] = dict(zip(INPUT_NAMES, tv))
    out["input_reversals_per_s"] = dict(zip(INPUT_NAMES, rev))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from model.params import DESIGN_LAWS
    from sitl.runtime.cli import add_vehicle_args

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("--pattern", choices=sorted(PATTERNS), default="figure8",
                        help="figure8 (default), square or line")
    parser.add_argument("--speed", type=float, default=1.0, metavar="M_S",
                        help="commanded waypoint speed in m/s (default 1; above the envelope's cruise "
                             "speed it is flown at that speed, with a warning)")
    parser.add_argument("--size", type=float, default=8.0, metavar="M", help="pattern size in m (default 8)")
    parser.add_argument("--altitude", type=float, metavar="M", help="pattern altitude (default: take-off height)")
    parser.add_argument("--heading", choices=HEADINGS, default="path",
                        help="waypoint headings: along the path (default) or fixed at 0")
    parser.add_argument("--law", choices=DESIGN_LAWS,
                        help="control law (default: the configuration's, lqi): lqi, lqr (no integrators) "
                             "or seed (the source's LQR, designed without the servo lag)")
    parser.add_argument("--timeout", type=float, metavar="S", help="give up after S simulated seconds")
    add_vehicle_args(parser)
    parser.add_argument("--record", metavar="FILE.rrd", help="save a Rerun recording of the flight")
    parser.add_argument("--rerun", action="store_true", help="stream live to a spawned Rerun viewer")
    parser.add_argument("--rerun-connect", metavar="ADDR", help="stream live to a running Rerun viewer")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from sitl.runtime.cli import config_from_args, gain_table_from_args
    from sitl.runtime.participant import UserError

    for name in ("speed", "size", "timeout"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UserError(f"--{name} {value:g}: must be a finite number > 0")
    if args.altitude is not None and not (math.isfinite(args.altitude) and args.altitude > 0):
        raise UserError(f"--altitude {args.altitude:g}: must be a finite height > 0 m (the pattern is flown "
                        f"above home)")
    config = config_from_args(args)
    if args.law is not None:
        config = config.override("control", law=args.law)
    gain_table = gain_table_from_args(args, config)
    cruise = config.envelope.cruise_speed_mm_s / 1e3
    if args.speed > cruise:
        print(f"sitl-tools fly: warning: --speed {args.speed:g} m/s is above the envelope's cruise speed "
              f"{cruise:g} m/s ([envelope] cruise_speed_mm_s): flown at {cruise:g} m/s", file=sys.stderr)
    participants = []
    if config.recording.enabled:
        from sitl.runtime.recording import make_recorder

        participants.append(make_recorder(config.recording))
    result = fly_pattern(config, pattern=args.pattern, speed_m_s=args.speed, size_m=args.size,
                         altitude_m=args.altitude, timeout_s=args.timeout, heading=args.heading,
                         participants=participants, gain_table=gain_table)
    if args.json:
        print(json.dumps(asdict(result)))
    else:
        print(result.summary())
    return 0 if result.completed else 1
