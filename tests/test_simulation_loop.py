"""The simulation loop's life cycle: participants start in role order, close in reverse, each once,
whatever the others do (sitl.runtime.simulation). Lockstep, in-process."""

import logging

import pytest

from conftest import make_vehicle
from sitl.runtime.participant import Participant, Role
from sitl.runtime.simulation import Simulation


class Witness(Participant):
    """Writes what the loop does to it into a shared journal; fails where told to."""

    def __init__(self, name, role, journal, fail_in=(), error=RuntimeError):
        self.name, self.role, self.journal = name, role, journal
        self.fail_in, self.error = set(fail_in), error

    def _act(self, what):
        self.journal.append((what, self.name))
        if what in self.fail_in:
            raise self.error(f"{self.name} fails in {what}")

    def start(self, sim):
        self._act("start")

    def after_step(self, sim, events):
        if sim.vehicle.steps == 2:
            self._act("step 2")

    def close(self, sim):
        self._act("close")


def _loop(journal, *specs, duration_s=0.2):
    # given in an order that is not the roles': transports first, the recorder last
    participants = [Witness(name, role, journal, *rest) for name, role, *rest in specs]
    return Simulation(make_vehicle(), participants=participants, duration_s=duration_s)


SPECS = [("dsp", Role.TRANSPORT), ("wind", Role.ENVIRONMENT), ("mavlink", Role.TRANSPORT),
         ("recorder", Role.RECORDER)]


def test_start_in_role_order_close_in_reverse_each_once():
    journal = []
    report = _loop(journal, *SPECS).run()
    assert report.steps == 4 and report.close_failures == ()
    starts = [n for what, n in journal if what == "start"]
    closes = [n for what, n in journal if what == "close"]
    assert starts == ["recorder", "wind", "dsp", "mavlink"]  # roles, stable within a role
    assert closes == starts[::-1]


def test_a_failed_start_closes_those_already_started_and_propagates():
    journal = []
    sim = _loop(journal, ("dsp", Role.TRANSPORT, {"start"}), ("wind", Role.ENVIRONMENT),
                ("mavlink", Role.TRANSPORT), ("recorder", Role.RECORDER))
    with pytest.raises(RuntimeError, match="dsp fails in start"):
        sim.run()
    # mavlink never started; dsp's start was all or nothing, so only what did start is closed
    assert journal == [("start", "recorder"), ("start", "wind"), ("start", "dsp"),
                       ("close", "wind"), ("close", "recorder")]
    assert sim.vehicle.steps == 0


def test_a_failed_close_does_not_skip_the_others_and_is_reported(caplog):
    journal = []
    sim = _loop(journal, ("dsp", Role.TRANSPORT, {"close"}), ("wind", Role.ENVIRONMENT, {"close"}),
                ("recorder", Role.RECORDER))
    with caplog.at_level(logging.ERROR, logger="sitl"):
        report = sim.run()
    assert [n for what, n in journal if what == "close"] == ["dsp", "wind", "recorder"]
    assert report.close_failures == ("dsp", "wind")
    assert "closing failed: dsp, wind" in report.summary()
    logged = [r for r in caplog.records if r.getMessage().startswith("closing ")]
    assert [r.getMessage() for r in logged] == ["closing dsp failed", "closing wind failed"]
    assert all(r.exc_info is not None for r in logged)  # each with its traceback


def test_an_error_in_a_step_closes_everyone_then_propagates():
    journal = []
    sim = _loop(journal, ("dsp", Role.TRANSPORT, {"step 2"}), ("recorder", Role.RECORDER))
    with pytest.raises(RuntimeError, match="dsp fails in step 2"):
        sim.run()
    assert journal[-2:] == [("close", "dsp"), ("close", "recorder")]


def test_an_interrupt_during_a_close_still_closes_the_rest_then_propagates():
    journal = []
    sim = _loop(journal, ("dsp", Role.TRANSPORT, {"close"}, KeyboardInterrupt), ("recorder", Role.RECORDER))
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    assert [n for what, n in journal if what == "close"] == ["dsp", "recorder"]
