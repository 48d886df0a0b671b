"""``sitl-tools fly``: a closed-loop mission flown offline (the source's control.m).

Take off, fly a pattern through the vehicle's waypoint buffer (respecting
flow control, as a Bridge Module does), report how well it tracked. Runs in
lockstep. The tracking error is the distance from the vehicle to the
pattern's polyline (3D), from the moment the first pattern waypoint becomes
active until the last one is reached.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from sitl.runtime.config import DEFAULT_HOME, Config
from sitl.core.events import WaypointReached, WaypointStarted
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation, build_vehicle
from sitl.core.vehicle import FlightPhase, Waypoint
from tools.patterns import PATTERNS, pattern_points

__all__ = ["add_arguments", "run", "PatternPilot", "FlightResult", "FlightPlan", "flight_plan", "fly_pattern",
           "path_distances"]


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


@dataclass(frozen=True)
class FlightResult:
    pattern: str
    speed_m_s: float
    model: str
    kappa: str
    completed: bool
    max_tracking_error_m: float
    mean_tracking_error_m: float
    duration_s: float
    flight_time_s: float
    wall_s: float
    realtime_factor: float
    saturated_fraction: float
    waypoints: int
    steps: int


class PatternPilot(Participant):
    """Takes off, feeds the pattern's waypoints as flow control allows, watches them reached."""

    name = "pattern pilot"

    def __init__(self, waypoints: list[Waypoint], timeout_s: float) -> None:
        self.pending = list(waypoints)
        self.total = len(waypoints)
        self.timeout_s = timeout_s
        self.reached = 0
        self.positions: list[tuple[float, float, float]] = []
        self.saturated_steps = 0
        self.started_ms: int | None = None
        self.finished_ms: int | None = None

    def start(self, sim: Simulation) -> None:
        sim.vehicle.take_off()

    def before_step(self, sim: Simulation) -> None:
        v = sim.vehicle
        if self.pending and v.may_send:
            v.push_waypoint(self.pending.pop(0))

    def after_step(self, sim: Simulation, events) -> None:
        v = sim.vehicle
        for e in events:
            if isinstance(e, WaypointStarted) and self.started_ms is None:
                self.started_ms = e.time_ms
            elif isinstance(e, WaypointReached):
                self.reached += 1
                if self.reached == self.total:
                    self.finished_ms = e.time_ms
                    sim.stop("pattern completed")
        if self.started_ms is not None and self.finished_ms is None:
            o = v.airframe.outputs()
            self.positions.append((o[0], o[1], o[2]))
            self.saturated_steps += v.airframe.saturated
        if v.time_s >= self.timeout_s and not sim.stopping:
            sim.stop(f"timeout after {self.timeout_s:g} s")


@dataclass(frozen=True)
class FlightPlan:
    """What a pattern flight flies: its waypoints, the polyline the tracking is measured against
    (home at the pattern's altitude, then the waypoints; mm) and when it gives up (s)."""

    waypoints: list[Waypoint]
    path_mm: np.ndarray
    timeout_s: float


def flight_plan(config: Config, *, pattern: str = "figure8", speed_m_s: float = 1.0, size_m: float = 8.0,
                altitude_m: float | None = None, timeout_s: float | None = None,
                waypoints: list[Waypoint] | None = None) -> FlightPlan:
    """The plan :func:`fly_pattern` flies (the batch engine flies the same one): ``pattern``'s
    waypoints, or ``waypoints`` given (a mission file's; those without a speed fly ``speed_m_s``)."""
    speed_mm_s = speed_m_s * 1e3
    if waypoints is None:
        altitude_mm = config.guidance.takeoff_height_mm if altitude_m is None else altitude_m * 1e3
        points = pattern_points(pattern, size_m * 1e3, altitude_mm)
        waypoints = [Waypoint(x, y, z, 0.0, speed_mm_s=speed_mm_s) for x, y, z in points]
        start = (0.0, 0.0, altitude_mm)
    else:
        waypoints = [w if w.speed_mm_s is not None else replace(w, speed_mm_s=speed_mm_s) for w in waypoints]
        points = [(w.x_mm, w.y_mm, w.z_mm) for w in waypoints]
        start = (0.0, 0.0, config.guidance.takeoff_height_mm)
        speed_mm_s = min(w.speed_mm_s for w in waypoints)
    path = np.array([start] + list(points))
    length_mm = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    effective = min(speed_mm_s, config.guidance.speed_cap_mm_s)
    if timeout_s is None:
        timeout_s = 3.0 * length_mm / effective + 120.0
    return FlightPlan(waypoints, path, timeout_s)


def fly_pattern(config: Config, *, pattern: str = "figure8", speed_m_s: float = 1.0,
                size_m: float = 8.0, altitude_m: float | None = None, timeout_s: float | None = None,
                participants=(), gain_table=None, waypoints: list[Waypoint] | None = None) -> FlightResult:
    """Fly ``pattern`` (or ``waypoints``, ``pattern`` then only names them) in lockstep with
    ``config`` and measure the tracking.

    ``gain_table`` (a :class:`model.kappa.GainTable`, e.g. from ``--kappa-file``)
    is flown when ``config.control.kappa`` is ``table``.
    """
    from model.units import Home

    plan = flight_plan(config, pattern=pattern, speed_m_s=speed_m_s, size_m=size_m, altitude_m=altitude_m,
                       timeout_s=timeout_s, waypoints=waypoints)
    waypoints, path, timeout_s = plan.waypoints, plan.path_mm, plan.timeout_s
    vehicle = build_vehicle(config, home=Home(*DEFAULT_HOME), heading_rad=0.0, gain_table=gain_table)
    pilot = PatternPilot(waypoints, timeout_s)
    sim = Simulation(vehicle, None, [pilot, *participants])
    wall0 = time.perf_counter()
    report = sim.run()
    wall = time.perf_counter() - wall0
    completed = pilot.finished_ms is not None and vehicle.phase is FlightPhase.FLYING
    if pilot.positions:
        errors = path_distances(np.asarray(pilot.positions), path) / 1e3
        max_err, mean_err = float(errors.max()), float(errors.mean())
    else:
        max_err = mean_err = math.nan
    flight_ms = ((pilot.finished_ms if pilot.finished_ms is not None else vehicle.dsp_time_ms)
                 - (pilot.started_ms or 0))
    return FlightResult(
        pattern=pattern, speed_m_s=speed_m_s, model=config.sim.model, kappa=config.control.kappa,
        completed=completed, max_tracking_error_m=max_err, mean_tracking_error_m=mean_err,
        duration_s=report.sim_time_s, flight_time_s=flight_ms / 1e3, wall_s=wall,
        realtime_factor=report.sim_time_s / wall if wall > 0 else math.inf,
        saturated_fraction=pilot.saturated_steps / max(1, len(pilot.positions)),
        waypoints=len(waypoints), steps=report.steps,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sitl.runtime.cli import add_vehicle_args

    parser.add_argument("--pattern", choices=sorted(PATTERNS), default="figure8",
                        help="figure8 (default), square or line")
    parser.add_argument("--speed", type=float, default=1.0, metavar="M_S",
                        help="commanded waypoint speed in m/s (default 1)")
    parser.add_argument("--size", type=float, default=8.0, metavar="M", help="pattern size in m (default 8)")
    parser.add_argument("--altitude", type=float, metavar="M", help="pattern altitude (default: take-off height)")
    parser.add_argument("--timeout", type=float, metavar="S", help="give up after S simulated seconds")
    add_vehicle_args(parser)
    parser.add_argument("--record", metavar="FILE.rrd", help="save a Rerun recording of the flight")
    parser.add_argument("--rerun", action="store_true", help="stream live to a spawned Rerun viewer")
    parser.add_argument("--rerun-connect", metavar="ADDR", help="stream live to a running Rerun viewer")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from sitl.runtime.cli import config_from_args, gain_table_from_args
    from sitl.runtime.participant import UserError

    for name in ("speed", "size"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"--{name} {value}: must be a finite number > 0")
    config = config_from_args(args)
    gain_table = gain_table_from_args(args, config)
    participants = []
    if config.recording.enabled:
        from sitl.runtime.recording import make_recorder

        participants.append(make_recorder(config.recording))
    result = fly_pattern(config, pattern=args.pattern, speed_m_s=args.speed, size_m=args.size,
                         altitude_m=args.altitude, timeout_s=args.timeout, participants=participants,
                         gain_table=gain_table)
    if args.json:
        print(json.dumps(result.__dict__))
    else:
        status = "completed" if result.completed else "NOT completed"
        print(f"{result.pattern} at {result.speed_m_s:g} m/s ({result.model}, kappa {result.kappa}): {status}\n"
              f"  tracking error max {result.max_tracking_error_m:.3f} m, mean {result.mean_tracking_error_m:.3f} m\n"
              f"  {result.waypoints} waypoints in {result.flight_time_s:.1f} s "
              f"({result.duration_s:.1f} s simulated in all, {result.wall_s:.2f} s wall, "
              f"x{result.realtime_factor:.0f} real time)\n"
              f"  inputs saturated {100 * result.saturated_fraction:.1f} % of the time")
    return 0 if result.completed else 1
