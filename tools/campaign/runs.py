"""One run of a campaign, and a shard of them: what every backend executes on a worker.

A run is ``sitl-tools fly`` (:func:`tools.fly.fly_pattern`, the single-vehicle
simulator in lockstep) with the configuration the spec draws for it, and a
participant that watches for the DSP's crash report (error 23). Its row
holds the run index, the drawn values, every ``fly`` metric that does not
depend on the machine (wall time and real-time factor are kept apart, in
:class:`ShardResult`), and ``completed``, ``crashed``, ``failed``,
``min_separation_m`` (NaN: a campaign run flies one vehicle) and ``error``
(the configuration the draw produced was refused: the message; else "").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

from model.params import INPUT_NAMES
from sitl.core.events import Crashed, ErrorInjected
from sitl.runtime.config import ConfigError
from sitl.runtime.participant import Participant
from tools.campaign.spec import SEED_COLUMN, CampaignSpec
from sitl.runtime.scenario import Scenario
from tools.fly import FlightResult, fly_patterns, plan_pattern

__all__ = ["run_one", "run_shard", "ShardResult", "METRIC_COLUMNS", "TIMING_FIELDS", "CRASH_CODE", "CrashWatch",
           "flatten_metrics"]

CRASH_CODE = 23
"""The DSP's "crashed" error (dsp-protocol.md): a run that reports it crashed."""
TIMING_FIELDS = ("wall_s", "realtime_factor")
"""FlightResult fields that measure the machine, not the flight: not part of a run's results."""
_PER_INPUT = tuple(f.name for f in fields(FlightResult) if f.default_factory is dict)
"""FlightResult fields that hold one figure per input (a dict): one column each, ``NAME.INPUT``."""
METRIC_COLUMNS = tuple(c for f in fields(FlightResult) if f.name not in TIMING_FIELDS
                       for c in ([f"{f.name}.{i}" for i in INPUT_NAMES] if f.name in _PER_INPUT else [f.name]))
"""Every ``fly`` metric, in FlightResult order (per-input figures flattened)."""


def flatten_metrics(result: FlightResult) -> dict:
    """``result``'s metrics as the columns of :data:`METRIC_COLUMNS` (NaN for a missing per-input figure)."""
    out = {}
    for f in fields(FlightResult):
        if f.name in TIMING_FIELDS:
            continue
        value = getattr(result, f.name)
        if f.name in _PER_INPUT:
            out.update({f"{f.name}.{i}": float(value.get(i, math.nan)) for i in INPUT_NAMES})
        else:
            out[f.name] = value
    return out


class CrashWatch(Participant):
    """Notes whether the vehicle crashed during the run (the core's crash, which the DSP reports
    as error 23, or an injected error 23)."""

    name = "crash watch"
    events_wanted = (Crashed, ErrorInjected)

    def __init__(self) -> None:
        self.crashed = False

    def after_step(self, sim, events) -> None:
        for e in events:
            if isinstance(e, Crashed) or (isinstance(e, ErrorInjected) and e.code == CRASH_CODE):
                self.crashed = True

    def attention_step(self, sim) -> float:
        return math.inf  # events only


@dataclass(frozen=True)
class ShardResult:
    """The rows of one shard (run order) and the wall seconds its runs took on the worker."""

    shard: int
    rows: list[dict]
    wall_s: float


def _empty_metrics(spec: CampaignSpec) -> dict:
    m = spec.mission
    out = {name: math.nan for name in METRIC_COLUMNS}
    out.update(pattern=m.pattern, speed_m_s=m.speed_m_s, commanded_speed_m_s=m.speed_m_s, heading=m.heading,
               model="", kappa="", law="", completed=False, waypoints=0, steps=0)
    return out


def _refused_row(spec: CampaignSpec, run: int, exc: ConfigError) -> dict:
    """The row of a run whose drawn configuration was refused: what was drawn, and why."""
    drawn = {k: (v if k == SEED_COLUMN else float(v)) for k, v in spec.draw_values(run).items()}
    return {"run": run, **drawn, **_empty_metrics(spec), "crashed": False, "failed": True,
            "min_separation_m": math.nan, "error": str(exc)}


def _plan(spec: CampaignSpec, draw, participants=()):
    m = spec.mission
    watch = CrashWatch()
    riders = [watch, *participants]
    if draw.events:  # the mission's scenario and the run's drawn failures
        riders.append(Scenario(list(draw.events), source=f"run {draw.run}"))
    flight = plan_pattern(draw.config, pattern=m.pattern, speed_m_s=m.speed_m_s, size_m=m.size_m,
                          altitude_m=m.altitude_m, timeout_s=m.timeout_s, heading=m.heading,
                          participants=riders, waypoints=m.waypoint_list)
    return flight, watch


def _row(run: int, draw, result: FlightResult, watch: CrashWatch) -> dict:
    return {"run": run, **draw.values, **flatten_metrics(result), "crashed": watch.crashed,
            "failed": (not result.completed) or watch.crashed, "min_separation_m": math.nan, "error": ""}


def run_one(spec: CampaignSpec, run: int, participants=()) -> tuple[dict, float]:
    """Fly run ``run`` alone; its result row and the wall seconds it took. ``participants`` ride
    along (a recorder, for ``--rerun-worst``); they observe and change nothing."""
    t0 = time.perf_counter()
    try:
        draw = spec.draw(run)
        flight, watch = _plan(spec, draw, participants)
    except ConfigError as exc:  # the row keeps what was drawn, to show which values were refused
        return _refused_row(spec, run, exc), time.perf_counter() - t0
    result = flight.fly(t0)
    return _row(run, draw, result, watch), time.perf_counter() - t0


def run_shard(spec: CampaignSpec, shard: int, runs: list[int]) -> ShardResult:
    """Fly ``runs`` together (on whatever worker this is called): every run's vehicle in one
    event-driven batch (:func:`tools.fly.fly_patterns`), each flying exactly as it would alone."""
    t0 = time.perf_counter()
    rows: dict[int, dict] = {}
    planned = []
    for run in runs:
        try:
            draw = spec.draw(run)
            planned.append((run, draw, *_plan(spec, draw)))
        except ConfigError as exc:
            rows[run] = _refused_row(spec, run, exc)
    if planned:
        results = fly_patterns([flight for _, _, flight, _ in planned])
        for (run, draw, _, watch), result in zip(planned, results):
            rows[run] = _row(run, draw, result, watch)
    return ShardResult(shard, [rows[run] for run in runs], time.perf_counter() - t0)
