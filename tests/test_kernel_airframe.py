"""The compiled airframe (model.kernel.airframe) flies what the Python airframe flies, bit for bit."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import asdict, replace

import pytest

from conftest import HOME, make_config
from model.kernel.airframe import CompiledMarvinAirframe
from model.kernel.build import FLAGS
from model.marvin import MarvinAirframe
from model.wind import Gust
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.runtime.config import ConfigError
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import build_vehicle
from tools.fly import fly_pattern, fly_patterns, plan_pattern

MACHINE = ("wall_s", "realtime_factor")


def _figures(result) -> dict:
    out = asdict(result)
    for key in MACHINE:
        out.pop(key)
    return out


class Scripted(Participant):
    """Changes the vehicle at given steps (failures, clears, gusts, wind), saying when."""

    def __init__(self, actions) -> None:
        self.actions = dict(actions)

    def before_step(self, sim) -> None:
        action = self.actions.pop(sim.vehicle.steps, None)
        if action is not None and not sim.vehicle.crashed:  # a crashed vehicle refuses everything
            action(sim.vehicle)

    def attention_step(self, sim) -> float:
        return min(self.actions, default=math.inf)


def _script():
    from model.wind import WindParams

    return [Scripted({
        120: lambda v: v.inject_failure(Failure(FailureUnit.GPS, FailureType.NOISY)),
        200: lambda v: v.add_gust(Gust(start_s=v.time_s + 0.5, amplitude_m_s=4.0, duration_s=2.0, from_deg=45.0)),
        260: lambda v: v.inject_failure(Failure(FailureUnit.SERVO, FailureType.SLOW, instance=3)),
        330: lambda v: v.change_wind(WindParams(speed_m_s=3.0, from_deg=10.0, turbulence="light")),
        470: lambda v: v.clear_failures(),
    })]


@pytest.mark.parametrize("estimator", ["kalman", "truth"])
@pytest.mark.parametrize("law", ["lqi", "lqr", "seed"])
def test_the_figure_eight_flies_the_same_in_c_and_in_python(estimator, law):
    config = make_config().override("estimator", kind=estimator).override("control", law=law)
    if law == "seed":
        config = config.override("model", servo_alpha=0.5)
    compiled = fly_pattern(config)
    python = fly_pattern(config.override("sim", kernel="python"))
    assert compiled.completed
    assert _figures(compiled) == _figures(python)


@pytest.mark.skipif("-mavx2" not in FLAGS, reason="this machine builds one kernel: its processor has no AVX2")
@pytest.mark.parametrize("law", ["lqi", "lqr"])
def test_the_avx2_kernel_and_the_baseline_kernel_fly_the_same_bits(tmp_path, law):
    """``-mavx2`` changes the vector width of the law's sums (build.py), not one result: a windy,
    turbulent flight with the Kalman filter, built both ways in two caches."""
    (tmp_path / "wind.toml").write_text('[wind]\nspeed_m_s = 5.0\nfrom_deg = 200.0\nturbulence = "moderate"\n')
    flights = []
    for isa in ("", "baseline"):
        env = {**os.environ, "HERO_SITL_KERNEL_ISA": isa, "HERO_SITL_KERNEL_CACHE": str(tmp_path / f"kernel-{isa}")}
        out = subprocess.run([sys.executable, "-m", "tools.cli", "fly", "--json", "--law", law, "--config",
                              str(tmp_path / "wind.toml"), "--speed", "2"],
                             capture_output=True, text=True, timeout=120, env=env)
        assert out.returncode == 0, out.stderr
        report = json.loads(out.stdout)
        assert report["completed"], report
        flights.append({k: v for k, v in report.items() if k not in ("wall_s", "realtime_factor")})
    builds = [sorted(p.name for p in (tmp_path / f"kernel-{isa}").glob("kernel-*.so")) for isa in ("", "baseline")]
    assert len(builds[0]) == len(builds[1]) == 1 and builds[0] != builds[1]  # two builds (the flags are the version)
    assert flights[0] == flights[1]


def test_a_plant_error_flies_the_plant_alone_and_the_same_in_c_and_in_python():
    """[plant] scales the flown helicopter's constants; the law, the Kalman filter's model and the
    guidance keep [model]'s (the design is the nominal one), in C as in Python; a retune keeps it."""
    from model.params import PlantError

    error = PlantError(k1=0.92, E3=1.08, E4x=1.1, E7=0.95)
    config = make_config().override_as("test", "plant", k1=0.92, E3=1.08, E4x=1.1, E7=0.95)
    nominal = build_vehicle(make_config(), home=HOME)
    for kernel in ("auto", "python"):
        vehicle = build_vehicle(config.override("sim", kernel=kernel), home=HOME)
        af = vehicle.airframe
        assert af.plant.params == error.applied(config.model) != config.model and af.params == config.model
        assert af.controller.kappa.gain(0.0).tolist() == nominal.airframe.controller.kappa.gain(0.0).tolist()
        af.retune(config.guidance, 0.6)  # a new servo lag: redesigned on [model], flown with the error
        assert af.plant.params == error.applied(replace(config.model, servo_alpha=0.6))
    compiled = fly_pattern(config)
    python = fly_pattern(config.override("sim", kernel="python"))
    assert compiled.completed and _figures(compiled) == _figures(python)
    assert _figures(compiled) != _figures(fly_pattern(make_config()))  # the error is flown


def test_wind_gusts_failures_and_a_wind_change_fly_the_same_in_c_and_in_python():
    config = make_config().override("wind", speed_m_s=5.0, from_deg=200.0, turbulence="moderate")
    compiled = fly_pattern(config, participants=_script())
    python = fly_pattern(config.override("sim", kernel="python"), participants=_script())
    assert _figures(compiled) == _figures(python)


def test_the_states_agree_step_by_step_through_take_off_flight_and_landing():
    config = make_config().override("wind", speed_m_s=4.0, turbulence="light")
    a = build_vehicle(config, home=HOME)
    b = build_vehicle(config.override("sim", kernel="python"), home=HOME)
    assert isinstance(a.airframe, CompiledMarvinAirframe) and type(b.airframe) is MarvinAirframe
    for v in (a, b):
        v.take_off()
    from sitl.core.vehicle import Waypoint

    for k in range(900):
        if k == 200:
            for v in (a, b):
                v.push_waypoint(Waypoint(3000.0, -2000.0, 4000.0, 512.0))
        if k == 600:
            for v in (a, b):
                v.land()
        a.step()
        b.step()
        assert a.airframe.outputs() == b.airframe.outputs(), k
        assert a.airframe.estimated_outputs() == b.airframe.estimated_outputs(), k
        assert tuple(a.airframe.inputs()) == tuple(b.airframe.inputs()), k
        assert a.airframe.reference() == b.airframe.reference(), k
        assert a.wind_mm_s == b.wind_mm_s, k
        assert [type(e).__name__ for e in a.take_events()] == [type(e).__name__ for e in b.take_events()], k
    assert a.phase is b.phase


def test_flights_flown_together_in_one_compiled_group_fly_as_alone():
    configs = [make_config(seed=s).override("wind", speed_m_s=float(s), turbulence="moderate") for s in range(4)]
    together = fly_patterns([plan_pattern(c) for c in configs])
    alone = [fly_pattern(c.override("sim", kernel="python")) for c in configs]
    assert [_figures(r) for r in together] == [_figures(r) for r in alone]


def test_what_the_kernel_cannot_hold_falls_back_to_python_or_is_refused_when_asked_for():
    table = make_config().override("control", kappa="lin")
    assert type(build_vehicle(table, home=HOME).airframe) is MarvinAirframe
    with pytest.raises(ConfigError, match="kernel"):
        build_vehicle(table.override("sim", kernel="compiled"), home=HOME)
    with pytest.raises(ValueError, match="kernel must be one of"):
        make_config(kernel="fortran")
