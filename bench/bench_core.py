"""Single-vehicle lockstep throughput: model + controller + guidance (+ the DSP logic).

    python bench/bench_core.py [--steps N]

Prints steps per second and the real-time factor at the configured period
for: the bare plant step, the MARVIN airframe (plant + LQR + guidance)
flying waypoints, the whole vehicle (DSP logic on top), each in Python
(``[sim] kernel = "python"``) and in the compiled kernel (the default), for
each kappa method, with the truth or the Kalman estimator, in calm air or in
wind and turbulence, and the cost per step of the estimator and of the wind
(Python: their own calls; compiled: the airframe step's difference); the
real-time factor ``sitl-tools fly --pattern figure8`` reports (the whole
event-driven loop and the pattern pilot), also in wind; then the resident
memory before and after 10^6 vehicle steps (flat memory means no growth).
Numbers, not pass/fail.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import itertools
import resource
import time

from model.helicopter import HelicopterModel
from model.units import Home
from sitl.runtime.config import Config
from sitl.runtime.simulation import build_vehicle
from sitl.core.vehicle import Waypoint


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def flying_vehicle(config: Config):
    v = build_vehicle(config, home=Home(37.4106, -6.0023))
    v.take_off()
    while not v.flying:
        v.step()
    return v


SQUARE = itertools.cycle([(6000.0, 0.0), (6000.0, 6000.0), (0.0, 6000.0), (0.0, 0.0)])


def keep_busy(v) -> None:
    """Keep the corners of a 6 m square coming, as a Bridge would, so guidance always has work."""
    if v.queued < 2:
        x, y = next(SQUARE)
        v.push_waypoint(Waypoint(x, y, 3000.0, 0.0))
    v.take_events()


def rate(fn, steps: int) -> float:
    t0 = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--memory-steps", type=int, default=1_000_000)
    args = parser.parse_args()
    config = Config()
    period = config.period_s
    print(f"period {period * 1e3:.0f} ms; {args.steps} steps per measurement")

    heli = HelicopterModel(config.model, period, z=3000.0)
    u = config.model.hover_inputs

    def plant(n):
        step = heli.step
        for _ in range(n):
            step(u)

    results = {"plant step only (Python)": rate(plant, args.steps)}
    per_step_us = {}
    world = config.override("wind", speed_m_s=5.0, from_deg=270.0, turbulence="moderate")
    for kernel in ("python", "compiled"):
        base = config.override("sim", kernel=kernel)
        for kappa in (("exact", "table") if kernel == "python" else ("exact",)):
            v = flying_vehicle(base.override("control", kappa=kappa))
            af = v.airframe

            def airframe(n, af=af):
                for k in range(n):
                    if k % 400 == 0:
                        af.goto(6000.0 * ((k // 400) % 2), 0.0, 3000.0, 0.0)
                    af.step()

            def vehicle(n, v=v):
                for _ in range(n):
                    keep_busy(v)
                    v.step()

            results[f"[{kernel}] airframe (model+LQR+guidance), kappa {kappa}"] = rate(airframe, args.steps)
            results[f"[{kernel}] vehicle (DSP logic + airframe), kappa {kappa}"] = rate(vehicle, args.steps)
        airframe_us = {}
        for name, cfg in (("truth estimator, calm", base.override("estimator", kind="truth")),
                          ("kalman estimator, calm", base),
                          ("kalman + 5 m/s wind + moderate turbulence", world.override("sim", kernel=kernel))):
            v = flying_vehicle(cfg)
            results[f"[{kernel}] vehicle, {name}"] = rate(lambda n, v=v: [keep_busy(v) or v.step() for _ in range(n)],
                                                          args.steps)
            af = v.airframe
            airframe_us[name] = 1e6 / rate(lambda n, af=af: [af.step() for _ in range(n)], args.steps)
        per_step_us[f"[{kernel}] estimator (sensors + Kalman filter)"] = (airframe_us["kalman estimator, calm"]
                                                                       - airframe_us["truth estimator, calm"])
        per_step_us[f"[{kernel}] wind (mean + Dryden turbulence)"] = (
            airframe_us["kalman + 5 m/s wind + moderate turbulence"] - airframe_us["kalman estimator, calm"])
    v = flying_vehicle(config.override("control", kappa="lin"))
    results["[python] vehicle, kappa lin (Riccati every step)"] = rate(
        lambda n: [keep_busy(v) or v.step() for _ in range(n)], max(200, args.steps // 1000))
    width = max(map(len, results))
    for name, steps_s in results.items():
        print(f"{name:<{width}}  {steps_s:>10,.0f} steps/s   x{steps_s * period:>9,.0f} real time")
    for name, us in per_step_us.items():
        print(f"{name:<{width}}  {us:>10.2f} us per step (airframe step with it minus without)")
    from tools.fly import fly_pattern

    for name, cfg in (("default (Kalman estimator, calm)", config), ("Kalman, 5 m/s wind, moderate turbulence", world),
                      ("[python] default", config.override("sim", kernel="python"))):
        fly_pattern(cfg, pattern="figure8")  # warm
        factors = sorted(fly_pattern(cfg, pattern="figure8").realtime_factor for _ in range(5))
        print(f"sitl-tools fly --pattern figure8, {name}, median of 5: "
              f"x{factors[2]:,.0f} real time (best x{factors[-1]:,.0f})")

    v = flying_vehicle(config)
    before = rss_mb()
    t0 = time.perf_counter()
    for _ in range(args.memory_steps):
        keep_busy(v)
        v.step()
    elapsed = time.perf_counter() - t0
    after = rss_mb()
    print(f"{args.memory_steps:,} vehicle steps in {elapsed:.1f} s: RSS {before:.1f} MB -> {after:.1f} MB "
          f"({after - before:+.1f} MB)")


if __name__ == "__main__":
    main()
