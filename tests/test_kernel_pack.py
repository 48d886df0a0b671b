"""Packs (model/kernel/pack.c): hero_group_fly steps four packable lanes of one design side by side.

A lane is packable when it flies on the truth estimate in still air, with no recorder, a guidance
that is not idle and no actuator faults; four of one design share a pack, the rest fly alone. These
tests fly a mixed group (packs, lanes that cannot be packed between them, a second design, lanes
leaving at different steps and others taking their slots) and compare every slot of every airframe,
bit for bit, with the same airframes flown alone; and batches of pattern flights, whose lanes leave
on their watch's events, with the same flights flown one by one.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from conftest import HOME, make_config
from model.kernel.airframe import CompiledGroup, CompiledMarvinAirframe
from sitl.runtime.simulation import build_vehicle
from tools.fly import fly_pattern, fly_patterns, plan_pattern

TRUTH = make_config().override("estimator", kind="truth")

MISSIONS = (
    lambda af: af.goto(60_000.0, 0.0, 3000.0, None),
    lambda af: af.goto(-20_000.0, 35_000.0, 8000.0, 2040.0),  # climbs and turns to just short of the yaw's wrap
    lambda af: af.goto(15_000.0, -5_000.0, 2000.0, -2040.0,  # across the wrap, the short way, then two corners
                       ahead=((30_000.0, 10_000.0, 2000.0, None), (0.0, 20_000.0, 3000.0, None))),
    lambda af: af.vertical(0.0),  # lands: ground contact, the touchdown, the integrals held
    lambda af: af.goto(400_000.0, -300_000.0, 3000.0, 1000.0),  # far off: the errors clamped, the inputs saturated
)


def _fleet() -> list[CompiledMarvinAirframe]:
    """Fourteen airframes: ten packable of one design, four of a second (servos without lag), an idle
    one and one on the Kalman filter between them."""
    airframes = []
    for k in range(16):
        config = make_config().override("estimator", kind="kalman") if k == 6 else TRUTH
        vehicle = build_vehicle(config.override("sim", seed=k), home=HOME, max_ahead=2)
        if k != 3:
            vehicle.take_off()
        if k >= 12:
            vehicle.airframe.retune(config.guidance, servo_alpha=1.0)
        airframes.append(vehicle.airframe)
    return airframes


def _bits(af: CompiledMarvinAirframe) -> tuple[bytes, ...]:
    return (af._af.tobytes(), af.plant._s.array.tobytes(), af.controller._s.array.tobytes(),
            af.guidance.state.tobytes())


def _fly(group: CompiledGroup | None, airframes, lanes, steps: int) -> None:
    if group is not None:
        group.fly_steps(np.asarray(lanes, dtype=np.int64), steps)
        return
    for i in lanes:
        for _ in range(steps):
            airframes[i].step()


def _flights(group_of: bool):
    airframes = _fleet()
    group = CompiledGroup(airframes, log_steps=50) if group_of else None
    everyone = range(len(airframes))
    _fly(group, airframes, [0, 5, 8, 13], 37)  # these are ahead from now on: they leave packs first
    _fly(group, airframes, everyone, 120)
    for k, af in enumerate(airframes):
        if k != 3:  # (it stays idle)
            MISSIONS[k % len(MISSIONS)](af)
    _fly(group, airframes, everyone[::-1], 150)
    _fly(group, airframes, [1, 2, 4, 7, 9, 10, 11, 12, 14, 15], 23)
    _fly(group, airframes, everyone, 500)
    return airframes, group


def test_packed_lanes_fly_bit_for_bit_as_alone():
    grouped, group = _flights(True)
    alone, _ = _flights(False)
    for k, (a, b) in enumerate(zip(grouped, alone)):
        assert _bits(a) == _bits(b), f"airframe {k}"
    assert grouped[3].guidance.mode == "idle"
    assert grouped[8].outputs()[2] == 0.0  # landed
    assert max(abs(v) for v in grouped[4].controller._s.array[:5]) > 0  # flying far off


@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_a_batch_of_packed_pattern_flights_flies_each_as_alone(speed):
    patterns = ["figure8", "square", "line", "figure8", "square", "line", "figure8", "square", "line"]
    flights = [plan_pattern(TRUTH.override("sim", seed=k), pattern=p, speed_m_s=speed * (1 + 0.1 * k))
               for k, p in enumerate(patterns)]
    together = fly_patterns(flights)
    for k, (p, result) in enumerate(zip(patterns, together)):
        alone = fly_pattern(TRUTH.override("sim", seed=k), pattern=p, speed_m_s=speed * (1 + 0.1 * k))
        a, b = asdict(result), asdict(alone)
        for key in ("wall_s", "realtime_factor"):
            a.pop(key), b.pop(key)
        assert a == b, f"flight {k} ({p})"
        assert a["completed"]
