"""Packs (model/kernel/pack.c, guidance.c): hero_group_fly steps four packable lanes of one design side
by side, their guidance (while the four cruise), law and plant.

A lane is packable when it flies on the truth estimate in still air, with no recorder, a guidance
that is not idle and no actuator faults; four of one design share a pack, the rest fly alone. These
tests fly a mixed group (packs, lanes that cannot be packed between them, a second design, lanes
leaving at different steps and others taking their slots, vehicles arriving, landing, thrown off
their references) and packs that cruise, and compare every slot of every airframe, bit for bit and
stretch after stretch, with the same airframes flown alone; batches of pattern flights, whose lanes
leave on their watch's events, with the same flights flown one by one; and a pack's law and plant
with the scalar ones, lane by lane, on drawn states.
"""

from __future__ import annotations

import ctypes
from dataclasses import asdict, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import HOME, design_controller_cached, make_config
from model.kernel import guidance_layout, law_layout, plant_layout
from model.kernel.airframe import CompiledGroup, CompiledMarvinAirframe
from model.kernel.physics import CompiledHelicopterModel, CompiledLqrController, library
from model.units import sincos_steps
from sitl.runtime.config import Config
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
    lambda af: af.goto(9_000.0, 4_000.0, 3000.0, None, acceptance_mm=4000.0),  # arrives on the way, still moving
    lambda af: af.goto(-6_000.0, -2_000.0, 3000.0, None),  # a short leg: braking, crawling, at rest at its end
)


def _fleet() -> list[CompiledMarvinAirframe]:
    """Sixteen airframes: ten packable of one design, four of a second (servos without lag), an idle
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


def _flights(group_of: bool) -> tuple[list, list]:
    """The fleet's airframes after its flight, and every airframe's bits after each stretch of it."""
    airframes = _fleet()
    group = CompiledGroup(airframes, log_steps=50) if group_of else None
    everyone = range(len(airframes))
    snapshots = []

    def fly(lanes, steps):
        _fly(group, airframes, lanes, steps)
        snapshots.append([_bits(af) for af in airframes])

    fly([0, 5, 8, 13], 37)  # these are ahead from now on: they leave packs first
    fly(everyone, 120)
    for k, af in enumerate(airframes):
        if k != 3:  # (it stays idle)
            MISSIONS[k % len(MISSIONS)](af)
    fly(everyone[::-1], 150)
    fly([1, 2, 4, 7, 9, 10, 11, 12, 14, 15], 23)
    x = plant_layout.STATE["X"]
    for k in (0, 7):  # thrown 40 m off its reference: the guidance waits for it (MAX_LEAD), the errors clamp
        airframes[k].plant._s.array[x] += 40_000.0
    for _ in range(20):
        fly(everyone, 25)
    return airframes, snapshots
def test_packed_lanes_fly_bit_for_bit_as_alone():
    grouped, together = _flights(True)
    alone, apart = _flights(False)
    for n, (a, b) in enumerate(zip(together, apart)):
        for k in range(len(grouped)):
            assert a[k] == b[k], f"airframe {k} after stretch {n}"
    assert grouped[3].guidance.mode == "idle"
    assert grouped[10].outputs()[2] == 0.0  # landed
    assert grouped[5].arrived and grouped[13].arrived  # within its acceptance radius, and at rest at its end


def _cruisers(group_of: bool) -> list:
    """Eight vehicles in two packs that cruise together: four arriving within their acceptance radius
    on the way and braking to rest, four sent far and thrown 40 m off their references (their
    guidance waits: MAX_LEAD); every airframe's bits every 10 steps."""
    airframes = []
    for k in range(8):
        vehicle = build_vehicle(TRUTH.override("sim", seed=20 + k), home=HOME, max_ahead=2)
        vehicle.take_off()
        airframes.append(vehicle.airframe)
    group = CompiledGroup(airframes, log_steps=0) if group_of else None
    everyone = range(len(airframes))
    _fly(group, airframes, everyone, 120)
    for k, af in enumerate(airframes):
        if k < 4:
            af.goto(9_000.0 + 500.0 * k, 4_000.0 - 700.0 * k, 3000.0, None, acceptance_mm=4000.0)
        else:
            angle = 2 * np.pi * k / 8
            af.goto(60_000.0 * np.cos(angle), 60_000.0 * np.sin(angle), 3000.0, None)
    snapshots = []
    for n in range(40):
        if n == 6:
            for af in airframes[4:]:
                af.plant._s.array[plant_layout.STATE["X"]] += 40_000.0
        _fly(group, airframes, everyone, 10)
        snapshots.append([_bits(af) for af in airframes])
    return snapshots


def test_cruising_packs_arrive_brake_and_wait_bit_for_bit_as_alone():
    together, apart = _cruisers(True), _cruisers(False)
    for n, (a, b) in enumerate(zip(together, apart)):
        for k in range(len(a)):
            assert a[k] == b[k], f"airframe {k} after {10 * (n + 1)} steps"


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


P, PC, L = len(plant_layout.STATE), len(plant_layout.CONST), len(law_layout.STATE)
GD, GDP = len(guidance_layout.GD), len(guidance_layout.GDP)
GUIDANCE_ROWS = GD + GDP + 3
"""hero_pack's rows before the plant's: the guidance (GD), its first piece (GDP), and three of flags."""
LANES = 4
_vp, _d, _i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int


def _kernel():
    lib = library()
    lib.hero_pack_law.restype, lib.hero_pack_law.argtypes = _i, [_vp, _vp]
    lib.hero_pack_plant.restype, lib.hero_pack_plant.argtypes = None, [_vp]
    lib.hero_pack_spread_gains.restype, lib.hero_pack_spread_gains.argtypes = None, [_vp, _vp]
    lib.hero_law_actuation_cs.restype = _i
    lib.hero_law_actuation_cs.argtypes = [_vp, _vp, _vp, _vp, _vp, _i, _d, _d]
    return lib


def _lane(plant_states, law_states):
    """A lane: its plant and law states, its reference as offsets from its state (in [-1, 1], times a
    scale: errors within the law's limits, around them, far beyond), its feedforward as offsets from
    the hover inputs, its servo lag; and whether it is calm (airborne, its servos near the hover
    inputs, small errors: no input clamped, so the integrals grow, up to their limits)."""
    return st.tuples(plant_states, law_states, st.lists(st.floats(-1.0, 1.0), min_size=11, max_size=11),
                     st.sampled_from([20.0, 2000.0, 1e5]),
                     st.lists(st.floats(-30.0, 30.0), min_size=5, max_size=5), st.sampled_from([1.0, 0.5, 0.3]),
                     st.booleans())


values = st.floats(-5e4, 5e4, allow_nan=False)
integrals = st.one_of(st.floats(-2500.0, 2500.0), st.floats(-450.0, 450.0),  # about the limits (2000 mm s, 400
                      st.sampled_from([1999.99, -1999.99, 1414.2, -1414.2, 399.99, -399.99]))  # steps s) and at them
plants = st.fixed_dictionaries({
    "X": values, "Y": values, "Z": st.one_of(st.floats(-5.0, 20.0), st.floats(0.0, 2e4)),
    "VX": st.floats(-8e3, 8e3), "VY": st.floats(-8e3, 8e3), "VZ": st.floats(-3e3, 3e3),
    "BX": st.floats(-300.0, 300.0), "BY": st.floats(-300.0, 300.0),
    "BZ": st.one_of(st.floats(-2048.0, 2048.0), st.floats(2040.0, 2048.0), st.floats(-2048.0, -2040.0)),
    "WZ": st.floats(-400.0, 400.0), "WR": st.floats(0.0, 2000.0), "UA0": values, "UA1": values,
    "UA2": values, "UA3": values, "UA4": values, "ON_GROUND": st.sampled_from([0.0, 1.0]),
    "WIND_X": st.floats(-5e3, 5e3), "WIND_Y": st.floats(-5e3, 5e3), "WIND_Z": st.floats(-1e3, 1e3)})
servos = st.one_of(st.floats(-100.0, 100.0), values)
laws = st.fixed_dictionaries({
    "SERVO0": servos, "SERVO1": servos, "SERVO2": servos, "SERVO3": servos, "SERVO4": servos,
    "INT_X": integrals, "INT_Y": integrals, "INT_Z": integrals, "INT_YAW": integrals,
    "CMD0": values, "CMD1": st.floats(-100.0, 100.0), "CMD2": st.floats(-100.0, 100.0), "CMD3": values,
    "CMD4": values})
_PLANT_CONSTANTS: dict = {}


def _plant_constants(alpha: float) -> np.ndarray:
    if alpha not in _PLANT_CONSTANTS:
        config = Config()
        _PLANT_CONSTANTS[alpha] = CompiledHelicopterModel(replace(config.model, servo_alpha=alpha),
                                                          config.period_s)._c.array.copy()
    return _PLANT_CONSTANTS[alpha]


def _slots(layout: dict, values: dict, count: int) -> np.ndarray:
    row = np.zeros(count)
    for name, v in values.items():
        row[layout[name]] = v
    return row


STEPS = 3
"""Steps each pack flies (a command near the last one: the cyclic's hold)."""


@settings(max_examples=300, deadline=None)
@given(law=st.sampled_from(["lqi", "lqr", "seed"]), lanes=st.lists(_lane(plants, laws), min_size=LANES,
                                                                      max_size=LANES))
def test_a_pack_steps_its_law_and_plant_as_each_lane_alone(law, lanes):
    """Errors beyond the limits, clamped and held inputs, integrals at their bounds, yaws that wrap,
    landings, servos with and without lag: each lane of a pack gets the scalar law's and plant's bits."""
    config = Config().override("sim", kernel="python").override("control", law=law)
    lc = CompiledLqrController(config.model, design_controller_cached(law).kappa, config.period_s,
                               config.control)._c.array
    lib = _kernel()
    gains = 2 * 4 * law_layout.MAX_STATES
    pack = np.zeros((GUIDANCE_ROWS + P + PC + L + 2 + gains) * LANES)  # hero_pack, each array [slot][lane]
    rows_of = np.cumsum([0, GUIDANCE_ROWS, P, PC, L, 2])
    guid, plant, plant_c, law_s, cs = (pack[a * LANES:b * LANES].reshape(b - a, LANES)
                                       for a, b in zip(rows_of[:-1], rows_of[1:]))
    lib.hero_pack_spread_gains(pack.ctypes.data, lc.ctypes.data)
    rows, refs, ffs, constants = [], [], [], []
    hover = np.array(config.model.hover_inputs, dtype=float)
    for j, (p, ls, offsets, scale, ff, alpha, calm) in enumerate(lanes):
        s, lrow = _slots(plant_layout.STATE, p, P), _slots(law_layout.STATE, ls, L)
        if calm:
            scale = 20.0
            ua, servo = plant_layout.STATE["UA0"], law_layout.STATE["SERVO0"]
            s[ua:ua + 5] = lrow[servo:servo + 5] = hover + np.array(ff) / 10
            s[plant_layout.STATE["ON_GROUND"]], s[plant_layout.STATE["Z"]] = 0.0, 5000.0
        plant[:, j], plant_c[:, j], law_s[:, j] = s, _plant_constants(alpha), lrow
        x0 = plant_layout.STATE["X"]
        refs.append(s[x0:x0 + 11] + scale * np.array(offsets))
        ffs.append(hover + ff)
        rows.append((s, lrow))
        constants.append(_plant_constants(alpha))
    ref0, ff0 = guidance_layout.GD["REF0"], guidance_layout.GD["FF0"]
    for j in range(LANES):
        guid[ref0:ref0 + 11, j], guid[ff0:ff0 + 5, j] = refs[j], ffs[j]
    cmd0, bz = law_layout.STATE["CMD0"], plant_layout.STATE["BZ"]
    for _ in range(STEPS):
        want_clamped = 0
        for j, (s, lrow) in enumerate(rows):
            sin_yaw, cos_yaw = sincos_steps(s[bz])
            if lib.hero_law_actuation_cs(lrow.ctypes.data, lc.ctypes.data, s[plant_layout.STATE["X"]:].ctypes.data,
                                         refs[j].ctypes.data, ffs[j].ctypes.data,
                                         int(s[plant_layout.STATE["ON_GROUND"]] == 0.0), cos_yaw, sin_yaw):
                want_clamped |= 1 << j
            lib.hero_plant_step(s.ctypes.data, constants[j].ctypes.data, lrow[cmd0:].ctypes.data)
            cs[::-1, j] = sincos_steps(plant[bz, j])  # (cos, sin)
        assert lib.hero_pack_law(pack.ctypes.data, lc.ctypes.data) == want_clamped
        lib.hero_pack_plant(pack.ctypes.data)
        for j, (s, lrow) in enumerate(rows):
            assert law_s[:, j].tobytes() == lrow.tobytes(), f"lane {j}'s law"
            assert plant[:, j].tobytes() == s.tobytes(), f"lane {j}'s plant"
