"""SIGINT and SIGTERM stop a program cleanly whenever they come, its start-up included.

A program that runs a loop (``sitl``) calls :func:`keep_stop_signals` first,
before its heavy imports: from then on the first stop signal is kept instead
of raising ``KeyboardInterrupt`` in some import (a traceback) or killing the
process by the signal's default action (SIGTERM). Once its loop exists it
runs it inside :func:`stop_on_signals` with the loop's ``stop``: every stop
signal there asks the loop to stop, and one kept before does so at once, so
the program stops as after any stop -- its participants closed, one line
saying why, exit status 0.

A signal that arrives while the interpreter itself is starting, before the
first of those calls (some tens of milliseconds), still has its default
effect: no Python code runs yet to keep it.

Standard library only, so it is cheap to import first.
"""

from __future__ import annotations

import contextlib
import signal
from typing import Callable

__all__ = ["STOP_SIGNALS", "keep_stop_signals", "stop_on_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals a program stops on."""

_kept: list[int] = []
"""The first stop signal that arrived between :func:`keep_stop_signals` and :func:`stop_on_signals`."""


def _keep(signum: int, _frame) -> None:
    if not _kept:
        _kept.append(signum)


def keep_stop_signals() -> None:
    """From now on the first SIGINT or SIGTERM is kept for :func:`stop_on_signals` (the others
    are dropped): a program's first call, in its main thread."""
    _kept.clear()
    for s in STOP_SIGNALS:
        signal.signal(s, _keep)


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[str], None]):
    """``with stop_on_signals(loop.stop):`` -- inside, SIGINT and SIGTERM call ``stop("signal SIGTERM")``
    (``stop`` must be safe in a signal handler: take no lock, e.g. ``Simulation.stop``), and a signal
    kept since :func:`keep_stop_signals` calls it on entering; on leaving, the handlers before are
    back. In the main thread."""

    def on_signal(signum: int, _frame) -> None:
        stop(f"signal {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    try:
        if _kept:
            on_signal(_kept.pop(), None)
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
