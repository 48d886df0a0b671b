"""The recorder's rows: written by the compiled airframe's step (model/kernel/record_layout.py),
they are the rows the recorder packs in Python for the Python airframe, step for step, in the
per-step loop and in the event-driven one (where the recorder runs on events only)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import HOME, make_config
from model.wind import Gust, WindParams
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.core.tuning import set_tuning
from sitl.core.vehicle import Waypoint
from sitl.runtime.batch import BatchRun, Lane
from sitl.runtime.participant import Participant
from sitl.runtime.recording import Recorder
from sitl.runtime.simulation import Simulation, build_vehicle

pytestmark = pytest.mark.timeout(120)

STEPS = 640


class _Mission(Participant):
    """Takes off with three waypoints queued, then changes the vehicle at given steps (the buffer
    capacity retuned, a gust, a failure, the wind, more waypoints); event-driven."""

    name = "mission"

    def __init__(self) -> None:
        def more(v):
            for k in range(3):
                v.push_waypoint(Waypoint(-3000.0 * k, 2000.0, 4000.0, 0.0, speed_mm_s=2000.0))

        self.actions = {
            110: lambda v: set_tuning(v, "buffer_capacity", 1),
            200: lambda v: v.add_gust(Gust(start_s=v.time_s + 0.5, amplitude_m_s=4.0, duration_s=2.0,
                                           from_deg=45.0)),
            260: lambda v: v.inject_failure(Failure(FailureUnit.GPS, FailureType.NOISY)),
            330: lambda v: v.change_wind(WindParams(speed_m_s=3.0, from_deg=10.0, turbulence="light")),
            400: lambda v: set_tuning(v, "buffer_capacity", 16),
            420: more,
            470: lambda v: v.clear_failures(),
        }

    def start(self, sim) -> None:
        v = sim.vehicle
        v.take_off()
        for k in range(3):
            v.push_waypoint(Waypoint(4000.0 * (k + 1), 1000.0 * k, 3000.0, 0.0, speed_mm_s=2000.0))

    def before_step(self, sim) -> None:
        action = self.actions.pop(sim.vehicle.steps, None)
        if action is not None and not sim.vehicle.crashed:
            action(sim.vehicle)

    def attention_step(self, sim) -> float:
        return min(self.actions, default=math.inf)


def _rows(tmp_path, name, *, python: bool, event_driven: bool, monkeypatch) -> np.ndarray:
    """Every row the recorder hands its writer, in order, for the mission flown ``STEPS`` steps."""
    with monkeypatch.context() as mp:
        if python:
            mp.setenv("HERO_SITL_KERNEL", "python")
        vehicle = build_vehicle(make_config().override("estimator", kind="kalman"), home=HOME)
    assert getattr(vehicle.airframe, "compiled", False) is not python
    recorder = Recorder(tmp_path / f"{name}.rrd", lockstep_batch=97)  # batches end between events too
    written = []
    write = recorder._write

    def keep(batch):
        written.append(batch.rows[:batch.count].copy())
        write(batch)

    recorder._write = keep
    participants = [_Mission(), recorder]
    if event_driven:
        BatchRun([Lane(vehicle, participants)], STEPS).run()
    else:
        Simulation(vehicle, None, participants, duration_s=STEPS * vehicle.period_ms / 1000.0).run()
    assert recorder.error is None
    return np.concatenate(written)


def test_the_compiled_steps_write_the_rows_the_python_airframe_packs(tmp_path, monkeypatch):
    reference = _rows(tmp_path, "python", python=True, event_driven=False, monkeypatch=monkeypatch)
    assert reference.shape[0] == STEPS + 1  # row 0: the state before the first step
    np.testing.assert_array_equal(reference[:, 48], np.arange(STEPS + 1))
    capacity = reference[:, 51]
    assert {1.0, 16.0} <= set(capacity.tolist())  # the retunes are in the rows
    assert np.isfinite(reference[:, 45:48]).all() and np.abs(reference[:, 42:45]).max() > 0  # winds
    for event_driven in (False, True):
        rows = _rows(tmp_path, f"compiled{int(event_driven)}", python=False, event_driven=event_driven,
                     monkeypatch=monkeypatch)
        np.testing.assert_array_equal(rows, reference, err_msg=f"event-driven: {event_driven}")


def test_two_recorders_of_one_vehicle_record_the_same_rows(tmp_path):
    """The compiled step writes one recorder's buffer; a second recorder packs its rows itself."""
    vehicle = build_vehicle(make_config(), home=HOME)
    recorders = [Recorder(tmp_path / f"r{k}.rrd", lockstep_batch=50) for k in range(2)]
    written = {0: [], 1: []}
    for k, recorder in enumerate(recorders):
        def keep(batch, _write=recorder._write, _k=k):
            written[_k].append(batch.rows[:batch.count].copy())
            _write(batch)

        recorder._write = keep
    Simulation(vehicle, None, [_Mission(), *recorders], duration_s=10.0).run()
    assert not vehicle.airframe.recording  # both closed: nothing writes into their buffers any more
    first, second = (np.concatenate(written[k]) for k in range(2))
    assert first.shape == (201, 59)
    np.testing.assert_array_equal(first, second)
