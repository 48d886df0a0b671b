"""A compiled group's arena (model.kernel.airframe.CompiledGroup): its airframes fly as they fly alone.

The group moves each airframe's per-step state into a row of one array and shares the
constants of one design; these tests fly the same vehicles grouped and alone, bit for bit,
through a small guidance ring, a retune that must give one vehicle constants of its own,
the refusals of a ring too small for the path, and calm air that turns turbulent (the wind
field's block of deviates, absent until then, grows under the group).
"""

from __future__ import annotations

import numpy as np
import pytest

from dataclasses import asdict

from conftest import HOME, make_config
from model.kernel import airframe_layout, record_layout, wind_layout
from model.kernel.airframe import CompiledGroup, CompiledMarvinAirframe
from model.kernel.guidance import GuidanceCapacityError
from model.kernel.physics import CompiledWindField
from model.params import GuidanceParams
from model.wind import Gust, WindParams
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import build_vehicle
from tools.fly import fly_pattern

CLIMB_STEPS = 90
"""Steps of the take-off climb before the legs are ordered."""


def _airframes(count: int, estimator: str = "truth", seed0: int = 0) -> list[CompiledMarvinAirframe]:
    config = make_config().override("estimator", kind=estimator)
    airframes = []
    for k in range(count):
        vehicle = build_vehicle(config.override("sim", seed=seed0 + k), home=HOME, max_ahead=0)
        vehicle.take_off()
        assert isinstance(vehicle.airframe, CompiledMarvinAirframe)
        airframes.append(vehicle.airframe)
    return airframes


def _legs(airframes, length_mm: float = 60_000.0) -> None:
    for k, af in enumerate(airframes):
        angle = 2 * np.pi * k / len(airframes)
        af.goto(length_mm * np.cos(angle), length_mm * np.sin(angle), 3000.0, None)


def _alone(airframes, steps: int) -> None:
    for af in airframes:
        for _ in range(steps):
            af.step()


def _together(group: CompiledGroup, steps: int) -> None:
    group.fly_steps(np.arange(len(group.airframes), dtype=np.int64), steps)  # (refilled as they run low)


def _states(airframes) -> list[tuple]:
    return [(af.plant.state(), af.reference(), af.inputs(), af.guidance.mode, af.arrived) for af in airframes]


@pytest.mark.parametrize("estimator", ["truth", "kalman"])
def test_a_group_with_small_rings_flies_its_airframes_bit_for_bit_as_alone(estimator):
    grouped, alone = _airframes(3, estimator), _airframes(3, estimator)
    group = CompiledGroup(grouped, log_steps=1, ring_pieces=2)
    _together(group, CLIMB_STEPS)
    _alone(alone, CLIMB_STEPS)
    _legs(grouped)
    _legs(alone)
    _together(group, 400)
    _alone(alone, 400)
    assert _states(grouped) == _states(alone)
    assert all(af.guidance.capacity == 2 for af in grouped)
    assert group.row_bytes == 8 * grouped[0].hot_size(2)


def test_vehicles_of_one_design_share_constants_and_a_retune_gives_one_its_own():
    grouped, alone = _airframes(2), _airframes(2)
    group = CompiledGroup(grouped, log_steps=1)
    first, second = grouped
    assert first.plant._c.array is second.plant._c.array
    assert first.controller._c.array is second.controller._c.array
    assert first.guidance._settings is second.guidance._settings
    assert first.wind._c.array is second.wind._c.array
    shared_plant = second.plant._c.array.copy()
    _together(group, CLIMB_STEPS)
    _alone(alone, CLIMB_STEPS)
    retuned = GuidanceParams(tolerance_xy_mm=400.0)
    for af in (first, alone[0]):
        af.retune(retuned, servo_alpha=0.6)
    assert first.plant._c.array is not second.plant._c.array
    assert first.guidance._settings is not second.guidance._settings
    assert np.array_equal(second.plant._c.array, shared_plant)  # the other vehicle's constants untouched
    _legs(grouped)
    _legs(alone)
    _together(group, 300)
    _alone(alone, 300)
    assert _states(grouped) == _states(alone)


def test_a_ring_too_small_for_the_path_in_force_or_for_an_order_is_refused():
    airframes = _airframes(1)
    airframes[0].goto(50_000.0, 0.0, 3000.0, None)
    airframes[0].goto(50_000.0, 50_000.0, 3000.0, None)  # two legs in the path, three vertices in the plan
    with pytest.raises(GuidanceCapacityError, match="cannot take them"):
        CompiledGroup(airframes, log_steps=1, ring_pieces=1)
    assert airframes[0].guidance.capacity == 6  # nothing moved
    small = _airframes(1)
    CompiledGroup(small, log_steps=1, ring_pieces=1)
    small[0].goto(50_000.0, 0.0, 3000.0, None)
    with pytest.raises(GuidanceCapacityError, match="its ring holds 1"):
        small[0].goto(50_000.0, 50_000.0, 3000.0, None)


class WindChange(Participant):
    """Turns the air turbulent before step ``at`` (and says when it needs to run)."""

    def __init__(self, at: int) -> None:
        self.at = at

    def before_step(self, sim) -> None:
        if sim.vehicle.steps == self.at:
            sim.vehicle.change_wind(WindParams(speed_m_s=3.0, from_deg=30.0, turbulence="moderate"))

    def attention_step(self, sim) -> float:
        return self.at if sim.vehicle.steps < self.at else float("inf")


class GustAt(WindChange):
    """Adds a gust before step ``at`` to air that was calm."""

    def before_step(self, sim) -> None:
        if sim.vehicle.steps == self.at:
            sim.vehicle.add_gust(Gust(start_s=sim.vehicle.time_s + 1.0, amplitude_m_s=4.0, duration_s=2.0,
                                      from_deg=120.0, up_m_s=0.5))


def test_calm_air_holds_no_gust_slots_nor_deviates_until_they_are_needed_then_flies_as_python():
    calm = CompiledWindField(WindParams(), 0.01, np.random.default_rng(1))
    moved = []
    calm.on_move = lambda: moved.append(True)
    assert len(calm._s.array) == wind_layout.STATE["G0"]
    calm.add_gust(Gust(start_s=1.0, amplitude_m_s=3.0, duration_s=2.0, from_deg=0.0))
    assert moved == [True] and len(calm._s.array) == wind_layout.STATE["NOISE0"] and len(calm.gusts) == 1
    calm.set(WindParams(speed_m_s=2.0, turbulence="light"))
    assert moved == [True, True] and len(calm._s.array) == len(wind_layout.STATE) and len(calm.gusts) == 1
    for change in (WindChange(300), GustAt(300)):
        figures = []
        for kernel in ("compiled", "python"):
            result = fly_pattern(make_config(kernel=kernel), participants=[change])
            figures.append({k: v for k, v in asdict(result).items() if k not in ("wall_s", "realtime_factor")})
        assert figures[0] == figures[1]


def test_a_calm_truth_vehicle_of_a_group_holds_at_most_2_kb_of_state():
    """Issue 13's memory figure: its arena row, its watch row (no flight log) and the calm wind
    field's state, which is all a calm, truth-estimate vehicle keeps per vehicle; a recorder's
    slots are made only when one attaches (``bench/bench_batch.py`` prints the same sum)."""
    airframes = _airframes(2)
    group = CompiledGroup(airframes, log_steps=0, ring_pieces=1)
    arena, outside, _ = group.state_bytes()
    assert arena + outside <= 2000, (arena, outside)
    assert outside == airframes[0].wind._s.array.nbytes  # the calm wind's state only
    airframes[0].record_into(np.zeros((4, len(record_layout.ROW))))
    assert group.state_bytes()[:2] == (arena, outside + 8 * len(airframe_layout.RECORDER))
    assert group.row_bytes == 8 * airframes[0].hot_size(1)
