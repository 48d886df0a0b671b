"""A campaign's specification (TOML): the mission, the number of runs, the distributions.

::

    [campaign]
    runs = 10000            # how many runs
    seed = 2026             # root seed: run k draws from SeedSequence(seed, spawn_key=(k,))
    shard_size = 100        # runs per task handed to a worker (results do not depend on it)

    [mission]
    pattern = "figure8"     # figure8, square or line (sitl-tools fly --pattern)
    speed_m_s = 1.0
    size_m = 8.0
    # altitude_m = 3.0, timeout_s = 300.0, heading = "path" (or "fixed", as sitl-tools fly --heading)
    # or: file = "survey.waypoints"  -- a QGC WPL 110 file (tools/waypoint_file.py), relative to
    # the spec, about the default home; speed_m_s then flies the items without a DO_CHANGE_SPEED

    [config]
    file = "base.toml"      # optional base configuration, relative to the spec
    [config.set]            # optional fixed overrides: "section.key" = value
    "wind.turbulence" = "moderate"

    # scenario = "gusty.toml" -- optional: a scenario file (sitl --scenario) every run plays

    [[failures]]            # optional, one table per drawn event (after the parameters, in this order)
    do = "fail engine"      # a scenario action: fail UNIT ..., clear ..., wind ..., gust ...
    at_s = [10.0, 40.0]     # when: uniform between the two (simulated s), or one number
    probability = 0.5       # the share of runs that get it (default 1); column failure.K.at_s, NaN if not

    [[parameters]]          # one table per distribution, drawn in this order
    keys = ["plant.k1", "plant.E3"]   # or key = "..."; any numeric key of the configuration (plant.*:
                            # the flown helicopter's parameter error, the design stays [model]'s;
                            # model.* would redesign every run on its drawn helicopter)
    apply = "value"         # "value" (default) replaces the base value, "scale" multiplies it
    dist = "uniform"        # uniform (low, high), normal (mean, std), choice (values), constant (value)
    low = 0.9
    high = 1.1
    shared = false          # true: one draw for every key; false (default): one draw per key

    [plots]
    failure_map = ["plant.E3", "wind.speed_m_s"]   # two columns of the results

Every run is the single-vehicle ``sitl-tools fly`` with a configuration:
the base one with the fixed overrides and the run's draws applied, and
``sim.seed`` drawn per run (column ``seed``). So run ``k`` is fully
described by ``(spec, k)`` -- whatever backend, worker or shard flies it.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sitl.runtime.config import Config, ConfigError, load_config
from sitl.runtime.participant import UserError, read_user_text
from sitl.runtime.scenario import Action, ActionError, load_scenario, parse_action
from tools.fly import HEADINGS
from tools.patterns import PATTERNS

__all__ = ["CampaignSpec", "Mission", "Distribution", "FailureDraw", "Draw", "load_spec", "SEED_COLUMN", "DISTRIBUTIONS"]

SEED_COLUMN = "seed"
DISTRIBUTIONS = ("uniform", "normal", "choice", "constant")
_APPLY = ("value", "scale")


@dataclass(frozen=True)
class Mission:
    """What every run flies: a ``sitl-tools fly`` pattern, or the waypoints of a mission file
    (then ``pattern`` is ``file:NAME``, the name the results give it)."""

    pattern: str = "figure8"
    speed_m_s: float = 1.0
    size_m: float = 8.0
    altitude_m: float | None = None
    timeout_s: float | None = None
    heading: str = "path"
    waypoints: tuple | None = None
    """The mission file's waypoints (:class:`sitl.core.vehicle.Waypoint`, model frame), or None."""
    scenario: tuple = ()
    """The scenario file's ``(time_s, Action)`` events every run plays (sitl.runtime.scenario)."""

    @property
    def waypoint_list(self) -> list | None:
        return None if self.waypoints is None else list(self.waypoints)


@dataclass(frozen=True)
class Distribution:
    """One ``[[parameters]]`` table: ``keys`` ("section.key"), how they are drawn and applied."""

    keys: tuple[str, ...]
    dist: str
    args: tuple[float, ...]
    apply: str = "value"
    shared: bool = False

    def draw(self, rng: np.random.Generator) -> float:
        if self.dist == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.dist == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        if self.dist == "choice":
            return float(self.args[int(rng.integers(len(self.args)))])
        return float(self.args[0])

    def columns(self) -> list[str]:
        """The result columns this distribution fills: the value flown, and the factor if scaled."""
        out = []
        for key in self.keys:
            out.append(key)
            if self.apply == "scale":
                out.append(f"{key}.scale")
        return out


@dataclass(frozen=True)
class FailureDraw:
    """One ``[[failures]]`` table: the action, when (uniform in ``low..high`` s) and how often."""

    action: Action
    low: float
    high: float
    probability: float = 1.0

    def draw(self, rng: np.random.Generator) -> float:
        """The time it happens in one run (s), NaN when it does not; always two draws, so the
        draws after it do not depend on whether it happened."""
        happens = rng.random() < self.probability
        at = float(rng.uniform(self.low, self.high)) if self.high > self.low else self.low
        return at if happens else math.nan


@dataclass(frozen=True)
class Draw:
    """What run ``run`` flies: its configuration, the values drawn for it (column -> value) and the
    scenario events it plays (the mission's, then its drawn failures; ``(time_s, Action)``)."""

    run: int
    config: Config
    values: dict[str, float]
    events: tuple = ()


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed spec (picklable: it travels to the workers)."""

    runs: int
    seed: int
    shard_size: int
    mission: Mission
    base: Config
    parameters: tuple[Distribution, ...]
    failures: tuple[FailureDraw, ...]
    failure_map: tuple[str, str] | None
    text_hash: str
    """SHA-256 of the spec and base configuration texts: an output folder belongs to one campaign."""

    def parameter_columns(self) -> list[str]:
        """The drawn columns after the seed: each parameter's, then each failure's time."""
        return [c for d in self.parameters for c in d.columns()] + [
            _failure_column(k) for k in range(len(self.failures))]

    def draw_values(self, run: int) -> dict[str, float]:
        """What run ``run`` (0-based) draws, from its own generator: ``seed`` and each column's value."""
        if not 0 <= run < self.runs:
            raise UserError(f"run {run}: this campaign has runs 0..{self.runs - 1}")
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(run,)))
        values: dict[str, float] = {SEED_COLUMN: int(rng.integers(0, 2**63 - 1))}
        for d in self.parameters:
            shared = d.draw(rng) if d.shared else None
            for key in d.keys:
                x = shared if shared is not None else d.draw(rng)
                section, name = key.split(".", 1)
                base = getattr(getattr(self.base, section), name)
                value = x * base if d.apply == "scale" else x
                values[key] = int(round(value)) if isinstance(base, int) else value
                if d.apply == "scale":
                    values[f"{key}.scale"] = x
        for k, f in enumerate(self.failures):
            values[_failure_column(k)] = f.draw(rng)
        return values

    def draw(self, run: int) -> Draw:
        """The configuration of run ``run`` (ConfigError if the draw is not a valid one)."""
        values = self.draw_values(run)
        config = self.base.override("sim", seed=values[SEED_COLUMN])
        changes: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            if key != SEED_COLUMN and not key.endswith(".scale") and not key.startswith(_FAILURE_PREFIX):
                section, name = key.split(".", 1)
                changes.setdefault(section, {})[name] = value
        for section, kv in changes.items():
            config = config.override_as(f"run {run}'s draw", section, **kv)
        drawn = tuple((values[_failure_column(k)], f.action) for k, f in enumerate(self.failures)
                      if not math.isnan(values[_failure_column(k)]))
        return Draw(run, config, {k: (v if k == SEED_COLUMN else float(v)) for k, v in values.items()},
                    self.mission.scenario + drawn)


_FAILURE_PREFIX = "failure."


def _failure_column(k: int) -> str:
    return f"{_FAILURE_PREFIX}{k}.at_s"


def _failure(table: dict, index: int, where: str) -> FailureDraw:
    where = f"{where} [[failures]] #{index + 1}"
    _table(table, where)
    _check_keys(table, {"do", "at_s", "probability"}, where)
    do = _need(table, "do", str, where)
    try:
        action = parse_action(do)
    except ActionError as exc:
        raise UserError(f"{where}: do = {do!r}: {exc}") from None
    at = table.get("at_s")
    if isinstance(at, (int, float)) and not isinstance(at, bool):
        low = high = float(at)
    elif (isinstance(at, list) and len(at) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          for x in at)):
        low, high = float(at[0]), float(at[1])
    else:
        raise UserError(f"{where}: at_s must be a time in s or [low, high], got {at!r}")
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
        raise UserError(f"{where}: at_s must be finite, >= 0 and low <= high, got {at!r}")
    probability = table.get("probability", 1.0)
    if isinstance(probability, bool) or not isinstance(probability, (int, float)) or not 0 <= probability <= 1:
        raise UserError(f"{where}: probability must be a number in 0..1, got {probability!r}")
    return FailureDraw(action, low, high, float(probability))


def _need(table: dict, key: str, kind, where: str):
    if key not in table:
        raise UserError(f"{where}: missing {key!r}")
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise UserError(f"{where}: {key} = {value!r} must be {kind.__name__}")
    return value


def _table(value, where: str) -> dict:
    """``value`` if it is a TOML table, else the UserError saying so."""
    if not isinstance(value, dict):
        raise UserError(f"{where} must be a table, got {value!r}")
    return value


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")


def _numeric_key(config: Config, key: str, where: str) -> None:
    section, _, name = key.partition(".")
    part = getattr(config, section, None) if section in {f.name for f in fields(Config)} else None
    if part is None or not name or name not in {f.name for f in fields(part)}:
        raise UserError(f"{where}: {key!r} is not a configuration key (section.key, see sitl --print-config)")
    value = getattr(part, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"{where}: {key} is not a number (it is {value!r}); only numeric keys can be drawn")


def _distribution(table: dict, index: int, base: Config) -> Distribution:
    where = f"[[parameters]] #{index + 1}"
    _table(table, where)
    _check_keys(table, {"key", "keys", "dist", "apply", "shared", "low", "high", "mean", "std", "values", "value"},
                where)
    if ("key" in table) == ("keys" in table):
        raise UserError(f"{where}: give key = \"section.key\" or keys = [...], not both or neither")
    keys = (table["key"],) if "key" in table else table["keys"]
    if isinstance(keys, str) or not keys or not all(isinstance(k, str) for k in keys):
        raise UserError(f"{where}: keys must be a non-empty list of \"section.key\" strings")
    for key in keys:
        _numeric_key(base, key, where)
        if key == f"sim.{SEED_COLUMN}":
            raise UserError(f"{where}: sim.seed is drawn for each run from the campaign's seed (column "
                            f"{SEED_COLUMN}); it cannot be a parameter")
    dist = table.get("dist", "uniform")
    if dist not in DISTRIBUTIONS:
        raise UserError(f"{where}: dist = {dist!r}; choose one of {', '.join(DISTRIBUTIONS)}")
    apply = table.get("apply", "value")
    if apply not in _APPLY:
        raise UserError(f"{where}: apply = {apply!r}; choose value or scale")
    if dist == "uniform":
        low, high = _need(table, "low", float, where), _need(table, "high", float, where)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise UserError(f"{where}: need finite low <= high, got {low}, {high}")
        args = (low, high)
    elif dist == "normal":
        mean, std = _need(table, "mean", float, where), _need(table, "std", float, where)
        if not (math.isfinite(mean) and math.isfinite(std) and std >= 0):
            raise UserError(f"{where}: need a finite mean and std >= 0, got {mean}, {std}")
        args = (mean, std)
    elif dist == "choice":
        values = table.get("values")
        if not isinstance(values, list) or not values or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise UserError(f"{where}: choice needs values = [a non-empty list of finite numbers]")
        args = tuple(float(v) for v in values)
    else:
        args = (_need(table, "value", float, where),)
    shared = table.get("shared", False)
    if not isinstance(shared, bool):
        raise UserError(f"{where}: shared must be true or false")
    return Distribution(tuple(keys), dist, args, apply, shared)


def load_spec(path: str | Path) -> CampaignSpec:
    """Parse and check the spec at ``path`` (UserError naming the problem)."""
    path = Path(path)
    text = read_user_text(path, "campaign spec", "a TOML campaign spec")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None
    _check_keys(data, {"campaign", "mission", "config", "parameters", "failures", "plots"}, str(path))
    camp = _table(data.get("campaign", {}), f"{path}: campaign")
    _check_keys(camp, {"runs", "seed", "shard_size"}, f"{path}: [campaign]")
    runs = _need(camp, "runs", int, f"{path}: [campaign]")
    if not 1 <= runs <= 10_000_000:
        raise UserError(f"{path}: [campaign] runs = {runs}: must be 1..10000000")
    seed = camp.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise UserError(f"{path}: [campaign] seed = {seed!r}: must be an integer >= 0")
    shard_size = camp.get("shard_size", 100)
    if not isinstance(shard_size, int) or isinstance(shard_size, bool) or shard_size < 1:
        raise UserError(f"{path}: [campaign] shard_size = {shard_size!r}: must be an integer >= 1")

    m = dict(_table(data.get("mission", {}), f"{path}: mission"))
    _check_keys(m, {"pattern", "speed_m_s", "size_m", "altitude_m", "timeout_s", "heading", "file", "scenario"},
                f"{path}: [mission]")
    scenario_file = m.pop("scenario", None)
    scenario, scenario_text = (), ""
    if scenario_file is not None:
        if not isinstance(scenario_file, str):
            raise UserError(f"{path}: [mission] scenario = {scenario_file!r} must name a scenario file")
        scenario_path = (path.parent / scenario_file).resolve()
        scenario = tuple(load_scenario(scenario_path).events)
        scenario_text = scenario_path.read_text(encoding="utf-8")
    mission_file = m.pop("file", None)
    waypoints = None
    mission_text = ""
    if mission_file is not None:
        clash = sorted({"pattern", "size_m", "altitude_m"} & set(m))
        if clash or not isinstance(mission_file, str):
            raise UserError(f"{path}: [mission] file = {mission_file!r} names the mission; it cannot be combined "
                            f"with {', '.join(clash) or 'a non-string'}")
        from model.units import Home
        from sitl.runtime.config import DEFAULT_HOME
        from tools.waypoint_file import load_waypoint_file

        mission_path = (path.parent / mission_file).resolve()
        waypoints = tuple(load_waypoint_file(mission_path, Home(*DEFAULT_HOME)))
        mission_text = mission_path.read_text(encoding="utf-8")
        m["pattern"] = f"file:{Path(mission_file).name}"
    m["scenario"] = scenario
    mission = Mission(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                         for k, v in m.items()}, waypoints=waypoints)
    if mission.heading not in HEADINGS:
        raise UserError(f"{path}: [mission] heading = {mission.heading!r}; choose one of {', '.join(HEADINGS)}")
    if waypoints is None and mission.pattern not in PATTERNS:
        raise UserError(f"{path}: [mission] pattern = {mission.pattern!r}; choose one of {', '.join(sorted(PATTERNS))}")
    for name in ("speed_m_s", "size_m", "altitude_m", "timeout_s"):
        v = getattr(mission, name)
        if v is not None and not (isinstance(v, float) and math.isfinite(v) and v > 0):
            raise UserError(f"{path}: [mission] {name} = {v!r}: must be a number > 0")

    c = _table(data.get("config", {}), f"{path}: config")
    _check_keys(c, {"file", "set"}, f"{path}: [config]")
    if not isinstance(c.get("file", ""), str):
        raise UserError(f"{path}: [config] file = {c['file']!r} must name a configuration file")
    base_text = ""
    try:
        if "file" in c:
            base_path = (path.parent / c["file"]).resolve()
            base = load_config(base_path)
            base_text = base_path.read_text(encoding="utf-8")
        else:
            base = Config()
        fixed: dict[str, dict] = {}
        for key, value in _table(c.get("set", {}), f"{path}: [config] set").items():
            section, _, name = key.partition(".")
            if section not in {f.name for f in fields(Config)} or name not in {
                    f.name for f in fields(getattr(base, section))}:
                raise UserError(f"{path}: [config.set] {key!r} is not a configuration key (section.key)")
            fixed.setdefault(section, {})[name] = value
        for section, kv in fixed.items():
            base = base.override_from_toml(section, kv, "[config.set]")
    except ConfigError as exc:
        raise UserError(f"{path}: {exc}") from None
    tables = data.get("parameters", [])
    if not isinstance(tables, list):
        raise UserError(f"{path}: 'parameters' must be an array of tables ([[parameters]])")
    parameters = tuple(_distribution(t, i, base) for i, t in enumerate(tables))
    drawn: dict[str, int] = {}
    for i, d in enumerate(parameters):
        for key in d.keys:
            if key in drawn:
                where = f"[[parameters]] #{drawn[key] + 1}" + (f" and #{i + 1}" if drawn[key] != i else "")
                raise UserError(f"{path}: {key} is drawn twice ({where}); draw each key once")
            drawn[key] = i
    tables = data.get("failures", [])
    if not isinstance(tables, list):
        raise UserError(f"{path}: 'failures' must be an array of tables ([[failures]])")
    failures = tuple(_failure(t, i, str(path)) for i, t in enumerate(tables))
    spec_columns = ({SEED_COLUMN} | {col for d in parameters for col in d.columns()}
                    | {_failure_column(k) for k in range(len(failures))})

    p = data.get("plots", {})
    _check_keys(p, {"failure_map"}, f"{path}: [plots]")
    failure_map = p.get("failure_map")
    if failure_map is not None:
        if not (isinstance(failure_map, list) and len(failure_map) == 2 and all(
                isinstance(x, str) for x in failure_map)):
            raise UserError(f"{path}: [plots] failure_map must name two result columns")
        missing = [x for x in failure_map if x not in spec_columns]
        if missing:
            raise UserError(f"{path}: [plots] failure_map: {', '.join(missing)} is not drawn by the spec; "
                            f"drawn columns: {', '.join(sorted(spec_columns))}")
        failure_map = tuple(failure_map)
    digest = hashlib.sha256("\0".join((text, base_text, mission_text, scenario_text)).encode("utf-8")).hexdigest()
    spec = CampaignSpec(runs, seed, shard_size, mission, base, parameters, failures, failure_map, digest)
    _check_draws(spec, path)
    return spec


DRAWS_CHECKED = 20
"""Runs drawn when a spec is loaded: if none of them is a valid configuration, the spec is refused."""


def _check_draws(spec: CampaignSpec, path: Path) -> None:
    """A spec whose draws are never a valid configuration is a mistake said now; one whose draws
    sometimes are not is a campaign whose refused runs are rows (``error``)."""
    first = None
    for run in range(min(spec.runs, DRAWS_CHECKED)):
        try:
            spec.draw(run)
            return
        except ConfigError as exc:
            first = first or exc
    raise UserError(f"{path}: none of the first {min(spec.runs, DRAWS_CHECKED)} runs draws a valid "
                    f"configuration: {first}")
