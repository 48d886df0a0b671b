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
from sitl.core.events import ErrorInjected
from sitl.runtime.config import ConfigError
from sitl.runtime.participant import Participant
from tools.campaign.spec import SEED_COLUMN, CampaignSpec
from tools.fly import FlightResult, fly_pattern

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
    """Notes whether the vehicle reported a crash (DSP error 23) during the run."""

    name = "crash watch"

    def __init__(self) -> None:
        self.crashed = False

    def after_step(self, sim, events) -> None:
        for e in events:
            if isinstance(e, ErrorInjected) and e.code == CRASH_CODE:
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


def run_one(spec: CampaignSpec, run: int, participants=()) -> tuple[dict, float]:
    """Fly run ``run``; its result row and the wall seconds it took. ``participants`` ride along
    (a recorder, for ``--rerun-worst``); they observe and change nothing."""
    t0 = time.perf_counter()
    try:
        draw = spec.draw(run)
    except ConfigError as exc:  # the row keeps what was drawn, to show which values were refused
        drawn = {k: (v if k == SEED_COLUMN else float(v)) for k, v in spec.draw_values(run).items()}
        row = {"run": run, **drawn, **_empty_metrics(spec), "crashed": False, "failed": True,
               "min_separation_m": math.nan, "error": str(exc)}
        return row, time.perf_counter() - t0
    watch = CrashWatch()
    m = spec.mission
    result = fly_pattern(draw.config, pattern=m.pattern, speed_m_s=m.speed_m_s, size_m=m.size_m,
                         altitude_m=m.altitude_m, timeout_s=m.timeout_s, heading=m.heading,
                         participants=[watch, *participants], waypoints=m.waypoint_list)
    metrics = flatten_metrics(result)
    row = {"run": run, **draw.values, **metrics, "crashed": watch.crashed,
           "failed": (not result.completed) or watch.crashed, "min_separation_m": math.nan, "error": ""}
    return row, time.perf_counter() - t0


def run_shard(spec: CampaignSpec, shard: int, runs: list[int]) -> ShardResult:
    """Fly ``runs`` one after the other (on whatever worker this is called)."""
    rows, wall = [], 0.0
    for run in runs:
        row, seconds = run_one(spec, run)
        rows.append(row)
        wall += seconds
    return ShardResult(shard, rows, wall)
