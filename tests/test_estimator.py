"""Sensors and the estimator in the loop: the controller flies on what the vehicle believes."""

import math

import numpy as np
import pytest

from model.estimator import EstimatorParams, KalmanEstimator, TruthEstimator, periodic_kalman_gains
from model.helicopter import HelicopterModel
from model.params import HelicopterParams
from model.sensors import GpsFault, SensorFaults, SensorParams, SensorSuite
from model.units import Home
from sitl.runtime.config import Config
from sitl.runtime.simulation import build_vehicle
from test_wind import hover_error_mm

T = 0.05
HOME = Home(37.4106, -6.0023)
QUIET = dict(gps_position_noise_mm=0.0, gps_velocity_noise_mm_s=0.0, attitude_noise_steps=0.0,
             rate_noise_steps_s=0.0, rotor_noise_rpm=0.0, height_noise_mm=0.0)


def moving_plant():
    heli = HelicopterModel(HelicopterParams(), T, z=5000.0)
    heli.vx, heli.vy = 1000.0, -500.0
    return heli


def test_gps_comes_at_its_rate_and_late_by_its_latency():
    sensors = SensorSuite(SensorParams(gps_rate_hz=5.0, gps_latency_ms=150.0, **QUIET), T, np.random.default_rng(0))
    plant = moving_plant()
    xs, arrivals = [], []
    for k in range(40):
        plant.step(HelicopterParams().hover_inputs)
        xs.append(plant.x)
        sensors.measure(plant)
        if sensors.gps_new:
            arrivals.append(k)
            assert sensors.gps[0] == pytest.approx(xs[k - 3])  # taken 3 periods (150 ms) ago
    assert arrivals == list(range(3, 40, 4))


def test_gps_faults_lost_frozen_noisy():
    sensors = SensorSuite(SensorParams(gps_rate_hz=5.0, gps_position_noise_mm=10.0), T, np.random.default_rng(0))
    plant = moving_plant()
    fixes = []
    for k in range(60):
        plant.step(HelicopterParams().hover_inputs)
        if k == 20:
            sensors.faults = SensorFaults(gps=GpsFault.LOST)
        if k == 32:
            sensors.faults = SensorFaults(gps=GpsFault.FROZEN)
        if k == 44:
            sensors.faults = SensorFaults(gps=GpsFault.NOISY)
        sensors.measure(plant)
        if sensors.gps_new:
            fixes.append((k, sensors.gps[0] - plant.x))
    ks = [k for k, _ in fixes]
    assert not [k for k in ks if 20 <= k < 32]  # lost: nothing comes
    frozen = [e for k, e in fixes if 32 <= k < 44]
    assert len(frozen) == 3 and frozen[1] < frozen[0] - 150  # the same fix while the vehicle moves on
    assert max(abs(e) for k, e in fixes if k >= 44) > 5 * max(abs(e) for k, e in fixes if k < 20)


def test_periodic_gains_match_the_scalar_riccati_solution():
    q, r = 4.0, 9.0
    (k,) = periodic_kalman_gains([[1.0]], [[q]], [([[1.0]], [[r]])])
    p_prior = (q + math.sqrt(q * q + 4 * q * r)) / 2  # P- = P + q with P = P- r / (P- + r)
    assert k[0, 0] == pytest.approx(p_prior / (p_prior + r))
    gains = periodic_kalman_gains([[1.0]], [[q]], [([[1.0]], [[r]]), None, None])
    assert gains[1] is None and gains[2] is None and gains[0][0, 0] > k[0, 0]  # rarer readings weigh more


def test_truth_keeps_the_plants_state():
    v = build_vehicle(Config().override("estimator", kind="truth"), home=HOME)
    assert isinstance(v.airframe.navigation, TruthEstimator)
    v.take_off()
    for _ in range(100):
        v.step()
        assert v.airframe.estimated_outputs() == v.airframe.outputs()


def test_the_kalman_estimate_stays_close_to_the_truth_in_flight():
    v = build_vehicle(Config().override("sim", seed=5), home=HOME)
    assert v.airframe.navigation.name == "kalman"  # (the Python filter or its compiled twin)
    v.take_off()
    errors = []
    for k in range(int(30 / T)):
        v.step()
        if k > 100:
            t, e = v.airframe.outputs(), v.airframe.estimated_outputs()
            errors.append([e[i] - t[i] for i in (0, 1, 2, 3, 4, 6, 7, 8, 12)])
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    gps = SensorParams()
    assert max(rms[:3]) < gps.gps_position_noise_mm  # mm: better than one GPS fix
    assert max(rms[3:5]) < gps.gps_velocity_noise_mm_s  # mm/s: better than the GPS velocity
    assert max(rms[5:8]) < 1.0 and rms[8] < 5.0  # steps, rpm


@pytest.mark.parametrize("rate_hz", [20.0, 10.0, 4.0])
def test_a_gps_correction_is_spread_over_the_steps_to_the_next_sample(rate_hz):
    """The same innovation moves the spread estimate by the textbook correction, in equal shares
    over the GPS period (one share at the sample, one on each step after it), and no further
    (what differs is the prediction from the velocity, corrected by shares too: millimetres)."""
    def estimates(spread):
        plant = moving_plant()
        sensors = SensorSuite(SensorParams(gps_rate_hz=rate_hz, **QUIET), T, np.random.default_rng(0))
        kalman = KalmanEstimator(HelicopterParams(), T, EstimatorParams(spread_gps=spread), sensors)
        kalman.attach(plant)
        kalman.model.x += 300.0  # an estimate 0.3 m off: the first GPS sample corrects it
        xs = []
        for _ in range(sensors.params.gps_every_steps(T)):
            u = HelicopterParams().hover_inputs
            plant.step(u)
            kalman.update(u)
            xs.append(kalman.model.x - plant.x)
        return xs, sensors.params.gps_every_steps(T)

    at_once, every = estimates(False)
    spread, _ = estimates(True)
    correction = 300.0 - at_once[0]  # what the textbook filter took off at the sample
    assert correction > 10.0
    assert spread[0] == pytest.approx(300.0 - correction / every, abs=1e-9)  # one share at the sample
    for k in range(every):
        assert spread[k] == pytest.approx(300.0 - correction * (k + 1) / every, abs=2.0)
    assert spread[-1] == pytest.approx(at_once[-1], abs=2.0)  # the whole correction, by the next sample


def test_gps_noise_of_half_a_metre_at_5_hz_reaches_the_controller_and_hover_holds_within_half_a_metre():
    noisy = Config().override("sensors", gps_position_noise_mm=500.0, gps_rate_hz=5.0)
    assert hover_error_mm(noisy) <= 500.0
    assert hover_error_mm(noisy) != hover_error_mm(Config())  # the controller sees the noise now


def test_a_late_gps_is_compared_with_the_estimate_of_its_time():
    late = Config().override("sensors", gps_latency_ms=200.0, gps_position_noise_mm=100.0)
    assert hover_error_mm(late) <= 200.0


def test_without_gps_the_estimate_drifts_slowly():
    v = build_vehicle(Config(), home=HOME)
    v.take_off()
    while not v.flying:
        v.step()
    v.airframe.set_faults(v.airframe.plant.faults, SensorFaults(gps=GpsFault.LOST))
    for _ in range(int(10 / T)):
        v.step()
    t, e = v.airframe.outputs(), v.airframe.estimated_outputs()
    # dead reckoning on the model for 10 s: the velocity error at the loss (tens of mm/s) integrates
    assert math.hypot(t[0] - e[0], t[1] - e[1]) < 2500.0
    assert abs(t[2] - e[2]) < 100.0  # the altimeter still holds the height


def test_a_retuned_servo_lag_reaches_the_on_board_model():
    v = build_vehicle(Config(), home=HOME)
    v.retune(servo_alpha=0.8)
    assert v.airframe.navigation.model.params.servo_alpha == v.airframe.plant.params.servo_alpha == 0.8


def _calm_fraction(config, seconds=40.0, after_s=10.0):
    """The share of the steps, ``after_s`` into a hover, on which the filter flies its calm air gains."""
    v = build_vehicle(config, home=HOME)
    v.take_off()
    calm = []
    for k in range(int(seconds / T)):
        v.step()
        if k * T >= after_s:
            calm.append(v.airframe.navigation.calm)
    return sum(calm) / len(calm)


def test_in_calm_air_the_filter_turns_to_its_calm_gains_and_back_to_the_defaults_when_the_air_moves():
    assert _calm_fraction(Config()) == 1.0
    turbulent = Config().override("wind", speed_m_s=5.0, from_deg=270.0, turbulence="moderate")
    assert _calm_fraction(turbulent) < 0.05
    assert _calm_fraction(Config().override("estimator", adaptive=False)) == 0.0
    noisy_gps = Config().override("sensors", gps_position_noise_mm=30.0)  # its noise is its own: still calm
    assert _calm_fraction(noisy_gps) == 1.0
