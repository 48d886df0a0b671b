"""The compiled guidance (``model/kernel/guidance.c``, CompiledGuidance) flies as model.guidance does, bit for bit.

Real flights are flown with the Python guidance, each call it gets (orders,
attribute changes, reference steps with the state they are given) recorded;
the recording is then replayed into a fresh TwoPhaseGuidance and a fresh
CompiledGuidance, and after every call the returned reference, the
feedforward and every public attribute must have the same bits. A
hypothesis test does the same with random orders and random states.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import model.marvin
from model.guidance import REFERENCE_STAGES, TwoPhaseGuidance
from model.kernel.build import KernelUnavailable, load_library
from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.core.vehicle import Waypoint
from sitl.runtime.config import Config
from sitl.runtime.participant import Participant
from sitl.runtime.script import Script
from sitl.runtime.simulation import Simulation, build_vehicle
from tools.fly import fly_pattern

from conftest import HOME

try:
    load_library()
except KernelUnavailable as exc:  # no C compiler here: the Python guidance is what flies
    pytest.skip(f"compiled kernel unavailable: {exc}", allow_module_level=True)

from model.kernel.guidance import CompiledGuidance, GuidanceCapacityError, piece_capacity, state_size  # noqa: E402
from model.kernel.guidance_layout import GD, GDF  # noqa: E402

PERIOD_S = 0.05


class RecordingGuidance(TwoPhaseGuidance):
    """The Python guidance, logging every call from outside with its arguments (and each reference it returns)."""

    def __init__(self, *args) -> None:
        self.__dict__["trace"] = [("init", args)]
        self.__dict__["_inside"] = True
        super().__init__(*args)
        self.__dict__["_inside"] = False

    def __setattr__(self, name, value) -> None:
        if not self._inside and name in ("speed_mm_s", "params", "envelope"):
            self.trace.append(("set", name, value))
        super().__setattr__(name, value)

    @contextmanager
    def _call(self, entry):
        if self._inside:
            yield
            return
        self.trace.append(entry)
        self.__dict__["_inside"] = True
        try:
            yield
        finally:
            self.__dict__["_inside"] = False

    def idle(self):
        with self._call(("idle",)):
            super().idle()

    def hold(self, state):
        with self._call(("hold", tuple(state))):
            super().hold(state)

    def vertical(self, state, z_mm):
        with self._call(("vertical", tuple(state), z_mm)):
            super().vertical(state, z_mm)

    def goto(self, state, x_mm, y_mm, z_mm, heading_steps, acceptance_mm=None, ahead=()):
        ahead = tuple(ahead)
        with self._call(("goto", tuple(state), x_mm, y_mm, z_mm, heading_steps, acceptance_mm, ahead)):
            super().goto(state, x_mm, y_mm, z_mm, heading_steps, acceptance_mm, ahead)

    def set_ahead(self, ahead):
        ahead = tuple(ahead)
        with self._call(("set_ahead", ahead)):
            super().set_ahead(ahead)

    def reference(self, state):
        ref = super().reference(state)
        if not self._inside:
            self.trace.append(("reference", tuple(state), ref))
        return ref


@contextmanager
def recorded_guidance():
    """Every MarvinAirframe built inside flies a RecordingGuidance; yields the list of their traces."""
    traces = []

    class Recording(RecordingGuidance):
        def __init__(self, *args):
            super().__init__(*args)
            traces.append(self.trace)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(model.marvin, "TwoPhaseGuidance", Recording)
        yield traces


def _bits(value):
    """``value`` with every number as the hex of its float: equal iff bit for bit the same."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value).hex()
    return tuple(_bits(v) for v in value)


def observe(g) -> tuple:
    """Everything public a caller of the guidance reads."""
    return (g.mode, g.phase, g.arrived, g.speed_mm_s, g.target, g.acceptance_mm, tuple(g.feedforward),
            g.rx, g.ry, g.rvx, g.rvy)


def apply(g, entry):
    """One recorded call on guidance ``g``; the reference it returns, else None."""
    kind, *args = entry
    if kind == "reference":
        return g.reference(args[0])
    if kind == "set":
        setattr(g, args[0], args[1])
    else:
        getattr(g, kind)(*args)
    return None


def replay(trace, **compiled):
    """Replay ``trace`` into a fresh Python and compiled guidance, asserting the same bits after each call.

    The Python replay must also return what the flight got (the trace holds
    every input). Returns the (mode, phase) of every reference step compared.
    """
    kind, args = trace[0]
    assert kind == "init"
    py = TwoPhaseGuidance(*args)
    c = CompiledGuidance(*args, **compiled)
    assert _bits(observe(c)) == _bits(observe(py))
    steps = []
    for k, entry in enumerate(trace[1:], 1):
        ref_py, ref_c = apply(py, entry), apply(c, entry)
        if entry[0] == "reference":
            assert ref_py == entry[2], f"call {k}: the Python replay left the flight"
            assert type(ref_c) is tuple
            if _bits(ref_c) != _bits(ref_py):
                diff = max(abs(a - b) for a, b in zip(ref_c, ref_py))
                pytest.fail(f"call {k} ({entry[0]}): reference differs by up to {diff:g}\n{ref_c}\n{ref_py}")
            steps.append((py.mode, py.phase))
        assert _bits(observe(c)) == _bits(observe(py)), f"call {k} ({entry[0]})"
    return steps


def _kinds(trace) -> set[str]:
    return {entry[0] if entry[0] != "set" else f"set {entry[1]}" for entry in trace}


# -- flights ----------------------------------------------------------------------------

class Retune(Participant):
    """Changes the envelope and the guidance parameters in flight at given times."""

    def __init__(self, schedule) -> None:
        self.schedule = sorted(schedule, key=lambda item: item[0])

    def before_step(self, sim) -> None:
        while self.schedule and sim.vehicle.time_s >= self.schedule[0][0]:
            _, change = self.schedule.pop(0)
            sim.vehicle.retune(**change)


FLIGHTS = {
    "figure8 1 m/s": dict(pattern="figure8", speed_m_s=1.0),
    "figure8 5 m/s, fixed heading": dict(pattern="figure8", speed_m_s=5.0, heading="fixed"),
    "square 0.25 m/s": dict(pattern="square", speed_m_s=0.25, size_m=4.0),
    "square 2 m/s": dict(pattern="square", speed_m_s=2.0),
    "line 60 m at 8 m/s": dict(pattern="line", speed_m_s=8.0, size_m=60.0),
}


@pytest.mark.parametrize("name", sorted(FLIGHTS))
def test_patterns_fly_the_same_bits(name):
    with recorded_guidance() as traces:
        result = fly_pattern(Config().override("sim", kernel="python"), **FLIGHTS[name])
    assert result.completed
    (trace,) = traces
    assert {"vertical", "goto", "reference"} <= _kinds(trace)
    assert {("vertical", 1), ("hold", 0), ("goto", 2)} <= set(replay(trace))


def test_retuned_in_flight_at_changing_speeds_the_same_bits():
    speeds = [1000.0, 3000.0, 500.0, 6000.0, 2000.0]
    waypoints = [Waypoint(x, y, 3000.0, None, speed_mm_s=speeds[k % len(speeds)])
                 for k, (x, y) in enumerate([(3000, 0), (6000, 600), (9000, 2000), (11000, 4500), (11000, 8000),
                                             (6000, 8000), (3000, 7000), (0, 4000), (0, 0)])]
    retune = Retune([
        (12.0, dict(envelope=replace(EnvelopeParams(), lateral_accel_mm_s2=800.0, jerk_mm_s3=2500.0))),
        (20.0, dict(guidance=replace(GuidanceParams(), corner_deviation_mm=120.0, max_lead_mm=900.0))),
        (28.0, dict(envelope=replace(EnvelopeParams(), cruise_speed_mm_s=2500.0, yaw_rate_steps_s=200.0))),
    ])
    with recorded_guidance() as traces:
        result = fly_pattern(Config().override("sim", kernel="python"), pattern="mission", waypoints=waypoints, participants=[retune])
    assert result.completed and not retune.schedule
    (trace,) = traces
    assert {"set params", "set envelope", "set speed_mm_s", "set_ahead"} <= _kinds(trace)
    replay(trace)


def _two_phase_mission() -> Script:
    """Take-off (with a hover in the climb), legs that change altitude and heading (phase 1 first), a hover
    in motion, a chain flowed through and cleared, acceptance radii, speed changes, a stuck servo, a landing."""
    def push(*wps):
        return lambda v: [v.push_waypoint(w) for w in wps]

    def fail(v):
        v.inject_failure(Failure(FailureUnit.SERVO, FailureType.STUCK, 2))

    return Script([
        (0.0, lambda v: v.take_off()),
        (1.0, lambda v: v.set_hover(True)),  # a hold during the climb, then the climb again
        (2.0, lambda v: v.set_hover(False)),
        (8.0, push(Waypoint(4000, 0, 5000, 1024.0), Waypoint(4000, 4000, 5000, -2000.0, acceptance_mm=800.0))),
        (23.0, lambda v: v.set_waypoint_speed(3000)),
        (23.0, push(*[Waypoint(4000 + 2500 * k, 4000 + 300 * (k % 2), 5000, None) for k in (1, 2)])),
        (24.0, lambda v: v.set_hover(True)),
        (25.0, lambda v: v.set_hover(False)),
        *[(27.9 + 0.4 * k, push(Waypoint(4000 + 2500 * k, 4000 + 300 * (k % 2), 5000, None))) for k in range(3, 8)],
        (32.0, lambda v: v.clear_waypoints()),
        (34.0, push(Waypoint(0, 0, 2500, 2047.0, speed_mm_s=1500.0), Waypoint(-3000, 2000, 2500, None),
                    Waypoint(-3000, 2000, 4000, None))),
        (35.0, fail),
        (37.0, lambda v: v.clear_failures()),
        (73.0, lambda v: v.land()),
    ])


def test_take_off_two_phase_legs_hover_clear_failure_and_landing_the_same_bits():
    config = (Config().override("sim", kernel="python").override("sim", seed=7).override("wind", speed_m_s=4.0, from_deg=120.0,
                                                          turbulence="moderate"))
    with recorded_guidance() as traces:
        vehicle = build_vehicle(config, home=HOME)
        script = _two_phase_mission()
        Simulation(vehicle, None, [script], duration_s=98.0).run()
    assert not script.refusals and script.done
    (trace,) = traces
    assert {"vertical", "hold", "goto", "set_ahead", "set speed_mm_s", "reference"} <= _kinds(trace)
    assert any(e[0] == "goto" and e[6] is not None for e in trace)  # an acceptance radius
    assert any(e[0] == "goto" and e[5] is None for e in trace)  # a waypoint that keeps the yaw
    assert {("vertical", 1), ("hold", 0), ("goto", 1), ("goto", 2), ("idle", 0)} <= set(replay(trace))


class Rows(Participant):
    """The airframe's outputs, inputs and reference after every step."""

    def __init__(self) -> None:
        self.rows = []

    def after_step(self, sim, events) -> None:
        af = sim.vehicle.airframe
        self.rows.append(af.outputs() + af.inputs() + af.reference())


def test_the_airframe_flying_the_compiled_guidance_flies_the_same_flight():
    flights = []
    for guidance in (TwoPhaseGuidance, CompiledGuidance):
        rows = Rows()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(model.marvin, "TwoPhaseGuidance", guidance)
            result = fly_pattern(Config().override("sim", kernel="python"), pattern="figure8", speed_m_s=2.0, participants=[rows])
        assert result.completed
        flights.append((_bits(rows.rows), result.max_tracking_error_m, result.mean_tracking_error_m))
    assert flights[0] == flights[1]


def test_a_guidance_over_rows_of_a_batch_array_flies_alone():
    with recorded_guidance() as traces:
        fly_pattern(Config().override("sim", kernel="python"), pattern="square", speed_m_s=2.0, size_m=4.0)
        fly_pattern(Config().override("sim", kernel="python"), pattern="figure8", speed_m_s=2.0, size_m=4.0)
    size = state_size(piece_capacity(16))
    batch = np.full((3, size + 5), 7.0)  # rows longer than needed: the tail must stay untouched
    for row, trace in zip(batch, traces):
        replay(trace, state=row[:size])
    assert np.all(batch[:, size:] == 7.0) and np.all(batch[2] == 7.0)


# -- random orders and states -------------------------------------------------------------

offset = st.one_of(st.just(0.0), st.floats(-1.0, 1.0), st.floats(-1500.0, 1500.0), st.floats(-8000.0, 8000.0))
climb = st.sampled_from([0.0, 0.0, 0.0, 100.0, -250.0, 400.0, 2000.0, -1500.0])
heading = st.one_of(st.none(), st.just("same"), st.floats(-2047.0, 2048.0, allow_nan=False))
step = st.tuples(offset, offset, climb, heading)  # a waypoint relative to the one before
order = st.one_of(
    st.tuples(st.just("goto"), st.lists(step, min_size=1, max_size=6), st.one_of(st.none(), st.floats(100.0, 3000.0))),
    st.tuples(st.just("next")),  # on to the first waypoint ahead, as the vehicle's logic flows on
    st.tuples(st.just("extend"), st.lists(step, min_size=1, max_size=3)),
    st.tuples(st.just("other chain"), st.lists(step, max_size=7)),
    st.tuples(st.just("hold")),
    st.tuples(st.just("vertical"), st.floats(0.0, 8000.0)),
    st.tuples(st.just("idle")),
    st.tuples(st.just("speed"), st.floats(100.0, 12_000.0)),
    st.tuples(st.just("params"), st.floats(1.0, 200.0), st.floats(200.0, 3000.0)),
    st.tuples(st.just("envelope"), st.floats(500.0, 9000.0), st.floats(300.0, 4900.0), st.floats(100.0, 600.0)),
)
vehicle = st.tuples(st.floats(-2500.0, 2500.0), st.floats(-2500.0, 2500.0), st.floats(-1500.0, 1500.0),
                    st.floats(-600.0, 600.0), st.booleans())  # off the reference by up to this; or stuck


def _chain(start, steps) -> list:
    """Waypoints (x, y, z, heading or None) from ``start`` by the relative ``steps``."""
    out, (x, y, z, h) = [], start
    for dx, dy, dz, dh in steps:
        x, y, z = x + dx, y + dy, max(0.0, z + dz)
        h = h if dh == "same" else dh
        out.append((x, y, z, h))
    return out


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(order, st.integers(0, 150), vehicle), min_size=1, max_size=12), st.randoms())
def test_random_orders_and_states_give_the_same_bits(script, rnd):
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    py, c = TwoPhaseGuidance(*args), CompiledGuidance(*args, max_ahead=64)
    state = [0.0] * 11
    chain = []
    for (kind, *values), steps, (dx, dy, dz, dyaw, stuck) in script:
        orders = []
        if kind == "goto":
            wps = _chain(py.target, values[0])
            orders.append(("goto", tuple(state), *wps[0], values[1], wps[1:]))
            chain = wps[1:]
        elif kind == "next" and chain:
            orders.append(("goto", tuple(state), *chain[0], None, chain[1:]))
            chain = chain[1:]
        elif kind == "extend":
            chain = chain + _chain(chain[-1] if chain else py.target, values[0])
            orders.append(("set_ahead", chain))
        elif kind == "other chain":
            chain = _chain(py.target, values[0])
            orders.append(("set_ahead", chain))
        elif kind in ("hold", "vertical", "idle"):
            orders.append((kind, *([tuple(state)] if kind != "idle" else []), *values))
        elif kind == "speed":
            orders.append(("set", "speed_mm_s", values[0]))
        elif kind == "params":
            orders.append(("set", "params", replace(py.params, corner_deviation_mm=values[0], max_lead_mm=values[1])))
        elif kind == "envelope":
            orders.append(("set", "envelope", replace(py.envelope, cruise_speed_mm_s=values[0],
                                                      lateral_accel_mm_s2=values[1], yaw_rate_steps_s=values[2])))
        for entry in orders:
            apply(py, entry)
            apply(c, entry)
            assert _bits(observe(c)) == _bits(observe(py))
        for _ in range(steps):
            ref = py.reference(tuple(state))
            assert _bits(c.reference(tuple(state))) == _bits(ref)
            assert _bits(observe(c)) == _bits(observe(py))
            if not stuck:  # the vehicle near its reference, off by a random amount
                state = list(ref)
                state[0] += dx * rnd.random()
                state[1] += dy * rnd.random()
                state[2] += dz * rnd.random()
                state[8] = math.remainder(ref[8] + dyaw * rnd.random(), 4096)


def test_a_chain_changed_behind_the_references_back_keeps_the_plan_in_both():
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    state = (0.0, 0.0, 3000.0) + (0.0,) * 8
    chain = [(3000.0, 200.0, 3000.0, None), (6000.0, 0.0, 3000.0, 100.0)]
    trace = [("init", args), ("hold", state), ("goto", state, 0.0, 3000.0, 3000.0, None, None, chain)]
    trace += [("reference", state, None)] * 20
    trace += [("set_ahead", [chain[0], (6000.0, 0.0, 3000.0, None), (9000.0, 0.0, 3000.0, None)])]  # other heading
    trace += [("set_ahead", chain[:1])]  # shorter than what is planned
    trace += [("set_ahead", chain + [(9000.0, 0.0, 3000.0, None)])]  # the same chain, one more
    py, c = TwoPhaseGuidance(*args), CompiledGuidance(*args)
    for entry in trace[1:]:
        assert _bits(apply(c, entry)) == _bits(apply(py, entry))
        assert _bits(observe(c)) == _bits(observe(py))
    assert [v for _, v in py._plan] == [(0.0, 3000.0, 3000.0, None)] + chain + [(9000.0, 0.0, 3000.0, None)]
    for _ in range(600):
        assert _bits(c.reference(state)) == _bits(py.reference(state))


def test_a_vehicle_on_the_max_lead_bound_is_judged_as_python_squares():
    """Within 1e-12 of the safety net's bound the C squares with libm's pow, as Python's ``**`` does."""
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    lead = GuidanceParams().max_lead_mm
    py, c = TwoPhaseGuidance(*args), CompiledGuidance(*args)
    state = (0.0, 0.0, 3000.0) + (0.0,) * 8
    for g in (py, c):
        g.hold(state)
        g.goto(state, 30_000.0, 10_000.0, 3000.0, None)
    beyond = set()
    for k in range(600):
        ref = py.reference(state)
        assert _bits(c.reference(state)) == _bits(ref)
        e = (k % 9 - 4) * 1.1e-16  # a few ulps either side of the bound
        state = (ref[0] - lead * (1 + e) * 0.6, ref[1] - lead * (1 + e) * 0.8) + ref[2:]
        beyond.add((ref[0] - state[0]) ** 2 + (ref[1] - state[1]) ** 2 > lead ** 2)
    assert beyond == {True, False}


def test_stage_yaws_set_by_hand_are_smoothed_as_python_smooths_them():
    """The yaw's smoothing on both sides of the bound that lets guidance.c skip its per-stage range
    tests (the yaws within half a turn of each other, inside +-W360/2), NaN stages included."""
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    nan = math.nan
    cases = [  # (the yaw coming in, the stages' yaws)
        (0.0, [1200.0 - 400.0 * k for k in range(8)]),  # wider than half a turn, no stage wraps: tested
        (0.0, [2048.0, 0.0] * 4),  # half a turn apart, on +W360/2: untested
        (-2048.0, [0.0, -2048.0] * 4),  # on -W360/2
        (0.0, [2048.0, 0.0] * 3 + [2048.0, -1.0]),  # just wider: tested, no stage wraps
        (0.0, [1000.0, -1300.0] + [0.0] * 6),  # the second stage wraps
        (-2000.0, [2000.0, 100.0, 100.0, nan, 100.0, 100.0, 100.0, 100.0]),  # the first wraps, a NaN after it
        (0.0, [100.0, 2000.0, nan, -2000.0, 100.0, 2000.0, 100.0, 100.0]),  # a NaN stage, wide apart after it
        (0.0, [nan, 2000.0, -2000.0] + [0.0] * 5),  # NaN first
    ]
    stage = [GD["SMOOTH0"] + k * len(GDF) + GDF["YAW"] for k in range(REFERENCE_STAGES)]
    for yaw, yaws in cases:
        state = (0.0, 0.0, 3000.0) + (0.0,) * 5 + (yaw, 0.0, 0.0)
        py, c = TwoPhaseGuidance(*args), CompiledGuidance(*args)
        for g in (py, c):
            g.hold(state)
        for k, y in enumerate(yaws):
            py._yaw_smooth[k][0] = c.state[stage[k]] = y
        for _ in range(3):
            assert _bits(c.reference(state)) == _bits(py.reference(state)), (yaw, yaws)
            assert _bits(c.state[stage]) == _bits([f[0] for f in py._yaw_smooth]), (yaw, yaws)
            assert _bits(observe(c)) == _bits(observe(py))


# -- capacity and availability ----------------------------------------------------------------

def test_an_order_beyond_the_ring_changes_nothing_and_says_so():
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    g = CompiledGuidance(*args, max_ahead=1)
    state = (0.0, 0.0, 3000.0) + (0.0,) * 8
    g.hold(state)
    g.goto(state, 1000.0, 0.0, 3000.0, None, None, [(2000.0, 500.0, 3000.0, None)])
    before = g.state.copy()
    # the planned waypoint first, then eleven more
    long_chain = [(2000.0 + 1000.0 * k, 500.0 * ((k + 1) % 2), 3000.0, None) for k in range(12)]
    with pytest.raises(GuidanceCapacityError, match=r"would need \d+ pieces, its ring holds 10"):
        g.set_ahead(long_chain)
    with pytest.raises(GuidanceCapacityError, match="max_ahead=1"):
        g.goto(state, -5000.0, 0.0, 3000.0, None, None, long_chain)
    assert np.array_equal(g.state, before, equal_nan=True)  # (None headings are NaN)
    py = TwoPhaseGuidance(*args)
    py.hold(state)
    py.goto(state, 1000.0, 0.0, 3000.0, None, None, [(2000.0, 500.0, 3000.0, None)])
    for _ in range(200):  # and it flies on as before
        assert _bits(g.reference(state)) == _bits(py.reference(state))


def test_a_state_array_too_small_is_refused():
    args = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    with pytest.raises(ValueError, match="at least"):
        CompiledGuidance(*args, max_ahead=4, state=np.zeros(state_size(piece_capacity(4)) - 1))


def test_the_kernel_switched_off_raises_kernel_unavailable(monkeypatch):
    monkeypatch.setenv("HERO_SITL_KERNEL", "python")
    with pytest.raises(KernelUnavailable):
        CompiledGuidance(GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())

