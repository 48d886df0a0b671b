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
    assert result.flight_time_s == pytest.approx(37.7 / 1.0, rel=0.2)  # about the path length / speed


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
    assert (result.law, result.kappa) == ("none", "none")  # it moves without the [control] law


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
    cap = vehicle.envelope.cruise_speed_mm_s
    assert worst_speed < 1.1 * cap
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
    config = (Config().override("sim", seed=42).override("wind", speed_m_s=4.0, from_deg=200.0, turbulence="light")
              .override("sensors", gps_position_noise_mm=200.0, gps_drift_mm_s=20.0, gps_latency_ms=100.0))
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


# -- issue 11: the envelope flown, smooth inputs, honest metrics ------------------------------------

@pytest.mark.parametrize("speed_m_s", [0.5, 2.0, 5.0, 8.0])
def test_a_long_line_cruises_at_the_commanded_speed_up_to_the_envelope(speed_m_s):
    result = fly_pattern(Config(), pattern="line", size_m=100.0, speed_m_s=speed_m_s)
    assert result.completed
    assert result.cruise_speed_m_s >= 0.95 * speed_m_s
    assert result.max_tracking_error_m <= 0.2  # cross-track, from the end of the take-off


def test_a_speed_above_the_envelope_is_flown_at_the_cruise_speed_and_said():
    from sitl.core.events import SpeedClamped

    config = Config()
    cruise = config.envelope.cruise_speed_mm_s
    vehicle = make_vehicle(config=config)
    vehicle.take_off()
    vehicle.set_waypoint_speed(20_000)
    assert vehicle.waypoint_speed_mm_s == 20_000  # the port reads back what was written
    vehicle.step()
    clamps = [e for e in vehicle.take_events() if isinstance(e, SpeedClamped)]
    assert clamps == [SpeedClamped(clamps[0].time_ms, 20_000, cruise)]
    assert vehicle.airframe.speed_mm_s == cruise
    vehicle.step()
    assert not [e for e in vehicle.take_events() if isinstance(e, SpeedClamped)]  # said once
    vehicle.set_waypoint_speed(5000)
    vehicle.step()
    assert not [e for e in vehicle.take_events() if isinstance(e, SpeedClamped)]
    result = fly_pattern(config, pattern="line", size_m=100.0, speed_m_s=12.0)
    assert result.completed and result.commanded_speed_m_s == 12.0
    assert result.cruise_speed_m_s == pytest.approx(cruise / 1e3, rel=0.03)


def test_fly_warns_on_stderr_when_the_speed_is_clamped():
    out = subprocess.run([sys.executable, "-m", "tools.cli", "fly", "--pattern", "line", "--size", "20",
                          "--speed", "15", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "above the envelope's cruise speed 8 m/s" in out.stderr and "flown at 8 m/s" in out.stderr
    report = json.loads(out.stdout)
    assert report["commanded_speed_m_s"] == 15.0 and report["envelope_cruise_m_s"] == 8.0
    assert set(report["input_total_variation"]) == {"spc", "spx", "spy", "sph", "sth"}
    assert set(report["input_reversals_per_s"]) == {"spc", "spx", "spy", "sph", "sth"}
    assert report["heading"] == "path" and report["law"] == "lqi" and report["takeoff_max_error_m"] >= 0


def test_figure_eight_along_the_path_tracks_within_10_cm_with_smoother_cyclic_inputs():
    result = fly_pattern(Config(), pattern="figure8", speed_m_s=1.0, heading="path")
    assert result.completed and result.max_tracking_error_m <= 0.10 and result.saturated_fraction == 0.0
    truth = fly_pattern(Config().override("estimator", kind="truth"), pattern="figure8", speed_m_s=1.0)
    assert truth.completed and truth.max_tracking_error_m <= 0.10


def test_figure_eight_cyclic_total_variation_at_most_200_units_a_second():
    # issue 11's figure (before: 408, 364 units/s); measured 20, 18 on the Kalman estimate
    result = fly_pattern(Config(), pattern="figure8", speed_m_s=1.0, heading="path")
    assert result.input_total_variation["spx"] <= 200 and result.input_total_variation["spy"] <= 200


def test_figure_eight_cyclic_inputs_reverse_at_most_once_a_second_on_the_truth():
    # the command the reference and the law ask for (design flight, no sensor noise): measured 0.60, 0.71
    truth = fly_pattern(Config().override("estimator", kind="truth"), pattern="figure8", speed_m_s=1.0)
    assert truth.input_reversals_per_s["spx"] <= 1.0 and truth.input_reversals_per_s["spy"] <= 1.0


@pytest.mark.parametrize("seed", range(4))
def test_figure_eight_cyclic_inputs_reverse_at_most_once_a_second(seed):
    # issue 11's figure on the default flight, on the Kalman estimate [3-4/s]: measured 0.74, 0.76/s on
    # seed 0, at most 0.83 over seeds 0-3 (README: the smoothing, the calm air filter, the cyclic's hold)
    result = fly_pattern(Config().override("sim", seed=seed), pattern="figure8", speed_m_s=1.0, heading="path")
    assert result.input_reversals_per_s["spx"] <= 1.0 and result.input_reversals_per_s["spy"] <= 1.0


def test_figure_eight_at_2_m_s_within_25_cm_and_completes_up_to_the_envelope():
    assert fly_pattern(Config(), pattern="figure8", speed_m_s=2.0).max_tracking_error_m <= 0.25
    assert fly_pattern(Config(), pattern="figure8", speed_m_s=8.0).completed


def test_the_slow_square_follows_its_legs_without_cutting_corners():
    result = fly_pattern(Config(), pattern="square", speed_m_s=0.25)
    assert result.completed and result.mean_tracking_error_m <= 0.05


def test_heading_along_the_path_exercises_kappa_over_the_whole_turn():
    from tools import fly as fly_module

    yaws = []

    class Yaw(Participant):
        def after_step(self, sim, events):
            yaws.append(sim.vehicle.airframe.outputs()[8])

    fly_module.fly_pattern(Config(), pattern="figure8", heading="path", participants=[Yaw()])
    assert max(yaws) - min(yaws) > 0.9 * 4096  # nearly every heading flown
    yaws.clear()
    fly_module.fly_pattern(Config(), pattern="figure8", heading="fixed", participants=[Yaw()])
    assert max(abs(y) for y in yaws) < 4096 / 36  # within 10 degrees of North


@pytest.mark.parametrize("alpha", [0.1, 0.35, 1.0])
def test_every_accepted_servo_lag_flies_the_figure_eight(alpha):
    result = fly_pattern(Config().override("model", servo_alpha=alpha), pattern="figure8")
    assert result.completed and result.max_tracking_error_m < 0.2


def test_the_seed_law_is_one_switch_away():
    result = fly_pattern(Config().override("control", law="seed"), pattern="figure8")
    assert result.completed and result.law == "seed"


def test_a_servo_lag_refused_in_flight_changes_nothing():
    from sitl.core.tuning import get_tuning, set_tuning

    vehicle = make_vehicle(config=Config())
    with pytest.raises(ValueError, match="servo_alpha must be in"):
        set_tuning(vehicle, "servo_alpha", 1e-9)  # MAVLink's PARAM_SET HERO_SERVO_LAG path
    assert get_tuning(vehicle, "servo_alpha") == Config().model.servo_alpha
    assert set_tuning(vehicle, "cruise_speed_mm_s", 5000.0) == 5000.0
    assert get_tuning(vehicle, "speed_cap_mm_s") == 5000.0 and vehicle.airframe.guidance.envelope.cruise_speed_mm_s == 5000.0


def test_the_fly_figures_are_in_the_recording(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    from sitl.runtime.recording.reader import read_recording

    rrd = tmp_path / "line.rrd"
    out = subprocess.run([sys.executable, "-m", "tools.cli", "fly", "--pattern", "line", "--size", "10",
                          "--speed", "20", "--record", str(rrd), "--json"], capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    [(_, _, _, text)] = read_recording(rrd).events("fly")
    recorded = json.loads(text.removeprefix("fly: "))
    for key in ("max_tracking_error_m", "cruise_speed_m_s", "input_total_variation", "takeoff_max_error_m"):
        assert recorded[key] == report[key]
    clamps = [line for _, _, _, line in read_recording(rrd).events("vehicle") if "above the envelope" in line]
    assert clamps and clamps[0] == "speed 20 m/s above the envelope: flying 8 m/s"
