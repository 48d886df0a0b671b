"""Injected time: lockstep (as fast as possible) or paced at a speed-up factor.

The simulation loop asks the clock to wait for the start of each step. Only
the stepper advances simulated time (step index x period), so the same
configuration and seed give the same flight at any pace.

The clock owns simulated time and its pacing, nothing else. Timeouts that
are properties of a line or a ground station (the DSP's 50 ms inter-byte
timeout, a MAVLink peer's silence) are wall time by definition -- they must
not scale with the speed-up -- and are measured where the bytes arrive: a
transport's IO thread reads ``time.monotonic()`` and passes it to its sans-IO
core (``Receiver.feed(data, now_s)``, ``poll(now_s)``), which is where tests
inject any time they like. A wall clock handed out by this class would add
nothing a test could replace: a real port's bytes arrive in real time.

Paced real time uses absolute deadlines, ``t0 + k * period / speedup``: the
loop sleeps until each deadline, and a step that ran long is repaid by not
sleeping afterwards (sleep debt), so the average pace is exact. A step that
starts more than one paced period after its deadline is a *missed deadline*:
counted, its lateness measured, and reported -- never silently absorbed.

Work between steps: while a paced clock waits for the next deadline,
:meth:`Clock.notify` (any thread) wakes it to run the ``service`` callable
given to :meth:`Clock.wait_for_step` -- the simulation's queued calls --
and then it goes back to waiting for the same deadline. This is how a
command that arrives mid-period is answered at once instead of at the next
step, without stepping the physics and without moving any deadline. The
lockstep clock never waits, so it never services between steps: lockstep
runs stay exactly as deterministic as before.

Signal handlers: a program stops on SIGINT or SIGTERM by calling
:meth:`Clock.interrupt` from its handler, which Python runs in the main
thread -- the thread that waits here -- between two bytecodes, possibly in
the middle of a wait. So the wake-up takes no lock that the wait could be
holding (a :class:`threading.Event` could: its ``set`` waits for the lock
that the interrupted ``wait`` holds, forever); see :class:`Wakeup`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["Clock", "LockstepClock", "PacedClock", "Wakeup", "make_clock"]


class Wakeup:
    """A wake-up flag one thread waits on and any thread raises -- a signal handler interrupting
    the waiter included, which a :class:`threading.Event` would deadlock.

    It is a bare lock used as a binary semaphore: held while the flag is
    down, released to raise it. Releasing never waits, and a handler run
    inside :meth:`wait` (which Python does for a signal arriving while the
    lock is being waited for) finds no lock of the wait's held.
    """

    __slots__ = ("_down",)

    def __init__(self) -> None:
        self._down = threading.Lock()
        self._down.acquire()

    def set(self) -> None:
        """Raise the flag (idempotent; never waits)."""
        try:
            self._down.release()
        except RuntimeError:  # already raised
            pass

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` wall seconds for the flag; True (and the flag lowered again) if it was raised."""
        return self._down.acquire(timeout=max(timeout_s, 0.0))


class Clock:
    """Interface: ``start()``, ``wait_for_step(k, service)`` (False if interrupted), ``notify()``, ``interrupt()``."""

    speedup = 0.0

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.missed_deadlines = 0
        self.max_lateness_s = 0.0
        self._wake = Wakeup()
        self._interrupted = False
        self._t0 = time.monotonic()

    def start(self) -> None:
        self._t0 = time.monotonic()

    def interrupt(self) -> None:
        """Wake a waiting ``wait_for_step`` at once and make it return False (used to stop; safe in a
        signal handler)."""
        self._interrupted = True
        self._wake.set()

    def notify(self) -> None:
        """Wake a waiting ``wait_for_step`` to run its ``service`` now, then wait on (thread-safe)."""
        self._wake.set()

    def wait_for_step(self, step: int, service: Callable[[], None] | None = None) -> bool:  # pragma: no cover
        """Wait for the start of step ``step``; run ``service()`` whenever notified meanwhile.

        Returns False if interrupted.
        """
        raise NotImplementedError


class LockstepClock(Clock):
    """No waiting at all: simulated time runs as fast as the computer can step."""

    speedup = 0.0

    def wait_for_step(self, step: int, service: Callable[[], None] | None = None) -> bool:
        return not self._interrupted


class PacedClock(Clock):
    """Simulated time at ``speedup`` times wall time (1 = real time)."""

    def __init__(self, period_s: float, speedup: float) -> None:
        if not speedup > 0:
            raise ValueError(f"speed-up must be > 0, got {speedup!r}")
        super().__init__(period_s)
        self.speedup = speedup
        self._wall_period = period_s / speedup

    def wait_for_step(self, step: int, service: Callable[[], None] | None = None) -> bool:
        deadline = self._t0 + step * self._wall_period
        now = time.monotonic()
        while now < deadline:
            if self._wake.wait(deadline - now):  # lowered again: a notify from now on wakes us again
                if self._interrupted:
                    return False
                if service is not None:
                    service()
            now = time.monotonic()
        if self._interrupted:
            return False
        lateness = now - deadline
        if lateness > self._wall_period:
            self.missed_deadlines += 1
            self.max_lateness_s = max(self.max_lateness_s, lateness)
        return True


def make_clock(period_s: float, speedup: float) -> Clock:
    """Lockstep for ``speedup == 0``, else paced at ``speedup``."""
    return LockstepClock(period_s) if speedup == 0 else PacedClock(period_s, speedup)
