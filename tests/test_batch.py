"""The batch engine flies the same flights as the single-vehicle path (``sitl-tools fly``): every
vehicle's whole trajectory within 1e-6 m of its single twin's, and the same fly metrics."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.core.batch import BatchFlight
from sitl.runtime.config import Config
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import random_streams
from tools.fly import fly_pattern
from tools.patterns import pattern_points

TOLERANCE_MM = 1e-3  # 1e-6 m


class Trace(Participant):
    name = "trace"

    def __init__(self):
        self.outputs = []

    def after_step(self, sim, events):
        self.outputs.append(sim.vehicle.airframe.outputs())


def _configs(count, seed, gust=(0.0, 0.0), alpha=None):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        c = Config().override("sim", seed=int(rng.integers(0, 2**31)))
        m = c.model
        scaled = {n: getattr(m, n) * rng.uniform(0.9, 1.1) for n in ("k1", "k2", "k3", "k4", "E1", "E2", "E3", "E6",
                                                                     "E7", "E8", "E9", "E10")}
        if alpha is not None:
            scaled["servo_alpha"] = alpha
        c = c.override("model", **scaled)
        out.append(c.override("disturbance", gust_mm_s2=float(rng.uniform(*gust))))
    return out


def _fly_both(configs, pattern, speed_m_s, size_m=8.0):
    c0 = configs[0]
    alt = c0.guidance.takeoff_height_mm
    points = pattern_points(pattern, size_m * 1e3, alt)
    path = np.array([(0.0, 0.0, alt)] + list(points))
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    timeout = 3.0 * length / min(speed_m_s * 1e3, c0.guidance.speed_cap_mm_s) + 120.0
    batch = BatchFlight([c.model for c in configs], len(configs), control=c0.control, guidance=c0.guidance,
                        period_s=c0.period_s, waypoints=[(x, y, z, 0.0, None) for x, y, z in points],
                        speeds_mm_s=speed_m_s * 1e3, timeouts_s=timeout, takeoff_height_mm=alt,
                        buffer_capacity=c0.dsp.buffer_capacity, default_speed_mm_s=c0.dsp.default_speed_mm_s,
                        path_mm=path, gusts_mm_s2=[c.disturbance.gust_mm_s2 for c in configs],
                        gust_rngs=[random_streams(c.sim.seed)[0] for c in configs])
    trajectory = []
    while batch.step():
        trajectory.append(batch.outputs())
    trajectory = np.array(trajectory)
    results = batch.results()
    for k, config in enumerate(configs):
        trace = Trace()
        single = fly_pattern(config, pattern=pattern, speed_m_s=speed_m_s, size_m=size_m, participants=[trace])
        mine = np.array(trace.outputs)
        assert results.steps[k] == len(mine) == single.steps
        np.testing.assert_allclose(trajectory[:len(mine), k, :], mine, rtol=0, atol=TOLERANCE_MM)
        assert results.completed[k] == single.completed
        for name in ("max_tracking_error_m", "mean_tracking_error_m", "duration_s", "flight_time_s",
                     "saturated_fraction"):
            assert getattr(results, name)[k] == pytest.approx(getattr(single, name), abs=1e-9), name
    return results


@pytest.mark.parametrize("pattern, speed", [("figure8", 1.0), ("square", 0.5), ("line", 2.0), ("figure8", 3.0)])
def test_batch_flights_agree_with_the_single_vehicle_path(pattern, speed):
    _fly_both(_configs(4, seed=len(pattern) * 10 + int(speed)), pattern, speed)


def test_gusts_and_failures_agree_too():
    results = _fly_both(_configs(5, seed=11, gust=(2000.0, 9500.0)), "figure8", 1.0)
    assert results.max_tracking_error_m.max() > 1.0  # the gusts do bite


def test_without_servo_lag():
    _fly_both(_configs(3, seed=5, alpha=1.0), "square", 1.0)


def test_what_the_batch_cannot_fly_is_refused():
    c = Config().override("control", kappa="table")
    kw = dict(control=c.control, guidance=c.guidance, period_s=0.05, waypoints=[(1000.0, 0.0, 3000.0, 0.0, None)],
              speeds_mm_s=1000.0, timeouts_s=60.0, takeoff_height_mm=3000.0, buffer_capacity=16,
              default_speed_mm_s=1000, track=False)
    with pytest.raises(ValueError, match="kappa = 'exact'"):
        BatchFlight(c.model, 2, **kw)
    kw["control"] = Config().control
    with pytest.raises(ValueError, match="one generator per vehicle"):
        BatchFlight(c.model, 2, gusts_mm_s2=100.0, **kw)
    with pytest.raises(ValueError, match="3 parameter sets for 2"):
        BatchFlight([c.model] * 3, 2, **kw)
