"""Injected time: lockstep (as fast as possible) or paced at a speed-up factor.

The simulation loop asks the clock to wait for the start of each step. Only
the stepper advances simulated time (step index x period), so the same
configuration and seed give the same flight at any pace. Protocol timeouts
of the transports read :meth:`Clock.wall` (wall time), so a fast pace trips
no ground station's failsafe.

Paced real time uses absolute deadlines, ``t0 + k * period / speedup``: the
loop sleeps until each deadline, and a step that ran long is repaid by not
sleeping afterwards (sleep debt), so the average pace is exact. A step that
starts more than one paced period after its deadline is a *missed deadline*:
counted, its lateness measured, and reported -- never silently absorbed.
"""

from __future__ import annotations

import threading
import time

__all__ = ["Clock", "LockstepClock", "PacedClock", "make_clock"]


class Clock:
    """Interface: ``start()``, ``wait_for_step(k)`` (False if interrupted), ``wall()``."""

    speedup = 0.0

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.missed_deadlines = 0
        self.max_lateness_s = 0.0
        self._wake = threading.Event()
        self._t0 = time.monotonic()

    @staticmethod
    def wall() -> float:
        """Monotonic wall time in seconds (for protocol timeouts and rates)."""
        return time.monotonic()

    def start(self) -> None:
        self._t0 = time.monotonic()

    def interrupt(self) -> None:
        """Wake a waiting ``wait_for_step`` at once (used to stop)."""
        self._wake.set()

    def wait_for_step(self, step: int) -> bool:  # pragma: no cover - interface
        raise NotImplementedError


class LockstepClock(Clock):
    """No waiting at all: simulated time runs as fast as the computer can step."""

    speedup = 0.0

    def wait_for_step(self, step: int) -> bool:
        return not self._wake.is_set()


class PacedClock(Clock):
    """Simulated time at ``speedup`` times wall time (1 = real time)."""

    def __init__(self, period_s: float, speedup: float) -> None:
        if not speedup > 0:
            raise ValueError(f"speed-up must be > 0, got {speedup!r}")
        super().__init__(period_s)
        self.speedup = speedup
        self._wall_period = period_s / speedup

    def wait_for_step(self, step: int) -> bool:
        deadline = self._t0 + step * self._wall_period
        now = time.monotonic()
        if now < deadline:
            return not self._wake.wait(deadline - now)
        lateness = now - deadline
        if lateness > self._wall_period:
            self.missed_deadlines += 1
            self.max_lateness_s = max(self.max_lateness_s, lateness)
        return not self._wake.is_set()


def make_clock(period_s: float, speedup: float) -> Clock:
    """Lockstep for ``speedup == 0``, else paced at ``speedup``."""
    return LockstepClock(period_s) if speedup == 0 else PacedClock(period_s, speedup)
