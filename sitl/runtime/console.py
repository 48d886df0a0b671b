"""The operator's console on standard input: failures, wind, ground commands, DSP errors.

Every line is an action of :mod:`sitl.runtime.scenario` (the same language as
a scenario file), run in the simulation thread as soon as the loop can::

    fail gps off          fail servo 2 stuck     fail engine     fail link 10
    clear all             clear gps              wind 6 270 moderate
    gust 4 2 270          e CODE [DETAIL]        take_off   land   hover   resume

``e CODE [DETAIL]`` sends DSP error CODE (any 0..65535; 1..300 are the
DSP's) through every transport, as the source's error generator; ``q``
stops the simulator cleanly. End of input (run in the background, under a
service manager, ``< /dev/null``) does not stop anything; a malformed line
gets a one-line message on standard error naming what is wrong, and a
refused one (e.g. ``land`` on the ground) the vehicle's reason.
"""

from __future__ import annotations

import logging
import sys
from typing import TextIO

from sitl.core.errors import DspError
from sitl.runtime.participant import BackgroundThread
from sitl.runtime.scenario import GRAMMAR, Action, ActionError, parse_action
from sitl.runtime.simulation import Simulation

__all__ = ["Console", "USAGE"]

log = logging.getLogger("sitl.runtime.console")

USAGE = f"console: 'q' quits; actions: {GRAMMAR}"


class Console:
    """Reads commands from ``stream`` in a daemon thread and hands them to the simulation."""

    def __init__(self, sim: Simulation, stream: TextIO | None = None, err: TextIO | None = None) -> None:
        self.sim = sim
        self.stream = stream if stream is not None else sys.stdin
        self.err = err if err is not None else sys.stderr
        self._thread = BackgroundThread(self._run, "console")

    def start(self) -> None:
        self._thread.start()

    def _apply(self, action: Action):
        def run(vehicle) -> None:
            try:
                action.apply(vehicle)
            except DspError as exc:
                print(f"console: {action.text}: refused: {exc.reason}", file=self.err, flush=True)
                log.warning("console %r refused: %s", action.text, exc)
        return run

    def _run(self) -> None:
        try:
            for line in self.stream:
                words = line.split()
                if not words:
                    continue
                if words in (["q"], ["quit"]):
                    self.sim.stop("quit from the console")
                    return
                try:
                    action = parse_action(line)
                except ActionError as exc:
                    print(f"console: {line.strip()!r}: {exc}", file=self.err, flush=True)
                    log.warning("malformed console line %r: %s", line.strip(), exc)
                    continue
                log.info("console: %s", action.text)
                self.sim.call_soon(self._apply(action))
        except (OSError, ValueError):  # stdin closed or not readable: nothing to read
            return
        log.info("console input ended; the simulator keeps running (stop it with a signal)")
