"""Scenarios: wind changes, failures, clears and ground commands at simulated times.

One small language for the operator's console and for scenario files
(``sitl --scenario FILE.toml``); each line is one :class:`Action`::

    fail gps off|stuck|noisy          fail attitude       fail rpm
    fail servo N stuck|slow           fail tail           fail engine
    fail link [SECONDS]               (the ground link drops everything, both ways)
    clear all | clear UNIT [N]        (UNIT as for fail; N the servo)
    wind SPEED_M_S FROM_DEG [none|light|moderate|severe | custom SIGMA_M_S LENGTH_M]
    gust AMPLITUDE_M_S DURATION_S FROM_DEG [UP_M_S]
    e CODE [DETAIL]                   (send DSP error CODE, the source's error generator)
    take_off [HEIGHT_M]   land   hover   resume   clear_waypoints
    speed MM_S            waypoint EAST_M NORTH_M UP_M [HEADING_RAD]

Servos are 1 collective, 2 cyclic x, 3 cyclic y, 4 tail rotor, 5 throttle.
``stuck`` on the GPS is a frozen fix (``frozen`` is accepted too).

A scenario file is TOML with one ``[[event]]`` table per action::

    [[event]]
    time_s = 12.5                     # simulated seconds from start
    do = "fail servo 2 stuck"

Events run in time order (a tie keeps the file's order) at the first step
whose time has reached theirs, before the transports apply what arrived --
so a scenario with the same configuration and seed replays bit for bit, in
lockstep and at any speed-up. A refused ground command is logged and kept in
:attr:`Scenario.refusals`, never raised.
"""

from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from model.wind import TURBULENCE_W20_KT, Gust, WindParams
from sitl.core.errors import DspError
from sitl.core.faults import Failure, FailureType, FailureUnit, UnsupportedFailure
from sitl.core.vehicle import Vehicle
from sitl.runtime.participant import Participant, Role, UserError, read_user_text

__all__ = ["Action", "ActionError", "parse_action", "Scenario", "load_scenario", "GRAMMAR"]

log = logging.getLogger("sitl.scenario")

GRAMMAR = ("fail UNIT [TYPE|N TYPE|SECONDS], clear all|UNIT [N], wind SPEED FROM [TURBULENCE], "
           "gust AMPLITUDE DURATION FROM [UP], e CODE [DETAIL], take_off [HEIGHT_M], land, hover, resume, "
           "clear_waypoints, speed MM_S, waypoint EAST NORTH UP [HEADING]; UNIT: gps, attitude, rpm, servo, "
           "tail, engine, link")

_UNITS = {
    "gps": FailureUnit.GPS, "attitude": FailureUnit.ATTITUDE_SENSOR, "ahrs": FailureUnit.ATTITUDE_SENSOR,
    "rpm": FailureUnit.ROTOR_SPEED_SENSOR, "rotor_speed": FailureUnit.ROTOR_SPEED_SENSOR,
    "servo": FailureUnit.SERVO, "tail": FailureUnit.TAIL_ROTOR, "tail_rotor": FailureUnit.TAIL_ROTOR,
    "engine": FailureUnit.ENGINE, "link": FailureUnit.GROUND_LINK, "ground_link": FailureUnit.GROUND_LINK,
}
_TYPES = {"off": FailureType.OFF, "lost": FailureType.OFF, "stuck": FailureType.STUCK,
          "frozen": FailureType.STUCK, "noisy": FailureType.NOISY, "slow": FailureType.SLOW}


class ActionError(ValueError):
    """A line that is not an action; the message says what is wrong and what is expected."""


@dataclass(frozen=True)
class Action:
    """One parsed line: ``verb`` and its typed ``argument`` (a Failure, WindParams, ...)."""

    verb: str
    argument: object = None
    text: str = ""

    def apply(self, vehicle: Vehicle) -> None:
        """Do it to ``vehicle`` now (in the simulation thread); a refusal raises DspError."""
        a, verb = self.argument, self.verb
        if verb == "fail":
            vehicle.inject_failure(a)
        elif verb == "clear":
            if a is None:
                vehicle.clear_failures()
            else:
                vehicle.clear_failure(*a)
        elif verb == "wind":
            vehicle.change_wind(a)
        elif verb == "gust":
            amplitude, duration, from_deg, up = a
            vehicle.add_gust(Gust(vehicle.time_s, amplitude, duration, from_deg, up))
        elif verb == "e":
            vehicle.inject_error(*a)
        elif verb == "take_off":
            vehicle.take_off(a)
        elif verb == "land":
            vehicle.land()
        elif verb == "hover":
            vehicle.set_hover(True)
        elif verb == "resume":
            vehicle.set_hover(False)
        elif verb == "clear_waypoints":
            vehicle.clear_waypoints()
        elif verb == "speed":
            vehicle.set_waypoint_speed(a)
        elif verb == "waypoint":
            vehicle.push_waypoint(vehicle.enu_waypoint(*a))
        else:  # pragma: no cover - parse_action makes only the verbs above
            raise AssertionError(verb)


def _numbers(words: list[str], lo: int, hi: int, usage: str) -> list[float]:
    if not lo <= len(words) <= hi:
        raise ActionError(f"expected {usage}")
    try:
        values = [float(w) for w in words]
    except ValueError:
        raise ActionError(f"expected numbers: {usage}") from None
    if not all(math.isfinite(v) for v in values):
        raise ActionError(f"numbers must be finite: {usage}")
    return values


def _unit(word: str) -> FailureUnit:
    try:
        return _UNITS[word]
    except KeyError:
        raise ActionError(f"unknown unit {word!r}; units: {', '.join(sorted(_UNITS))}") from None


def _servo(words: list[str]) -> int:
    if not words or not words[0].isdigit():
        raise ActionError("a servo needs its number 1..5 (1 collective, 2 cyclic x, 3 cyclic y, 4 tail rotor, "
                          "5 throttle)")
    return int(words[0])


def _fail(words: list[str]) -> Failure:
    if not words:
        raise ActionError("fail what? " + GRAMMAR)
    unit, rest = _unit(words[0]), words[1:]
    instance, duration, kind = 0, None, FailureType.OFF
    if unit is FailureUnit.SERVO:
        instance, rest = _servo(rest), rest[1:]
        kind = FailureType.STUCK
    if unit is FailureUnit.GROUND_LINK and rest:
        (duration,) = _numbers(rest, 1, 1, "fail link [SECONDS]")
        rest = []
    if rest:
        if len(rest) > 1 or rest[0] not in _TYPES:
            raise ActionError(f"unknown failure type {' '.join(rest)!r}; types: {', '.join(_TYPES)}")
        kind = _TYPES[rest[0]]
    try:
        return Failure(unit, kind, instance, duration)
    except UnsupportedFailure as exc:
        raise ActionError(str(exc)) from None


def _wind(words: list[str]) -> WindParams:
    usage = "wind SPEED_M_S FROM_DEG [none|light|moderate|severe | custom SIGMA_M_S LENGTH_M]"
    if len(words) < 2:
        raise ActionError(f"expected {usage}")
    speed, from_deg = _numbers(words[:2], 2, 2, usage)
    level, rest = (words[2], words[3:]) if len(words) > 2 else ("none", [])
    if level not in ("none", "custom", *TURBULENCE_W20_KT):
        raise ActionError(f"unknown turbulence {level!r}: {usage}")
    sigma = length = 0.0
    if level == "custom":
        sigma, length = _numbers(rest, 2, 2, usage)
    elif rest:
        raise ActionError(f"expected {usage}")
    try:
        return WindParams(speed, from_deg % 360.0, level, sigma, length)
    except ValueError as exc:
        raise ActionError(str(exc)) from None


def parse_action(line: str) -> Action:
    """The :class:`Action` a line says; :class:`ActionError` if it says none."""
    words = line.split()
    if not words:
        raise ActionError("empty action")
    verb, rest = words[0].lower(), [w.lower() for w in words[1:]]
    text = " ".join(words)
    if verb == "fail":
        return Action("fail", _fail(rest), text)
    if verb == "clear":
        if rest == ["all"]:
            return Action("clear", None, text)
        if not rest:
            raise ActionError("clear what? 'clear all' or 'clear UNIT [N]'")
        unit = _unit(rest[0])
        instance = _servo(rest[1:]) if unit is FailureUnit.SERVO else 0
        if len(rest) > (2 if unit is FailureUnit.SERVO else 1):
            raise ActionError("expected 'clear UNIT' (or 'clear servo N')")
        return Action("clear", (unit, instance), text)
    if verb == "wind":
        return Action("wind", _wind(rest), text)
    if verb == "gust":
        values = _numbers(rest, 3, 4, "gust AMPLITUDE_M_S DURATION_S FROM_DEG [UP_M_S]")
        amplitude, duration, from_deg, up = (*values, 0.0)[:4]
        try:
            Gust(0.0, amplitude, duration, from_deg, up)
        except ValueError as exc:
            raise ActionError(str(exc)) from None
        return Action("gust", (amplitude, duration, from_deg % 360.0, up), text)
    if verb == "e":
        if not 1 <= len(rest) <= 2:
            raise ActionError("expected 'e CODE [DETAIL]'")
        try:
            numbers = [int(w, 0) for w in rest]
        except ValueError:
            raise ActionError("expected 'e CODE [DETAIL]' with integers") from None
        if not all(0 <= n <= 0xFFFF for n in numbers):
            raise ActionError("error code and detail must be 0..65535")
        return Action("e", (numbers[0], numbers[1] if len(numbers) > 1 else 0), text)
    if verb in ("land", "hover", "resume", "clear_waypoints"):
        if rest:
            raise ActionError(f"{verb} takes no arguments")
        return Action(verb, None, text)
    if verb == "take_off":
        height = _numbers(rest, 0, 1, "take_off [HEIGHT_M]")
        return Action(verb, height[0] * 1000.0 if height else None, text)
    if verb == "speed":
        (speed,) = _numbers(rest, 1, 1, "speed MM_S")
        if speed != int(speed):
            raise ActionError("speed is an integer number of mm/s")
        return Action(verb, int(speed), text)
    if verb == "waypoint":
        values = _numbers(rest, 3, 4, "waypoint EAST_M NORTH_M UP_M [HEADING_RAD]")
        return Action(verb, (*values, 0.0)[:4], text)
    raise ActionError(f"unknown action {verb!r}; actions: {GRAMMAR}")


class Scenario(Participant):
    """Runs each ``(time_s, action)`` once simulated time reaches ``time_s``."""

    name = "scenario"
    role = Role.ENVIRONMENT
    events_wanted = ()  # it reacts to none: it acts at its times

    def __init__(self, events: list[tuple[float, Action]], source: str = "scenario") -> None:
        self.events = sorted(events, key=lambda item: item[0])  # stable: ties keep their order
        self.source = source
        self._next = 0
        self.refusals: list[tuple[float, Action, DspError]] = []

    @property
    def done(self) -> bool:
        return self._next >= len(self.events)

    def before_step(self, sim) -> None:
        vehicle = sim.vehicle
        now_ms = vehicle.dsp_time_ms
        while self._next < len(self.events) and self.events[self._next][0] * 1000 <= now_ms + 1e-6:
            time_s, action = self.events[self._next]
            self._next += 1
            log.info("%s at %.2f s: %s", self.source, vehicle.time_s, action.text)
            try:
                action.apply(vehicle)
            except DspError as exc:
                log.warning("%s at %.2f s: %s refused: %s", self.source, time_s, action.text, exc)
                self.refusals.append((time_s, action, exc))
            if sim.recorder is not None:
                sim.recorder.log_event(f"{self.source}: {action.text}", "INFO", "scenario")

    def attention_step(self, sim) -> float:
        """The first steps count at which :meth:`before_step` runs the next event (inf: none left)."""
        if self.done:
            return math.inf
        vehicle = sim.vehicle
        period = vehicle.period_ms
        due_ms = self.events[self._next][0] * 1000 - 1e-6  # before_step's test, solved for the steps
        steps = max(vehicle.steps + 1, math.ceil(due_ms / period))
        while steps * period < due_ms:  # (the division may round either way)
            steps += 1
        while steps - 1 > vehicle.steps and (steps - 1) * period >= due_ms:
            steps -= 1
        return steps


def load_scenario(path: str | Path) -> Scenario:
    """The scenario in a TOML file; :class:`UserError` naming the file, the event and the problem."""
    path = Path(path)
    text = read_user_text(path, "scenario", "a TOML scenario")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(data) - {"event"}
    if unknown:
        raise UserError(f"{path}: unknown table(s) {sorted(unknown)}; a scenario has only [[event]] tables")
    events = data.get("event", [])
    if not isinstance(events, list):
        raise UserError(f"{path}: 'event' must be an array of tables ([[event]])")
    parsed = []
    for i, event in enumerate(events, 1):
        where = f"{path}: event {i}"
        if not isinstance(event, dict) or set(event) != {"time_s", "do"}:
            raise UserError(f"{where}: needs exactly time_s = SECONDS and do = \"ACTION\", got {event!r}")
        time_s, do = event["time_s"], event["do"]
        if isinstance(time_s, bool) or not isinstance(time_s, (int, float)) or not (
                math.isfinite(time_s) and time_s >= 0):
            raise UserError(f"{where}: time_s must be a number of seconds >= 0, got {time_s!r}")
        if not isinstance(do, str):
            raise UserError(f"{where}: do must be a string, got {do!r}")
        try:
            parsed.append((float(time_s), parse_action(do)))
        except ActionError as exc:
            raise UserError(f"{where}: {do!r}: {exc}") from None
    return Scenario(parsed, source=path.name)
