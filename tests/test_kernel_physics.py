"""The compiled physics (model/kernel/physics.py) against its Python twins, bit for bit.

Each component is shadowed during real flights (the figure-eight with the default
configuration -- Kalman estimator, sensors on -- and a windy, turbulent, gusty one with
failures injected and a retune): every call the flight makes to a Python plant, control
law, sensor suite, estimator or wind field is made to its compiled twin too, on the same
inputs, and every value of their states is compared bit for bit (struct-packed doubles,
so even the sign of a zero counts). The plant and the law are handed the Python object's
state before each call (the estimator moves its on-board model between steps); the
sensors, the estimator and the wind run alongside from construction on, each on a copy
of the Python twin's generator. Then whole airframes flown with the compiled twins fly
the same flights as the Python ones.
"""

from __future__ import annotations

import copy
import math
import struct
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import design_controller_cached
from model.kernel.build import KernelUnavailable

try:
    from model.kernel import physics
    physics.library()
except KernelUnavailable as exc:  # no C compiler here: the Python path is all there is
    pytest.skip(f"compiled kernel unavailable: {exc}", allow_module_level=True)

import model.controller as controller_module
import model.estimator as estimator_module
import model.helicopter as helicopter_module
import model.sensors as sensors_module
import model.wind as wind_module
from model.kappa import ExactKappa
from model.kernel import estimator_layout, plant_layout, sensors_layout, wind_layout
from model.kernel.physics import (CompiledHelicopterModel, CompiledKalmanEstimator, CompiledLqrController,
                                  CompiledSensorSuite, CompiledWindField)
from model.params import INPUT_NAMES, HelicopterParams
from model.wind import Gust, WindField, WindParams
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.runtime.config import Config
from sitl.runtime.participant import Participant, Role
from tools.fly import fly_pattern


def bits(values) -> bytes:
    """The doubles of ``values`` as bytes: equal bytes are the same numbers, signs of zeros included."""
    values = [float(v) for v in values]
    return struct.pack(f"{len(values)}d", *values)


def plant_values(m) -> tuple:
    return (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.Bx, m.By, m.Bz, m.Wz, m.Wr, m.Wx, m.Wy, *m.u_applied,
            m.on_ground, m.touchdown_mm_s, *m.wind_mm_s)


def load_plant(twin: CompiledHelicopterModel, m) -> None:
    """Give ``twin`` every value of the Python model ``m`` (and its parameters and faults)."""
    if twin.params is not m.params:
        twin.set_params(m.params)
    v = twin._s.view
    names = ("X", "Y", "Z", "VX", "VY", "VZ", "BX", "BY", "BZ", "WZ", "WR", "WX", "WY")
    for name, value in zip(names, (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.Bx, m.By, m.Bz, m.Wz, m.Wr, m.Wx, m.Wy)):
        v[plant_layout.STATE[name]] = value
    twin.u_applied = m.u_applied
    twin.on_ground = m.on_ground
    twin.touchdown_mm_s = m.touchdown_mm_s
    twin.wind_mm_s = m.wind_mm_s
    if twin.faults is not m.faults:
        twin.faults = m.faults


def sensor_values(s) -> tuple:
    return (s.gps_new, *s.gps, s.attitude_ok, *s.attitude, *s.rates, s.rotor_ok, s.rotor_rpm, s.height_mm,
            s.on_ground)


class Shadows:
    """Patches the Python classes so every call is repeated on a compiled twin and compared."""

    def __init__(self, monkeypatch) -> None:
        self.twins: dict[int, tuple[object, object]] = {}
        self.calls = {"plant": 0, "law": 0, "reset": 0, "sensors": 0, "estimator": 0, "wind": 0}
        self.seen = {"faulted": 0, "touchdown": 0, "gps_new": 0, "saturated": 0, "gusts": 0, "turbulent": 0}
        self._patch(monkeypatch)

    def twin(self, obj):
        entry = self.twins.get(id(obj))
        return None if entry is None else entry[1]

    def _keep(self, obj, twin) -> None:
        self.twins[id(obj)] = (obj, twin)  # obj kept alive: its id is not reused

    def _patch(self, mp) -> None:
        shadows = self
        HM, LQR = helicopter_module.HelicopterModel, controller_module.LqrController
        SS, KE, WF = sensors_module.SensorSuite, estimator_module.KalmanEstimator, wind_module.WindField
        plant_step, law_init, law_act, law_reset = HM.step, LQR.__init__, LQR.actuation, LQR.reset_on_ground
        ss_init, ss_measure = SS.__init__, SS.measure
        ke_init, ke_attach, ke_update, ke_faults, ke_params = KE.__init__, KE.attach, KE.update, KE.set_faults, \
            KE.set_params
        wf_init, wf_set, wf_gust, wf_clear, wf_sample = WF.__init__, WF.set, WF.add_gust, WF.clear, WF.sample

        def step(self, u):
            twin = shadows.twin(self)
            if twin is None:
                twin = CompiledHelicopterModel(self.params, self.period_s)
                shadows._keep(self, twin)
            load_plant(twin, self)
            plant_step(self, u)
            twin.step(u)
            assert bits(plant_values(twin)) == bits(plant_values(self)), (u, plant_values(self), plant_values(twin))
            shadows.calls["plant"] += 1
            shadows.seen["faulted"] += self.faults is not helicopter_module.NO_ACTUATOR_FAULTS
            shadows.seen["touchdown"] += self.touchdown_mm_s != 0.0

        def init(self, params, kappa, period_s, control=None, servos=None):
            law_init(self, params, kappa, period_s, control, servos)
            if isinstance(kappa, ExactKappa):
                shadows._keep(self, CompiledLqrController(params, kappa, period_s, control, servos))

        def sync(self, twin):
            twin.servos, twin.integrals = self.servos, self.integrals

        def actuation(self, state, reference, feedforward=None, integrate=True):
            twin = shadows.twin(self)
            sync(self, twin)
            out = law_act(self, state, reference, feedforward, integrate)
            got = twin.actuation(state, reference, feedforward, integrate)
            assert got == out and all(type(v) is int for v in got), (out, got)
            assert twin.saturated == self.saturated
            assert bits([*twin.servos, *twin.integrals]) == bits([*self.servos, *self.integrals])
            shadows.calls["law"] += 1
            shadows.seen["saturated"] += self.saturated
            return out

        def reset_on_ground(self, command):
            twin = shadows.twin(self)
            sync(self, twin)
            law_reset(self, command)
            twin.reset_on_ground(command)
            assert bits([*twin.servos, *twin.integrals]) == bits([*self.servos, *self.integrals])
            shadows.calls["reset"] += 1

        def ss_init_(self, params, period_s, rng):
            ss_init(self, params, period_s, rng)
            shadows._keep(self, (CompiledSensorSuite(params, period_s, copy.deepcopy(rng)),
                                 CompiledHelicopterModel(HelicopterParams(), period_s)))

        def measure(self, plant):
            twin, scratch = shadows.twin(self)
            twin.faults = self.faults
            load_plant(scratch, plant)
            ss_measure(self, plant)
            twin.measure(scratch)
            assert bits(sensor_values(twin)) == bits(sensor_values(self))
            k = sensors_layout.STATE["DRIFT0"]
            assert bits(twin._s.view[k:k + 3]) == bits(self._drift)
            shadows.calls["sensors"] += 1
            shadows.seen["gps_new"] += self.gps_new

        def ke_init_(self, heli, period_s, params, sensors):
            ke_init(self, heli, period_s, params, sensors)
            if isinstance(sensors, CompiledSensorSuite):  # the compiled twin computing its gains
                return
            suite = CompiledSensorSuite(sensors.params, sensors.period_s, copy.deepcopy(sensors._rng))
            shadows._keep(self, (CompiledKalmanEstimator(heli, period_s, params, suite), None))

        def attach(self, plant):
            ke_attach(self, plant)
            twin, _ = shadows.twin(self)
            scratch = CompiledHelicopterModel(plant.params, plant.period_s)
            load_plant(scratch, plant)
            twin.attach(scratch)
            shadows._keep(self, (twin, scratch))

        def update(self, command):
            twin, scratch = shadows.twin(self)
            load_plant(scratch, self.plant)
            ke_update(self, command)
            twin.update(command)
            assert bits(plant_values(twin.model)) == bits(plant_values(self.model))
            assert bits(twin.disturbance) == bits(self.disturbance)
            assert twin._s.view[estimator_layout.STATE["SINCE"]] == self._since_gps
            assert bits(sensor_values(twin.sensors)) == bits(sensor_values(self.sensors))
            assert twin.state() == self.state() and twin.outputs() == self.outputs()
            assert twin.wind_estimate_mm_s() == self.wind_estimate_mm_s()
            shadows.calls["estimator"] += 1

        def set_faults(self, faults):
            ke_faults(self, faults)
            shadows.twin(self)[0].set_faults(faults)

        def set_params(self, heli):
            ke_params(self, heli)
            shadows.twin(self)[0].set_params(heli)

        def wf_init_(self, params, period_s, rng):
            twin = CompiledWindField(params, period_s, copy.deepcopy(rng))
            wf_init(self, params, period_s, rng)
            shadows._keep(self, twin)

        def wf_set_(self, params):
            wf_set(self, params)
            twin = shadows.twin(self)
            if twin is not None:
                twin.set(params)

        def wf_gust_(self, gust):
            wf_gust(self, gust)
            shadows.twin(self).add_gust(gust)

        def wf_clear_(self):
            wf_clear(self)
            shadows.twin(self).clear()

        def sample(self, time_s, z_mm, vx_mm_s, vy_mm_s):
            twin = shadows.twin(self)
            out = wf_sample(self, time_s, z_mm, vx_mm_s, vy_mm_s)
            got = twin.sample(time_s, z_mm, vx_mm_s, vy_mm_s)
            assert bits(got) == bits(out), (time_s, out, got)
            assert bits(twin.turbulence_mm_s) == bits(self.turbulence_mm_s)
            assert twin.gusts == self.gusts and twin.quiet == self.quiet
            shadows.calls["wind"] += 1
            shadows.seen["gusts"] += bool(self.gusts)
            shadows.seen["turbulent"] += self._turbulent
            return out

        for cls, name, fn in ((HM, "step", step), (LQR, "__init__", init), (LQR, "actuation", actuation),
                              (LQR, "reset_on_ground", reset_on_ground), (SS, "__init__", ss_init_),
                              (SS, "measure", measure), (KE, "__init__", ke_init_), (KE, "attach", attach),
                              (KE, "update", update), (KE, "set_faults", set_faults), (KE, "set_params", set_params),
                              (WF, "__init__", wf_init_), (WF, "set", wf_set_), (WF, "add_gust", wf_gust_),
                              (WF, "clear", wf_clear_), (WF, "sample", sample)):
            mp.setattr(cls, name, fn)


class Timeline(Participant):
    """Does ``actions[step](vehicle)`` before that step (by the vehicle's step count); stops at a crash."""

    name = "timeline"
    role = Role.TRANSPORT

    def __init__(self, actions) -> None:
        self.actions = dict(actions)

    def before_step(self, sim) -> None:
        action = self.actions.get(sim.vehicle.steps)
        if action is not None:
            action(sim.vehicle)

    def after_step(self, sim, events) -> None:
        if sim.vehicle.crashed:  # the flight is over: the pilot's next waypoint would be refused
            sim.stop("crashed")


class Track(Participant):
    """Keeps every step's truth, estimate and inputs."""

    name = "track"
    role = Role.TRANSPORT

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.kinds: tuple = ()

    def start(self, sim) -> None:
        af = sim.vehicle.airframe
        self.kinds = (type(af.plant), type(af.controller), type(af.navigation),
                      type(getattr(af.navigation, "sensors", None)), type(sim.vehicle.wind))

    def after_step(self, sim, events) -> None:
        af = sim.vehicle.airframe
        self.rows.append((*af.outputs(), *af.estimated_outputs(), *af.inputs(), *sim.vehicle.wind_mm_s))


def windy_config() -> Config:
    return (Config().override("sim", kernel="python").override("wind", speed_m_s=5.0, from_deg=270.0, turbulence="moderate")
            .override("sensors", gps_latency_ms=100.0, gps_drift_mm_s=5.0))


def failure_timeline():
    gps, servo = FailureUnit.GPS, FailureUnit.SERVO
    return {
        300: lambda v: v.add_gust(Gust(start_s=v.steps * 0.05 + 0.5, amplitude_m_s=3.0, duration_s=2.0,
                                       from_deg=90.0, up_m_s=0.5)),
        400: lambda v: v.inject_failure(Failure(gps, FailureType.NOISY)),
        440: lambda v: v.inject_failure(Failure(gps, FailureType.OFF)),
        480: lambda v: v.inject_failure(Failure(gps, FailureType.STUCK)),
        520: lambda v: v.clear_failure(gps),
        560: lambda v: v.inject_failure(Failure(servo, FailureType.SLOW, 5)),
        600: lambda v: v.clear_failure(servo, 5),
        610: lambda v: v.inject_failure(Failure(servo, FailureType.SLOW, 2)),
        614: lambda v: v.clear_failure(servo, 2),
        620: lambda v: v.inject_failure(Failure(servo, FailureType.STUCK, 3)),
        626: lambda v: v.clear_failure(servo, 3),
        630: lambda v: v.inject_failure(Failure(FailureUnit.ROTOR_SPEED_SENSOR)),
        640: lambda v: v.clear_failure(FailureUnit.ROTOR_SPEED_SENSOR),
        645: lambda v: v.inject_failure(Failure(FailureUnit.ATTITUDE_SENSOR)),
        648: lambda v: v.clear_failure(FailureUnit.ATTITUDE_SENSOR),
        650: lambda v: v.retune(servo_alpha=0.4),
        655: lambda v: v.change_wind(WindParams(speed_m_s=3.0, from_deg=45.0, turbulence="custom", sigma_m_s=1.0,
                                                length_m=50.0)),
        660: lambda v: v.inject_failure(Failure(FailureUnit.TAIL_ROTOR)),
        666: lambda v: v.clear_failure(FailureUnit.TAIL_ROTOR),
        672: lambda v: v.inject_failure(Failure(FailureUnit.ENGINE)),
    }


def test_default_figure8_every_call_agrees(monkeypatch):
    shadows = Shadows(monkeypatch)
    result = fly_pattern(Config().override("sim", kernel="python"), pattern="figure8", speed_m_s=1.0)
    assert result.completed
    calls = shadows.calls
    assert calls["plant"] > 2 * 500 and calls["law"] > 500 and calls["estimator"] > 500
    assert calls["sensors"] == calls["estimator"]
    assert shadows.seen["gps_new"] > 50


def test_windy_flight_with_failures_every_call_agrees(monkeypatch):
    shadows = Shadows(monkeypatch)
    fly_pattern(windy_config(), pattern="figure8", speed_m_s=1.0, timeout_s=60.0,
                participants=[Timeline(failure_timeline())])
    seen = shadows.seen
    # the flight ends 10 s after its failsafe landing (tools.fly LANDED_LINGER_S): 924 steps
    assert shadows.calls["wind"] > 800 and seen["turbulent"] > 800 and seen["gusts"] > 10
    assert seen["faulted"] > 100 and seen["touchdown"] >= 1 and seen["saturated"] > 0
    assert shadows.calls["reset"] > 100  # landed after the engine failed: the controller follows the servos


def compiled_flight(config, **kwargs) -> np.ndarray:
    """The flight in the compiled airframe (``[sim] kernel = "compiled"``: plant, law, estimator,
    sensors and wind compiled, stepped by hero_airframe_step)."""
    rows, kinds = flight(config.override("sim", kernel="compiled"), **kwargs)
    navigation = ((CompiledKalmanEstimator, CompiledSensorSuite) if config.estimator.kind == "kalman"
                  else (estimator_module.TruthEstimator, type(None)))
    assert kinds == (CompiledHelicopterModel, CompiledLqrController, *navigation, CompiledWindField)
    return rows


def flight(config, *, timeline=None, **kwargs) -> tuple[np.ndarray, tuple]:
    """The flight's rows (truth, estimate, inputs, air) and the kinds of its airframe's parts."""
    track = Track()
    participants = [track] + ([Timeline(timeline)] if timeline else [])
    fly_pattern(config, pattern="figure8", speed_m_s=1.0, participants=participants, **kwargs)
    return np.array(track.rows), track.kinds


def other_law(law: str, alpha: float) -> Config:
    """A law of another design size (seed 11, lqr 16 states), flown on the truth."""
    return Config().override("sim", kernel="python").override("control", law=law).override("model", servo_alpha=alpha).override("estimator",
                                                                                                kind="truth")


@pytest.mark.parametrize("law, alpha", [("seed", 1.0), ("lqr", 0.5)])
def test_other_laws_every_call_agrees(monkeypatch, law, alpha):
    shadows = Shadows(monkeypatch)
    assert fly_pattern(other_law(law, alpha), pattern="figure8", speed_m_s=1.0).completed
    assert shadows.calls["law"] > 500 and shadows.calls["estimator"] == 0


@pytest.mark.parametrize("case", ["default", "windy-failures", "seed-truth"])
def test_compiled_airframe_flies_the_python_flight(case):
    windy = case == "windy-failures"
    config = {"default": Config().override("sim", kernel="python"), "windy-failures": windy_config(), "seed-truth": other_law("seed", 1.0)}[case]
    kwargs = {"timeline": failure_timeline(), "timeout_s": 60.0} if windy else {}
    python, _ = flight(config, **kwargs)
    compiled = compiled_flight(config, **kwargs)
    assert compiled.shape == python.shape and len(python) > 900
    assert np.abs(compiled - python).max() <= 1e-6  # mm (and mm/s, steps, rpm)
    assert compiled.tobytes() == python.tobytes()  # in fact bit for bit


def test_compiled_objects_live_in_given_rows():
    """A batch's N x COUNT arrays: each object works in its own row, in place."""
    p = HelicopterParams()
    rows = np.zeros((3, len(plant_layout.STATE)))
    consts = np.zeros(len(plant_layout.CONST))
    plants = [CompiledHelicopterModel(p, 0.05, z=1000.0 * (i + 1), state=rows[i], constants=consts) for i in range(3)]
    alone = helicopter_module.HelicopterModel(p, 0.05, z=2000.0)
    for _ in range(50):
        for m in plants:
            m.step((700, 10, -10, 360, 500))
        alone.step((700, 10, -10, 360, 500))
    assert bits(plant_values(plants[1])) == bits(plant_values(alone))
    assert rows[1, plant_layout.STATE["Z"]] == alone.z
    with pytest.raises(ValueError, match="C-contiguous float64"):
        CompiledHelicopterModel(p, 0.05, state=rows[:, 0])


def test_constructors_match_the_python():
    p = HelicopterParams()
    for kw in ({}, {"z": 1500.0, "yaw_steps": 3000.0, "rotor_rpm": 900.0, "inputs": (700.0, 1.0, 2.0, 350.0, 400.0)}):
        assert bits(plant_values(CompiledHelicopterModel(p, 0.05, **kw))) == \
            bits(plant_values(helicopter_module.HelicopterModel(p, 0.05, **kw)))


def test_the_noise_block_is_the_generator_sequence():
    """standard_normal fills sequentially: rows drawn in any blocks are the same deviates."""
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    whole = a.standard_normal((256, 12))
    parts = np.vstack([b.standard_normal((k, 12)) for k in (5, 1, 100, 150)])
    assert whole.tobytes() == parts.tobytes()


def test_a_full_gust_list_is_refused():
    wind = CompiledWindField(WindParams(), 0.05, np.random.default_rng(0))
    for k in range(wind_layout.GUSTS):
        wind.add_gust(Gust(start_s=k, amplitude_m_s=1.0, duration_s=1.0))
    with pytest.raises(ValueError, match="gusts at once"):
        wind.add_gust(Gust(start_s=9.0, amplitude_m_s=1.0, duration_s=1.0))


def test_latency_beyond_the_compiled_queues_is_unavailable():
    params = sensors_module.SensorParams(gps_latency_ms=1000.0)
    with pytest.raises(KernelUnavailable, match="samples in flight"):
        CompiledSensorSuite(params, 0.05, np.random.default_rng(0))


finite = st.floats(-1e7, 1e7, allow_nan=False, allow_subnormal=True)


@settings(max_examples=300, deadline=None)
@given(level=st.sampled_from(["light", "moderate", "severe", "custom"]), speed=st.floats(0, 30),
       from_deg=st.floats(-360, 360), z=st.floats(-100, 400_000), seed=st.integers(0, 2**32 - 1))
def test_wind_samples_agree_at_any_height_and_level(level, speed, from_deg, z, seed):
    custom = {"sigma_m_s": 2.0, "length_m": 80.0} if level == "custom" else {}
    params = WindParams(speed_m_s=speed, from_deg=from_deg, turbulence=level, **custom)
    python = WindField(params, 0.05, np.random.default_rng(seed))
    wind = CompiledWindField(params, 0.05, np.random.default_rng(seed))
    for k in range(40):
        height = z + 37.0 * k
        assert bits(wind.sample(k * 0.05, height, 100.0 * k, -50.0)) == \
            bits(python.sample(k * 0.05, height, 100.0 * k, -50.0))


def test_hypot_agrees_on_many_random_pairs():
    rng = np.random.default_rng(3)
    pairs = np.concatenate([rng.normal(0, 1, (20000, 2)) * 10.0 ** rng.integers(-300, 300, (20000, 1)),
                            rng.uniform(-5000, 5000, (20000, 2))])
    hypot = physics.library().hero_hypot
    assert all(hypot(a, b) == math.hypot(a, b) for a, b in pairs.tolist())


def test_a_tabulated_kappa_stays_in_python():
    from model.kappa import build_gain_table, make_kappa, weights
    config = Config().override("sim", kernel="python")
    table = build_gain_table(config.model, config.period_s, *weights(config.control), step=256)
    kappa = make_kappa(config.model, config.period_s, replace(config.control, kappa="table"), table)
    with pytest.raises(KernelUnavailable, match="ExactKappa only"):
        CompiledLqrController(config.model, kappa, config.period_s, config.control)


errors = st.floats(-1e5, 1e5, allow_nan=False)


def assert_same_actuation(python, compiled, state, reference, ff, *integrate) -> None:
    """One actuation of both laws: the same command, saturation, and bits of the servos and integrals."""
    out = python.actuation(state, reference, ff, *integrate)
    assert compiled.actuation(state, reference, ff, *integrate) == out
    assert compiled.saturated == python.saturated
    assert bits([*compiled.servos, *compiled.integrals]) == bits([*python.servos, *python.integrals])


@settings(max_examples=400, deadline=None)
@given(law=st.sampled_from(["lqi", "lqr", "seed"]), state=st.lists(errors, min_size=11, max_size=11),
       reference=st.lists(errors, min_size=11, max_size=11), yaw=st.floats(-2048.0, 2048.0),
       ryaw=st.floats(-2048.0, 2048.0), ff=st.lists(st.floats(-2000, 2000), min_size=5, max_size=5),
       integrals=st.lists(st.floats(-5e4, 5e4), min_size=4, max_size=4), integrate=st.booleans())
def test_law_agrees_on_any_errors(law, state, reference, yaw, ryaw, ff, integrals, integrate):
    """Errors beyond the limits, any yaw (the short way round), integrals at their bounds, clamping."""
    config = Config().override("sim", kernel="python").override("control", law=law)
    python = design_controller_cached(law)
    compiled = CompiledLqrController(config.model, python.kappa, config.period_s, config.control)
    state[8], reference[8] = yaw, ryaw
    for _ in range(3):
        python.integrals, compiled.integrals = list(integrals), list(integrals)
        assert_same_actuation(python, compiled, state, reference, ff, integrate)
        compiled.servos = python.servos
        integrals = python.integrals


@settings(max_examples=100, deadline=None)
@given(state=st.lists(errors, min_size=11, max_size=11), reference=st.lists(errors, min_size=11, max_size=11),
       ff=st.lists(st.floats(-2000, 2000), min_size=5, max_size=5), infinite=st.sampled_from([None, 5, 9]),
       sign=st.sampled_from([1.0, -1.0]))
def test_law_with_left_out_gains_agrees_even_on_an_infinite_error(state, reference, ff, infinite, sign):
    """A design whose four side-by-side inputs do not all keep the same columns (the designs of the
    laws do): a left-out gain's term is masked, so an infinite error in a column its input leaves out
    (vz, wz) leaves that input as the Python computes it, while the inputs that keep it clamp."""
    config = Config().override("sim", kernel="python").override("control", law="lqi")
    kappa = copy.copy(design_controller_cached("lqi").kappa)
    kappa.K0 = kappa.K0.copy()
    kappa.K0[0, 5] = kappa.K0[3, 9] = kappa.K0[4, 12] = 0.0  # spc leaves out vz, sph wz, sth a servo's lag
    python = controller_module.LqrController(config.model, kappa, config.period_s, config.control)
    compiled = CompiledLqrController(config.model, kappa, config.period_s, config.control)
    if infinite is not None:
        state[infinite] = sign * math.inf
    for _ in range(3):
        assert_same_actuation(python, compiled, state, reference, ff)


@settings(max_examples=100, deadline=None)
@given(state=st.lists(errors, min_size=11, max_size=11), reference=st.lists(errors, min_size=11, max_size=11),
       ff=st.lists(st.floats(-4e9, 4e9), min_size=5, max_size=5))
def test_law_with_bounds_beyond_2_30_agrees(state, reference, ff):
    """Inputs of 2^30 and more (bounds that wide) round as the Python does: the compiled law rounds
    the four side-by-side inputs in 32-bit integers only while all of them are below 2^30."""
    config = Config().override("sim", kernel="python").override("control", law="lqi")
    wide = {f"{name}_{end}": sign * 1e10 for name in INPUT_NAMES
            for end, sign in (("min", -1.0), ("max", 1.0))}
    params = replace(config.model, **wide)
    kappa = design_controller_cached("lqi").kappa
    python = controller_module.LqrController(params, kappa, config.period_s, config.control)
    compiled = CompiledLqrController(params, kappa, config.period_s, config.control)
    for _ in range(3):
        assert_same_actuation(python, compiled, state, reference, ff)


def assert_same_estimate_after(plant, scratch, python, compiled, u) -> None:
    """``plant`` stepped with ``u`` (``scratch``, the compiled estimator's plant, given its values) and
    both estimators updated: the same bits of the on-board model, the disturbance and the sensors."""
    plant.step(u)
    load_plant(scratch, plant)
    python.update(u)
    compiled.update(u)
    assert bits(plant_values(compiled.model)) == bits(plant_values(python.model))
    assert bits(compiled.disturbance) == bits(python.disturbance)
    assert bits(sensor_values(compiled.sensors)) == bits(sensor_values(python.sensors))


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from([1.0, 4.0, 10.0, 20.0]), latency=st.sampled_from([0.0, 50.0, 150.0]),
       drift=st.sampled_from([0.0, 3.0]), z0=st.sampled_from([0.0, 2000.0]), seed=st.integers(0, 2**32 - 1),
       faults=st.lists(st.tuples(st.sampled_from(list(sensors_module.GpsFault)), st.booleans(), st.booleans()),
                       min_size=4, max_size=4), spread=st.booleans())
def test_sensors_and_estimator_agree_for_any_sensor_set(rate, latency, drift, z0, seed, faults, spread):
    params = sensors_module.SensorParams(gps_rate_hz=rate, gps_latency_ms=latency, gps_drift_mm_s=drift)
    heli, T = HelicopterParams(), 0.05
    plant, scratch = helicopter_module.HelicopterModel(heli, T, z=z0), CompiledHelicopterModel(heli, T)
    estimate = estimator_module.EstimatorParams(spread_gps=spread)
    python = estimator_module.KalmanEstimator(heli, T, estimate,
                                              sensors_module.SensorSuite(params, T, np.random.default_rng(seed)))
    compiled = CompiledKalmanEstimator(heli, T, estimate, CompiledSensorSuite(params, T, np.random.default_rng(seed)))
    load_plant(scratch, plant)
    python.attach(plant)
    compiled.attach(scratch)
    for k in range(200):
        if k % 50 == 0:
            f = sensors_module.SensorFaults(*faults[k // 50])
            python.set_faults(f)
            compiled.set_faults(f)
        u = (760 + k % 7, (k % 11) - 5, 3 - k % 5, 360 + k % 3, 650)
        assert_same_estimate_after(plant, scratch, python, compiled, u)


@pytest.mark.parametrize("yaw0", [2040.0, -2040.0])
def test_the_estimate_agrees_across_the_yaw_wrap(yaw0):
    """The on-board model's yaw on the other side of +-W360 / 2 from the plant's, and both carried
    across it (the estimator's remainder taken, not only its short cut within the half-turn): the
    same bits as the Python, step after step."""
    heli, T = HelicopterParams(), 0.05
    plant, scratch = helicopter_module.HelicopterModel(heli, T, z=5000.0, yaw_steps=yaw0), CompiledHelicopterModel(heli, T)
    params, estimate = sensors_module.SensorParams(), estimator_module.EstimatorParams()
    python = estimator_module.KalmanEstimator(heli, T, estimate,
                                              sensors_module.SensorSuite(params, T, np.random.default_rng(7)))
    compiled = CompiledKalmanEstimator(heli, T, estimate, CompiledSensorSuite(params, T, np.random.default_rng(7)))
    load_plant(scratch, plant)
    python.attach(plant)
    compiled.attach(scratch)
    python.model.Bz = -math.copysign(2044.0, yaw0)  # 12 steps away, the long way round in numbers
    load_plant(compiled.model, python.model)
    sides = set()
    for _ in range(100):
        u = (760, 0, 0, 420 if yaw0 > 0 else 300, 650)  # spinning on across the wrap
        assert_same_estimate_after(plant, scratch, python, compiled, u)
        sides.add(python.model.Bz > 0)
    assert sides == {True, False}, "the estimate's yaw did not cross the wrap"
