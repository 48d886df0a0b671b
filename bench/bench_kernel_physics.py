"""The compiled physics per call: Python twin vs compiled wrapper vs a pure C loop.

    python bench/bench_kernel_physics.py [--calls N]

For the plant step, the control law (the default lqi design), the sensors' measure,
the Kalman estimator's update (the sensors' measure included) and the wind sample
(5 m/s, moderate turbulence), prints microseconds per call: the Python class, the
ctypes wrapper of model/kernel/physics.py (its per-call overhead is the difference
to the C loop), and the C function called N times in a C loop (``hero_*_bench``);
then the C cost of one whole step without the guidance (wind + law + plant +
estimator) and the bytes per vehicle of the states. Numbers, not pass/fail.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np

from model.estimator import KalmanEstimator
from model.helicopter import HelicopterModel
from model.kernel import estimator_layout, law_layout, plant_layout, sensors_layout, wind_layout
from model.kernel.physics import (CompiledHelicopterModel, CompiledKalmanEstimator, CompiledLqrController,
                                  CompiledSensorSuite, CompiledWindField, library)
from model.marvin import design_controller
from model.sensors import SensorSuite
from model.wind import WindField, WindParams
from sitl.runtime.config import Config


def per_call_us(fn, calls: int) -> float:
    """Best of three runs of ``calls`` calls, microseconds per call."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        fn(calls)
        best = min(best, time.perf_counter() - t0)
    return best / calls * 1e6


def loop(call):
    def run(n: int) -> None:
        for _ in range(n):
            call()
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000, help="calls per timing (default 20000)")
    calls = parser.parse_args().calls
    lib = library()
    config = Config()
    heli, T = config.model, config.period_s
    u = (720, 3, -2, 360, 650)
    rows = []

    py_plant, c_plant = HelicopterModel(heli, T, z=3000.0), CompiledHelicopterModel(heli, T, z=3000.0)
    u_c = np.array(u, float)
    rows.append(("plant step", per_call_us(loop(lambda: py_plant.step(u)), calls),
                 per_call_us(loop(lambda: c_plant.step(u)), calls),
                 per_call_us(lambda n: lib.hero_plant_bench(c_plant._s.address, c_plant._c.address,
                                                            u_c.ctypes.data, n), calls * 10)))

    py_law = design_controller(heli, config.control, T)
    c_law = CompiledLqrController(heli, py_law.kappa, T, config.control)
    state = py_plant.state()
    reference = tuple(v + 10.0 for v in state)
    ff = list(heli.hover_inputs)
    x_c, ref_c, ff_c = (np.array(v, float) for v in (state, reference, ff))
    rows.append(("law actuation (lqi)", per_call_us(loop(lambda: py_law.actuation(state, reference, ff)), calls),
                 per_call_us(loop(lambda: c_law.actuation(state, reference, ff)), calls),
                 per_call_us(lambda n: lib.hero_law_bench(c_law._s.address, c_law._c.address, x_c.ctypes.data,
                                                          ref_c.ctypes.data, ff_c.ctypes.data, n), calls * 10)))

    py_suite = SensorSuite(config.sensors, T, np.random.default_rng(1))
    c_suite = CompiledSensorSuite(config.sensors, T, np.random.default_rng(1))
    rows.append(("sensors measure", per_call_us(loop(lambda: py_suite.measure(py_plant)), calls),
                 per_call_us(loop(lambda: c_suite.measure(c_plant)), calls),
                 per_call_us(lambda n: lib.hero_sensors_bench(c_suite._s.address, c_suite._c.address,
                                                              c_plant._s.address, n), calls * 10)))

    py_est = KalmanEstimator(heli, T, config.estimator, SensorSuite(config.sensors, T, np.random.default_rng(2)))
    py_est.attach(py_plant)
    c_est = CompiledKalmanEstimator(heli, T, config.estimator,
                                    CompiledSensorSuite(config.sensors, T, np.random.default_rng(2)))
    c_est.attach(c_plant)
    s = c_est.sensors
    rows.append(("estimator update (+ measure)", per_call_us(loop(lambda: py_est.update(u)), calls),
                 per_call_us(loop(lambda: c_est.update(u)), calls),
                 per_call_us(lambda n: lib.hero_estimator_bench(c_est._s.address, c_est._c.address,
                                                                c_est.model._c.address, s._s.address, s._c.address,
                                                                c_plant._s.address, u_c.ctypes.data, n),
                             calls * 10)))

    air = WindParams(speed_m_s=5.0, from_deg=270.0, turbulence="moderate")
    py_wind, c_wind = WindField(air, T, np.random.default_rng(3)), CompiledWindField(air, T, np.random.default_rng(3))
    rows.append(("wind sample (turbulent)", per_call_us(loop(lambda: py_wind.sample(1.0, 3000.0, 500.0, 200.0)), calls),
                 per_call_us(loop(lambda: c_wind.sample(1.0, 3000.0, 500.0, 200.0)), calls),
                 per_call_us(lambda n: lib.hero_wind_bench(c_wind._s.address, c_wind._c.address, 3000.0, 500.0,
                                                           200.0, n), calls * 10)))

    print(f"{'us per call':32s} {'python':>9s} {'wrapper':>9s} {'C loop':>9s} {'speed-up':>9s}")
    for name, py, wrapped, c in rows:
        print(f"{name:32s} {py:9.3f} {wrapped:9.3f} {c:9.4f} {py / c:8.0f}x")
    c_step = sum(r[3] for r in rows if r[0] != "sensors measure")
    py_step = sum(r[1] for r in rows if r[0] != "sensors measure")
    print(f"{'one step, no guidance':32s} {py_step:9.3f} {'':9s} {c_step:9.4f} {py_step / c_step:8.0f}x"
          "   (wind + law + plant + estimator)")
    sizes = {"plant": len(plant_layout.STATE), "law": len(law_layout.STATE), "sensors": len(sensors_layout.STATE),
             "estimator": len(estimator_layout.STATE), "wind": len(wind_layout.STATE)}
    print("state bytes per vehicle: " + ", ".join(f"{k} {8 * n}" for k, n in sizes.items())
          + f"; total {8 * sum(sizes.values())}")
    shared = {"plant": len(plant_layout.CONST), "law": len(law_layout.CONST), "sensors": len(sensors_layout.CONST),
              "estimator": len(estimator_layout.CONST) + 3 * c_suite.gps_every, "wind": len(wind_layout.CONST)}
    print("constant bytes (shareable by vehicles of one configuration): "
          + ", ".join(f"{k} {8 * n}" for k, n in shared.items()) + f"; total {8 * sum(shared.values())}")


if __name__ == "__main__":
    main()
