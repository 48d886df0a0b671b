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

from sitl.core.events import ErrorInjected
from sitl.runtime.config import ConfigError
from sitl.runtime.participant import Participant
from tools.campaign.spec import SEED_COLUMN, CampaignSpec
from tools.fly import FlightResult, fly_pattern

__all__ = ["run_one", "run_shard", "run_shard_batch", "check_batchable", "ENGINES", "ShardResult", "METRIC_COLUMNS",
           "TIMING_FIELDS", "CRASH_CODE", "CrashWatch"]

CRASH_CODE = 23
"""The DSP's "crashed" error (dsp-protocol.md): a run that reports it crashed."""
TIMING_FIELDS = ("wall_s", "realtime_factor")
"""FlightResult fields that measure the machine, not the flight: not part of a run's results."""
METRIC_COLUMNS = tuple(f.name for f in fields(FlightResult) if f.name not in TIMING_FIELDS)
"""Every ``fly`` metric, in FlightResult order."""


class CrashWatch(Participant):
    """Notes whether the vehicle reported a crash (DSP error 23) during the run."""

    name = "crash watch"

    def __init__(self) -> None:
        self.crashed = False

    def after_step(self, sim, events) -> None:
        for e in events:
            if isinstance(e, ErrorInjected) and e.code == CRASH_CODE:
                self.crashed = True


@dataclass(frozen=True)
class ShardResult:
    """The rows of one shard (run order) and the wall seconds its runs took on the worker."""

    shard: int
    rows: list[dict]
    wall_s: float


def _empty_metrics(spec: CampaignSpec) -> dict:
    m = spec.mission
    out = {name: math.nan for name in METRIC_COLUMNS}
    out.update(pattern=m.pattern, speed_m_s=m.speed_m_s, model="", kappa="", completed=False, waypoints=0, steps=0)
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
                         altitude_m=m.altitude_m, timeout_s=m.timeout_s, participants=[watch, *participants],
                         waypoints=m.waypoint_list)
    metrics = {name: getattr(result, name) for name in METRIC_COLUMNS}
    row = {"run": run, **draw.values, **metrics, "crashed": watch.crashed,
           "failed": (not result.completed) or watch.crashed, "min_separation_m": math.nan, "error": ""}
    return row, time.perf_counter() - t0


def run_shard(spec: CampaignSpec, shard: int, runs: list[int], engine: str = "single") -> ShardResult:
    """Fly ``runs`` (on whatever worker this is called): one after the other through ``sitl-tools fly``
    (engine ``single``), or all at once through the batch engine (``batch``)."""
    if engine == "batch":
        return run_shard_batch(spec, shard, runs)
    rows, wall = [], 0.0
    for run in runs:
        row, seconds = run_one(spec, run)
        rows.append(row)
        wall += seconds
    return ShardResult(shard, rows, wall)


ENGINES = ("single", "batch")
_BATCH_FREE = ("disturbance.position_noise_mm", "disturbance.attitude_noise_steps", "disturbance.gust_mm_s2")
"""Keys a batch may draw per run besides the model parameters (sensor noise only decorates reports)."""
_INPUT_RANGES = tuple(f"model.{n}_{b}" for n in ("spc", "spx", "spy", "sph", "sth") for b in ("min", "max"))


def check_batchable(spec: CampaignSpec) -> None:
    """UserError unless the batch engine flies this spec exactly as ``sitl-tools fly`` would."""
    from sitl.runtime.participant import UserError

    base = spec.base
    if spec.mission.waypoints is not None and any(w.hold_s > 0 for w in spec.mission.waypoints):
        raise UserError("--engine batch does not fly holds at waypoints (the mission file's param1); "
                        "use --engine single")
    if base.sim.model != "marvin" or base.control.kappa != "exact":
        raise UserError("--engine batch flies the marvin model with kappa = 'exact'; this spec's base "
                        f"configuration has model {base.sim.model!r}, kappa {base.control.kappa!r}")
    for d in spec.parameters:
        for key in d.keys:
            if not ((key.startswith("model.") and key not in _INPUT_RANGES) or key in _BATCH_FREE):
                raise UserError(f"--engine batch draws only model parameters and [disturbance] keys per run, "
                                f"not {key}; use --engine single")


def run_shard_batch(spec: CampaignSpec, shard: int, runs: list[int]) -> ShardResult:
    """Fly ``runs`` together as one :class:`~sitl.core.batch.BatchFlight`; the same rows as :func:`run_one`
    (to rounding: the batch agrees with the single-vehicle path to 1e-6 m and below)."""
    from sitl.core.batch import BatchFlight
    from sitl.runtime.simulation import random_streams
    from tools.fly import flight_plan

    t0 = time.perf_counter()
    rows: dict[int, dict] = {}
    draws = []
    for run in runs:
        try:
            draws.append(spec.draw(run))
        except ConfigError:
            rows[run] = run_one(spec, run)[0]  # the refused configuration's row, as the single path writes it
    if draws:
        m = spec.mission
        c0 = draws[0].config
        plan = flight_plan(c0, pattern=m.pattern, speed_m_s=m.speed_m_s, size_m=m.size_m, altitude_m=m.altitude_m,
                           timeout_s=m.timeout_s, waypoints=m.waypoint_list)
        batch = BatchFlight([d.config.model for d in draws], len(draws), control=c0.control, guidance=c0.guidance,
                            period_s=c0.period_s,
                            waypoints=plan.waypoints, speeds_mm_s=m.speed_m_s * 1e3, timeouts_s=plan.timeout_s,
                            takeoff_height_mm=c0.guidance.takeoff_height_mm,
                            buffer_capacity=c0.dsp.buffer_capacity, default_speed_mm_s=c0.dsp.default_speed_mm_s,
                            path_mm=plan.path_mm, gusts_mm_s2=[d.config.disturbance.gust_mm_s2 for d in draws],
                            gust_rngs=[random_streams(d.config.sim.seed)[0] for d in draws])
        batch.run()
        r = batch.results()
        for k, d in enumerate(draws):
            metrics = {"pattern": m.pattern, "speed_m_s": m.speed_m_s, "model": c0.sim.model, "kappa": c0.control.kappa,
                       "completed": bool(r.completed[k]), "max_tracking_error_m": float(r.max_tracking_error_m[k]),
                       "mean_tracking_error_m": float(r.mean_tracking_error_m[k]),
                       "duration_s": float(r.duration_s[k]), "flight_time_s": float(r.flight_time_s[k]),
                       "saturated_fraction": float(r.saturated_fraction[k]), "waypoints": len(plan.waypoints),
                       "steps": int(r.steps[k])}
            rows[d.run] = {"run": d.run, **d.values, **{c: metrics[c] for c in METRIC_COLUMNS}, "crashed": False,
                           "failed": not bool(r.completed[k]), "min_separation_m": math.nan, "error": ""}
    return ShardResult(shard, [rows[run] for run in runs], time.perf_counter() - t0)
