"""The operator's console on standard input (the source's error generator).

``e CODE [DETAIL]`` sends DSP error CODE (any 0..65535; 1..300 are the DSP's)
to the ground side through every transport; ``q`` stops the simulator
cleanly. End of input (run in the background, under a service manager,
``< /dev/null``) does not stop anything; a malformed line gets a one-line
usage message on standard error.
"""

from __future__ import annotations

import logging
import sys
import threading
from typing import TextIO

from sitl.runtime.simulation import Simulation

__all__ = ["Console", "USAGE", "parse_line"]

log = logging.getLogger("sitl.runtime.console")

USAGE = "console: 'e CODE [DETAIL]' sends DSP error CODE (0..65535), 'q' quits"


def parse_line(line: str) -> tuple[str, tuple[int, ...]] | None:
    """('error', (code, detail)), ('quit', ()), ('empty', ()) or None if malformed."""
    words = line.split()
    if not words:
        return ("empty", ())
    if words == ["q"] or words == ["quit"]:
        return ("quit", ())
    if words[0] == "e" and len(words) in (2, 3):
        try:
            numbers = tuple(int(w, 0) for w in words[1:])
        except ValueError:
            return None
        if all(0 <= n <= 0xFFFF for n in numbers):
            return ("error", numbers + (0,) * (3 - len(words)))
    return None


class Console:
    """Reads commands from ``stream`` in a daemon thread and hands them to the simulation."""

    def __init__(self, sim: Simulation, stream: TextIO | None = None, err: TextIO | None = None) -> None:
        self.sim = sim
        self.stream = stream if stream is not None else sys.stdin
        self.err = err if err is not None else sys.stderr
        self._thread = threading.Thread(target=self._run, name="console", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            for line in self.stream:
                parsed = parse_line(line)
                if parsed is None:
                    print(USAGE, file=self.err, flush=True)
                    log.warning("malformed console line %r", line.strip())
                    continue
                kind, numbers = parsed
                if kind == "quit":
                    self.sim.stop("quit from the console")
                    return
                if kind == "error":
                    code, detail = numbers
                    log.info("injecting DSP error %d (detail %d)", code, detail)
                    self.sim.call_soon(lambda v, c=code, d=detail: v.inject_error(c, d))
        except (OSError, ValueError):  # stdin closed or not readable: nothing to read
            return
        log.info("console input ended; the simulator keeps running (stop it with a signal)")
