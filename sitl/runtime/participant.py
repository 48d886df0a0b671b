"""The participant interface: what a transport, the recorder or a scenario is, and what it may touch.

This module is the only part of the runtime a protocol imports. It names

* :class:`Participant` -- takes part in every step of the simulation loop;
* :class:`Host` -- what the loop offers a participant: the vehicle (the
  core's public API), :meth:`Host.call_soon` to reach it from another
  thread, :meth:`Host.stop`, and the event log of the recording if one is
  running;
* :class:`EventLog` -- the recording's text-event sink (commands, acks,
  errors), so a transport can log to a recording without importing it;
* :class:`UserError` -- the one exception a participant raises for a
  mistake in what the user asked for (a path, a port, an address); command
  lines print it in one line and exit with status 2; :func:`read_user_text`
  reads a file the user named, its failures said in such a line;
* :class:`BackgroundThread` -- the thread a participant (or a client) runs
  its own loop in: like every thread started under
  :func:`threads_leave_signals_to_main`, it leaves SIGINT and SIGTERM to the
  main thread;
* :class:`acting_for` -- in a fleet, the robot the code running acts for
  (and every :class:`BackgroundThread` started there): :class:`RobotTag`
  names it in each log line, so a transport's lines say which vehicle's
  link they are about without the transport knowing it is in a fleet.

It imports nothing heavier than the standard library, so ground-side tools
(``sitl-tools bridge``) may use :class:`UserError` without loading numpy.
"""

from __future__ import annotations

import contextlib
import contextvars
import enum
import logging
import os
import signal
import threading
from typing import TYPE_CHECKING, Any, Callable, Protocol

from sitl.runtime.stop_signals import STOP_SIGNALS  # only the main thread takes them

if TYPE_CHECKING:  # the core's types, for annotations only
    from sitl.core.events import Event
    from sitl.core.vehicle import Vehicle

__all__ = ["Participant", "Role", "Host", "EventLog", "UserError", "read_user_text", "BackgroundThread",
           "threads_leave_signals_to_main", "acting_for", "RobotTag"]


class UserError(Exception):
    """A mistake in what the user asked for (a path, a port, an argument).

    Command-line programs report it in one line on standard error and exit
    with status 2 -- never a traceback.
    """


def read_user_text(path: str | os.PathLike, what: str, expected: str, error: type[Exception] = UserError) -> str:
    """The text (UTF-8) of the file ``path`` the user named, a ``what`` ("scenario", "campaign spec");
    else ``error`` in one line: it cannot be read, or it is not text (``expected``: what it should
    hold, e.g. "a TOML scenario")."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (expected {expected})") from None


@contextlib.contextmanager
def threads_leave_signals_to_main():
    """Every thread started inside (by this code or by a library, e.g. Rerun's) never takes
    SIGINT or SIGTERM, so they reach the main thread at once.

    The kernel hands a signal sent to the process to any one of its threads
    that does not block it. CPython runs the Python handler in the main
    thread whichever thread took the signal, but only once the main thread
    runs again: one asleep in ``time.sleep(60)`` or a long lock wait would
    stop 60 s late. Inside, the calling thread blocks both signals, so the
    threads it starts inherit the mask from their first instruction; its own
    mask is restored on leaving, and a signal that arrived in between is
    delivered then.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


_ROBOT: contextvars.ContextVar[int | None] = contextvars.ContextVar("hero_sitl_robot", default=None)
"""The fleet robot the running code acts for (None: a vehicle alone, or the fleet as a whole)."""


class acting_for:
    """``with acting_for(robot_id):`` -- the code inside acts for fleet robot ``robot_id``, and so
    does every :class:`BackgroundThread` it creates, for that thread's whole life. Distinct instances
    nest; one instance is reusable but entered once at a time. A class, not a generator: the fleet
    enters one for every vehicle at every step."""

    __slots__ = ("_robot_id", "_token")

    def __init__(self, robot_id: int) -> None:
        self._robot_id = robot_id

    def __enter__(self) -> None:
        self._token = _ROBOT.set(self._robot_id)

    def __exit__(self, *exc_info) -> None:
        _ROBOT.reset(self._token)


class RobotTag(logging.Filter):
    """A handler's filter giving each record ``robot``: ``"robot N: "`` when the thread that logs it
    acts for fleet robot N (:class:`acting_for`), else ``""``; the handler's format places it, e.g.
    ``"%(levelname)s: %(robot)s%(message)s"``. It passes every record."""

    def filter(self, record: logging.LogRecord) -> bool:
        robot = _ROBOT.get()
        record.robot = "" if robot is None else f"robot {robot}: "
        return True


class BackgroundThread(threading.Thread):
    """A daemon thread started under :func:`threads_leave_signals_to_main`: the thread a
    participant or a client runs its own loop in. It runs in a copy of its creator's context, so
    it acts for the robot its creator acted for (:class:`acting_for`)."""

    def __init__(self, target: Callable[[], object], name: str) -> None:
        context = contextvars.copy_context()
        super().__init__(target=lambda: context.run(target), name=name, daemon=True)

    def start(self) -> None:
        with threads_leave_signals_to_main():
            super().start()


class Role(enum.IntEnum):
    """Where a participant stands in the loop; the loop sorts by it (stable within a role).

    ``RECORDER`` starts first and closes last, so every other participant
    can log to it from its start to its close; ``ENVIRONMENT`` (wind,
    faults, scenarios) acts before the transports apply what arrived;
    ``TRANSPORT`` last.
    """

    RECORDER = 0
    ENVIRONMENT = 10
    TRANSPORT = 20


class EventLog(Protocol):
    """Text events into the recording (thread-safe)."""

    def log_event(self, text: str, level: str = "INFO", source: str = "transport",
                  time_s: float | None = None) -> None: ...

    def log_error(self, code: int, detail: int = 0, *, source: str = "transport", context: str = "",
                  reason: str | None = None) -> None: ...


class Host(Protocol):
    """What the simulation loop offers its participants."""

    vehicle: "Vehicle"
    recorder: EventLog | None

    def call_soon(self, fn: Callable[["Vehicle"], Any]) -> None:
        """Run ``fn(vehicle)`` in the simulation thread before the next step (thread-safe)."""

    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to finish after the current step (thread-safe, idempotent)."""


class Participant:
    """Takes part in each step; override what you need. All run in the simulation thread.

    ``role`` fixes the order in which the loop starts, steps and closes the
    participants (:class:`Role`); the loop enforces it whatever order they
    were given in.
    """

    name = "participant"
    role = Role.TRANSPORT

    def start(self, sim: Host) -> None:
        """Open ports, start IO threads; called once before the first step (may raise UserError).

        All or nothing: if it raises, it has released what it had opened, for
        the loop does not close a participant whose start failed.
        """

    def before_step(self, sim: Host) -> None:
        """Apply what arrived since the last step (commands, waypoints)."""

    def after_step(self, sim: Host, events: "list[Event]") -> None:
        """React to the step just taken and its events (send state, record)."""

    def close(self, sim: Host) -> None:
        """Release everything; called once if :meth:`start` returned, in reverse start order, also after an error."""

    events_wanted: "tuple[type, ...] | None" = None
    """The event types this participant reacts to; None: all. An event-driven loop hands a
    participant the events it does not want whenever it next runs (their times still say when)."""

    def wants(self, event) -> bool:
        """Whether :attr:`events_wanted` includes ``event``."""
        wanted = self.events_wanted
        return wanted is None or isinstance(event, wanted)

    def attention_step(self, sim: Host) -> float:
        """The next ``vehicle.steps`` after which this participant must run, if no event comes first.

        An event-driven loop (:mod:`sitl.runtime.batch`) runs a vehicle's
        participants only after the steps in which its logic acts (events) or
        one of them asks to: ``math.inf`` means "only on events", the current
        ``sim.vehicle.steps + 1`` "after the next step too". The default asks
        for every step, so a participant that does not override it is run
        exactly as :class:`~sitl.runtime.simulation.Simulation` runs it.
        """
        return sim.vehicle.steps + 1
