"""The flight-mode machine, written as data: (mode, vehicle phase, request) -> transition.

In the style of h11's ``_state.py``: every transition the MAVLink front-end
can make is one entry of :data:`TRANSITIONS`, so a reader sees them all at
once, and a combination with no entry is a :class:`ModeError` (a bug of the
caller, never a silent fall-through). A refusal is an entry too: the reason
the ground station is told, with the MAV_RESULT.

Requests come from ground stations (a mode, a pause or a continue) and from
the vehicle (armed, take-off complete, home reached on a return). The
machine only decides; :class:`~protocol.mavlink.flight.Flight` carries the
:class:`Action` out on the vehicle and then :meth:`ModeMachine.commit`\\ s.

What was implicit state before is explicit here: a landing or a return asked
for during a take-off is the state (LAND or RTL, TAKING_OFF) and happens on
AIRBORNE; a pause remembers the mode to resume in :attr:`ModeMachine.resume`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from itertools import product

from sitl.core.vehicle import FlightPhase

from .commands import DENIED, Refused
from .flavour import Mode

__all__ = ["Request", "Action", "Transition", "TRANSITIONS", "ModeMachine", "ModeError", "MODE_REQUEST"]


class Request(enum.Enum):
    """What asks the machine to move."""

    HOLD = "hold"
    MISSION = "mission"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    GUIDED = "guided"
    PAUSE = "pause"
    """DO_PAUSE_CONTINUE 0: hold, remembering the mode to resume."""
    CONTINUE = "continue"
    """DO_PAUSE_CONTINUE 1: back to the remembered mode (nothing if none)."""
    ARMED = "armed"
    """The vehicle was armed by a ground station."""
    AIRBORNE = "airborne"
    """A take-off completed (the phase is FLYING)."""
    HOME_REACHED = "home_reached"
    """The home waypoint of a return was reached."""


MODE_REQUEST = {mode: Request(mode.value) for mode in Mode}
"""The request that asks for each mode."""


class Action(enum.Enum):
    """What the vehicle is told to do for a transition (see :class:`~protocol.mavlink.flight.Flight`)."""

    NOTHING = "nothing"
    HOLD = "hold"                    # pause a mission, hover unless on the ground
    START_MISSION = "start_mission"  # may still refuse: no mission, ArduPilot without a take-off item
    ENTER_TAKEOFF = "enter_takeoff"  # take off now if armed, else when armed
    TAKE_OFF = "take_off"
    LAND_MODE = "land_mode"          # leave the mission; the landing happens now or on AIRBORNE
    LAND_NOW = "land_now"
    RETURN_MODE = "return_mode"      # leave the mission; the return starts on AIRBORNE
    RETURN_NOW = "return_now"
    GUIDED = "guided"
    AFTER_TAKEOFF = "after_takeoff"  # the flavour's mode after a take-off
    RESUME = "resume"                # the mode a pause remembered


@dataclass(frozen=True)
class Transition:
    """One entry: the action, the mode after it (None: unchanged, or the action decides), or a refusal."""

    action: Action
    mode: Mode | None = None
    refusal: str | None = None
    result: int = DENIED


class ModeError(RuntimeError):
    """A (mode, phase, request) with no transition: the caller's bug, not the ground station's."""


def _refuse(reason: str) -> Transition:
    return Transition(Action.NOTHING, refusal=reason)


_LANDED, _TAKING_OFF, _FLYING, _LANDING = (FlightPhase.LANDED, FlightPhase.TAKING_OFF, FlightPhase.FLYING,
                                           FlightPhase.LANDING)
_NO_ABORT = _refuse("landing: it cannot be aborted")

_MODE_REQUESTS: dict[tuple[FlightPhase, Request], Transition] = {
    # ground stations' mode requests: the same whatever the current mode
    **{(p, Request.HOLD): Transition(Action.HOLD, Mode.HOLD) for p in FlightPhase},
    **{(p, Request.PAUSE): Transition(Action.HOLD, Mode.HOLD) for p in FlightPhase},
    **{(p, Request.MISSION): Transition(Action.START_MISSION, Mode.MISSION) for p in (_LANDED, _TAKING_OFF, _FLYING)},
    (_LANDING, Request.MISSION): _NO_ABORT,
    (_LANDED, Request.TAKEOFF): Transition(Action.ENTER_TAKEOFF, Mode.TAKEOFF),
    **{(p, Request.TAKEOFF): _refuse(f"take-off mode refused: {p.value}") for p in (_TAKING_OFF, _FLYING, _LANDING)},
    (_LANDED, Request.LAND): Transition(Action.LAND_MODE, Mode.LAND),
    (_TAKING_OFF, Request.LAND): Transition(Action.LAND_MODE, Mode.LAND),
    (_FLYING, Request.LAND): Transition(Action.LAND_NOW, Mode.LAND),
    (_LANDING, Request.LAND): Transition(Action.LAND_MODE, Mode.LAND),
    (_LANDED, Request.RTL): _refuse("return refused: not flying"),
    (_TAKING_OFF, Request.RTL): Transition(Action.RETURN_MODE, Mode.RTL),
    (_FLYING, Request.RTL): Transition(Action.RETURN_NOW, Mode.RTL),
    (_LANDING, Request.RTL): Transition(Action.RETURN_MODE, Mode.RTL),
    **{(p, Request.GUIDED): Transition(Action.GUIDED, Mode.GUIDED) for p in (_LANDED, _TAKING_OFF, _FLYING)},
    (_LANDING, Request.GUIDED): _NO_ABORT,
}

_NOTHING = Transition(Action.NOTHING)

TRANSITIONS: dict[tuple[Mode, FlightPhase, Request], Transition] = {
    **{(m, p, r): t for m in Mode for (p, r), t in _MODE_REQUESTS.items()},
    # continue: only a pause has something to resume
    **{(m, p, Request.CONTINUE): Transition(Action.RESUME) if m is Mode.HOLD else _NOTHING
       for m, p in product(Mode, FlightPhase)},
    # arming happens on the ground only; in take-off mode it starts the take-off
    **{(m, _LANDED, Request.ARMED): Transition(Action.TAKE_OFF) if m is Mode.TAKEOFF else _NOTHING for m in Mode},
    # a take-off completed: take-off mode gives way; a landing or return asked for during it happens now
    **{(m, _FLYING, Request.AIRBORNE): _NOTHING for m in (Mode.HOLD, Mode.MISSION, Mode.GUIDED)},
    (Mode.TAKEOFF, _FLYING, Request.AIRBORNE): Transition(Action.AFTER_TAKEOFF),
    (Mode.LAND, _FLYING, Request.AIRBORNE): Transition(Action.LAND_NOW),
    (Mode.RTL, _FLYING, Request.AIRBORNE): Transition(Action.RETURN_NOW),
    # the return's home waypoint reached: land (it is reached only while flying)
    **{(m, _FLYING, Request.HOME_REACHED): Transition(Action.LAND_NOW) if m is Mode.RTL else _NOTHING for m in Mode},
}
"""Every transition: (current mode, vehicle phase, request) -> :class:`Transition`."""


class ModeMachine:
    """The current mode and the mode a pause will resume; moves only through :data:`TRANSITIONS`."""

    def __init__(self, initial: Mode) -> None:
        self.mode = initial
        self.resume: Mode | None = None
        """In HOLD after a pause: the mode DO_PAUSE_CONTINUE 1 goes back to."""

    def plan(self, phase: FlightPhase, request: Request) -> Transition:
        """The transition for ``request`` now; raises Refused for a refusal, ModeError if impossible."""
        try:
            transition = TRANSITIONS[(self.mode, phase, request)]
        except KeyError:
            raise ModeError(f"no transition from mode {self.mode.value} in phase {phase.value} "
                            f"on {request.value}") from None
        if transition.refusal is not None:
            raise Refused(transition.result, transition.refusal)
        return transition

    def commit(self, request: Request, mode: Mode | None) -> Mode | None:
        """Enter ``mode`` (None: stay) after ``request``'s action succeeded; returns the previous mode if changed."""
        if request is Request.PAUSE and self.mode is not Mode.HOLD:
            self.resume = self.mode
        elif mode is not None and mode is not Mode.HOLD:
            self.resume = None
        if mode is None or mode is self.mode:
            return None
        previous, self.mode = self.mode, mode
        return previous
