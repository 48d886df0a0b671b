"""Closed-loop flights: sitl-tools fly, the speed cap, determinism at any pace."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import make_vehicle
from sitl.runtime.clock import PacedClock
from sitl.runtime.config import Config
from sitl.runtime.script import Script
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation
from sitl.core.vehicle import Waypoint
from tools.fly import fly_pattern, path_distances


def test_figure_eight_at_1_m_s_tracks_within_30_cm():
    result = fly_pattern(Config(), pattern="figure8", speed_m_s=1.0)
    assert result.completed
    assert result.max_tracking_error_m <= 0.3
    assert 0 < result.mean_tracking_error_m < result.max_tracking_error_m
    assert result.flight_time_s == pytest.approx(24.6 / 1.0, rel=0.6)  # about the path length / speed


def test_figure_eight_at_2_m_s_completes_bounded():
    result = fly_pattern(Config(), pattern="figure8", speed_m_s=2.0)
    assert result.completed and result.max_tracking_error_m < 1.0


@pytest.mark.parametrize("kappa", ["table", "lin"])
def test_square_with_every_kappa_method(kappa):
    result = fly_pattern(Config().override("control", kappa=kappa), pattern="square", speed_m_s=1.0,
                         size_m=4.0)
    assert result.completed and result.max_tracking_error_m < 0.6


def test_the_primitive_model_flies_the_same_pattern():
    result = fly_pattern(Config().override("sim", model="primitive"), pattern="figure8", speed_m_s=1.0)
    assert result.completed and result.max_tracking_error_m < 0.5


@pytest.mark.parametrize("speed_mm_s", [1, 7, 1000, 2000, 2500, 10**6, 2**31 - 1])
def test_no_commanded_speed_makes_it_diverge(speed_mm_s):
    vehicle = make_vehicle()
    vehicle.take_off()
    vehicle.set_waypoint_speed(speed_mm_s)
    for target in [(15_000, 0), (15_000, 15_000), (0, 0)]:
        vehicle.push_waypoint(Waypoint(*target, 6000, 1000.0))
    worst_tilt = worst_speed = 0.0
    for _ in range(int(90 / 0.05)):
        vehicle.step()
        x, y, z, vx, vy, vz, Bx, By, *_ = vehicle.airframe.outputs()
        worst_tilt = max(worst_tilt, abs(Bx), abs(By))
        worst_speed = max(worst_speed, math.hypot(vx, vy))
        assert all(math.isfinite(v) for v in vehicle.airframe.outputs())
    cap = vehicle.guidance.speed_cap_mm_s
    assert worst_speed < 1.3 * cap
    assert worst_tilt < 4096 / 12  # under 30 degrees
    assert abs(z - 6000) < 1500


def test_path_distance_is_distance_to_the_polyline():
    path = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0]])
    pts = np.array([[5.0, 3, 0], [12, 5, 0], [-3, -4, 0], [10, 12, 0]])
    np.testing.assert_allclose(path_distances(pts, path), [3, 2, 5, 2])


class Trace(Participant):
    """Collects the airframe's outputs after every step."""

    def __init__(self):
        self.rows = []

    def after_step(self, sim, events):
        self.rows.append(sim.vehicle.airframe.outputs() + sim.vehicle.airframe.inputs())


def _scenario_run(clock_factory):
    config = Config().override("sim", seed=42).override("disturbance", gust_mm_s2=300.0, position_noise_mm=20.0)
    vehicle = make_vehicle(config=config)
    script = Script([
        (0.0, lambda v: v.take_off()),
        (1.0, lambda v: v.push_waypoint(Waypoint(2000, 1000, 3000, 300.0))),
        (6.0, lambda v: v.set_hover(True)),
        (7.0, lambda v: v.set_hover(False)),
    ])
    trace = Trace()
    noise = []

    class Sensed(Participant):
        def after_step(self, sim, events):
            noise.append(sim.vehicle.dsp_state().lat_e7)

    sim = Simulation(vehicle, clock_factory(config.period_s), [script, trace, Sensed()], duration_s=10.0)
    report = sim.run()
    return trace.rows, noise, report


def test_same_seed_same_flight_in_lockstep_and_paced_at_speedup_50():
    from sitl.runtime.clock import LockstepClock

    lock_rows, lock_noise, _ = _scenario_run(LockstepClock)
    paced_rows, paced_noise, report = _scenario_run(lambda p: PacedClock(p, 50.0))
    assert len(lock_rows) == len(paced_rows) == 200
    assert lock_rows == paced_rows and lock_noise == paced_noise
    other_rows, _, _ = _scenario_run(LockstepClock)
    assert other_rows == lock_rows
    assert len(set(r[0] for r in lock_rows)) > 50  # it really flew


@pytest.mark.timing
def test_the_paced_clock_keeps_the_pace():
    report = Simulation(make_vehicle(), PacedClock(0.05, 20.0), duration_s=4.0).run()
    assert report.steps == 80
    assert report.wall_s >= 4.0 / 20.0 - 0.01  # never ahead of its deadlines
    assert report.wall_s < 3 * 4.0 / 20.0  # and not far behind (wide: a loaded machine)


@pytest.mark.timing
def test_paced_clock_counts_missed_deadlines():
    class Slow(Participant):
        def after_step(self, sim, events):
            if sim.vehicle.steps == 5:
                import time
                time.sleep(0.05)  # a step that overruns: simulated load, not a wait

    vehicle = make_vehicle()
    report = Simulation(vehicle, PacedClock(0.05, 10.0), [Slow()], duration_s=1.0).run()
    assert report.missed_deadlines >= 1 and report.max_lateness_s > 0.005
    assert report.steps == 20


def test_sitl_tools_fly_prints_the_json_report():
    out = subprocess.run([sys.executable, "-m", "tools.cli", "fly", "--pattern", "line", "--size", "3",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    for key in ("max_tracking_error_m", "mean_tracking_error_m", "duration_s", "wall_s",
                "realtime_factor", "saturated_fraction"):
        assert isinstance(report[key], float) and report[key] >= 0
    assert report["completed"] is True and report["realtime_factor"] > 1
