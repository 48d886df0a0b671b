"""``sitl-tools`` and signals: a flight under ``stopped_by_signals`` is asked to stop and ends after
the step it is in (its participants closed as after any stop); the interrupt is raised after it."""

from __future__ import annotations

import math
import os
import signal

import pytest

from sitl.runtime.config import Config
from sitl.runtime.participant import Participant
from tools import cli
from tools.fly import plan_pattern


class SignalAt(Participant):
    """Sends the process ``signum`` after step ``at`` and notes what it saw (run after every step:
    the flight stays on the per-step loop)."""

    def __init__(self, at: int, signum: int) -> None:
        self.at, self.signum = at, signum
        self.last_step = None
        self.closed_at = None
        self.sent = False

    def after_step(self, sim, events) -> None:
        self.last_step = sim.vehicle.steps
        if not self.sent and sim.vehicle.steps >= self.at:
            self.sent = True
            os.kill(os.getpid(), self.signum)

    def close(self, sim) -> None:
        self.closed_at = (sim.vehicle.steps, getattr(sim, "stop_reason", ""))


class SignalAtEventDriven(SignalAt):
    """The same, run only on events and after step ``at`` (the flight is event-driven)."""

    def attention_step(self, sim) -> float:
        return self.at if sim.vehicle.steps < self.at else math.inf


@pytest.mark.parametrize("kind", [SignalAtEventDriven, SignalAt])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_flight_after_its_step_and_then_interrupts(signum, kind):
    previous = {s: signal.signal(s, cli._interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        watcher = kind(300, signum)
        flight = plan_pattern(Config(), pattern="figure8", participants=[watcher])
        assert flight.event_driven is (kind is SignalAtEventDriven)
        with pytest.raises(cli.Interrupted) as caught:
            flight.fly()
        assert caught.value.signum == signum
        assert watcher.last_step == 300  # the step the signal came in was the last one flown
        assert watcher.closed_at == (300, f"signal {signal.Signals(signum).name}")  # closed where it stopped
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def test_outside_sitl_tools_the_hook_changes_nothing():
    ran = []
    with cli.stopped_by_signals(ran.append):
        pass
    assert ran == []
