"""The event-driven lockstep (sitl.runtime.batch) flies exactly what the per-step Simulation flies."""

from __future__ import annotations

import math
from dataclasses import asdict

import pytest

from conftest import make_config
from model.wind import Gust
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.runtime.batch import BatchRun, Lane
from sitl.runtime.participant import Participant
from tools.fly import fly_pattern

MACHINE = ("wall_s", "realtime_factor")


class EveryStep(Participant):
    """Asks for every step (the default): fly_pattern then runs the per-step Simulation."""

    def __init__(self) -> None:
        self.steps = 0

    def after_step(self, sim, events) -> None:
        self.steps += 1


class Scripted(Participant):
    """Changes the vehicle at given steps (a failure, its clearing, a gust), and says when."""

    def __init__(self, actions: dict[int, object]) -> None:
        self.actions = dict(actions)

    def before_step(self, sim) -> None:
        action = self.actions.pop(sim.vehicle.steps, None)
        if action is not None:
            action(sim.vehicle)

    def attention_step(self, sim) -> float:
        return min(self.actions, default=math.inf)


def _both(config, participants_factory=lambda: [], **kwargs):
    every = EveryStep()
    stepped = fly_pattern(config, participants=[every, *participants_factory()], **kwargs)
    batched = fly_pattern(config, participants=participants_factory(), **kwargs)
    assert every.steps == stepped.steps  # the per-step loop did run
    a, b = asdict(stepped), asdict(batched)
    for key in MACHINE:
        a.pop(key), b.pop(key)
    return a, b


@pytest.mark.parametrize("pattern, speed", [("figure8", 1.0), ("square", 0.5), ("line", 4.0)])
def test_patterns_fly_the_same_both_ways(pattern, speed):
    a, b = _both(make_config(), pattern=pattern, speed_m_s=speed)
    assert a["completed"]
    assert a == b


def test_wind_turbulence_gust_and_failures_fly_the_same_both_ways():
    config = make_config().override("wind", speed_m_s=5.0, from_deg=250.0, turbulence="moderate")

    def script():
        return [Scripted({150: lambda v: v.inject_failure(Failure(FailureUnit.GROUND_LINK, duration_s=2.0)),
                          200: lambda v: v.inject_failure(Failure(FailureUnit.GPS, FailureType.NOISY)),
                          300: lambda v: v.add_gust(Gust(start_s=v.time_s + 1.0, amplitude_m_s=3.0,
                                                         duration_s=2.0, from_deg=90.0)),
                          420: lambda v: v.inject_failure(Failure(FailureUnit.SERVO, FailureType.SLOW, instance=1)),
                          500: lambda v: v.clear_failures()})]

    a, b = _both(config, script, pattern="figure8", speed_m_s=1.0)
    assert a == b


def test_a_lane_stops_at_its_step_bound_and_lanes_fly_independently():
    from sitl.runtime.simulation import build_vehicle
    from conftest import HOME

    class TakeOff(Participant):
        def start(self, sim) -> None:
            sim.vehicle.take_off()

        def attention_step(self, sim) -> float:
            return math.inf

    lanes = [Lane(build_vehicle(make_config(seed=s), home=HOME), [TakeOff()]) for s in (1, 2)]
    reports = BatchRun(lanes, max_steps=120).run()
    assert [r.steps for r in reports] == [120, 120]
    assert all(r.stop_reason == "120 steps flown" for r in reports)
    heights = [lane.vehicle.airframe.outputs()[2] for lane in lanes]
    assert all(h > 500.0 for h in heights) and heights[0] != heights[1]  # climbing, each on its own noise
    assert lanes[0].log.shape == (120, 13)
