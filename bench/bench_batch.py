"""Benchmark of batch stepping: N compiled airframes stepped together (numbers only, no pass/fail).

Builds N vehicles of the configuration (:func:`sitl.runtime.simulation.build_vehicle`, each
on its own seed), takes them off, sends each along a 100 m leg, then times
``hero_group_fly`` stepping all of them (model.kernel.airframe.CompiledGroup: wind, guidance,
law, plant and estimator of every vehicle, one C call per round of N steps) and prints:

* vehicle-steps per CPU second of this process (the rate of one core),
* the same with the Kalman filter and its sensors, and with moderate turbulence,
* the kernel's bytes per vehicle (its state arrays; the constants shared or not) and the
  process's resident memory per vehicle (the Python objects around them included),
* ``--workers 2``: each of two concurrent processes' rate against one alone (per CPU
  second, since the wall clock of a busy machine says little).

    python bench/bench_batch.py [--count 10000] [--rounds 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from model.kernel.airframe import CompiledGroup  # noqa: E402
from sitl.runtime.config import Config  # noqa: E402
from sitl.runtime.simulation import build_vehicle  # noqa: E402
from model.units import Home  # noqa: E402

VARIANTS = {
    "model + controller + guidance (truth estimate, calm)": {"estimator": {"kind": "truth"}},
    "+ Kalman filter and sensors": {},
    "+ Kalman filter, sensors, 5 m/s wind, moderate turbulence": {"wind": {"speed_m_s": 5.0,
                                                                          "turbulence": "moderate"}},
}


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


LEG_PIECES = 2
"""The guidance ring's pieces in the group: the bench flies one leg at a time (a leg and a stop)."""


def kernel_bytes(group: CompiledGroup) -> tuple[int, int]:
    """(bytes per vehicle, constant bytes of the whole group) of the kernel's arrays: a vehicle's
    arena row, its watch and log rows, and the arrays outside the arena (filter, sensors with their
    noise blocks, wind); the constants the group shares, plus those of the parts outside the arena."""
    af = group.airframes[0]
    state = group.row_bytes + group._watch[0].nbytes + group.logs[0].nbytes
    const = group.shared_bytes
    nav = af.navigation
    if hasattr(nav, "sensors"):
        state += nav._s.array.nbytes + nav.sensors._s.array.nbytes
        const += (nav._c.array.nbytes + nav.sensors._c.array.nbytes + nav.model._c.array.nbytes) * len(group.airframes)
    if af.wind is not None:
        state += af.wind._s.array.nbytes
        const += af.wind._c.array.nbytes * len(group.airframes)
    return state, const


def measure(count: int, rounds: int, overrides: dict) -> dict:
    config = Config()
    for section, values in overrides.items():
        config = config.override(section, **values)
    rss0 = rss_kib()
    vehicles = [build_vehicle(config.override("sim", seed=k), home=Home(0.0, 0.0, 0.0), max_ahead=0)
                for k in range(count)]
    for v in vehicles:
        v.take_off()
    airframes = [v.airframe for v in vehicles]
    group = CompiledGroup(airframes, log_steps=1, ring_pieces=LEG_PIECES)
    rss1 = rss_kib()
    lanes = np.arange(count, dtype=np.int64)
    group.fly_rounds(lanes, 90)  # the climb to the take-off height
    for k, af in enumerate(airframes):  # a long leg, each its own direction
        angle = 2 * np.pi * k / count
        af.goto(100_000.0 * np.cos(angle), 100_000.0 * np.sin(angle), 3000.0, None)
    done, cpu0 = 0, time.process_time()
    while done < rounds:
        flown = group.fly_rounds(lanes, rounds - done)
        done += flown
        if flown == 0 or done < rounds:  # a noise block ran out: refill (as BatchRun's group does)
            for af in airframes:
                af.refill()
    cpu = time.process_time() - cpu0
    state, const = kernel_bytes(group)
    return {"rate": count * rounds / cpu, "state": state, "const": const,
            "rss_per_vehicle": (rss1 - rss0) * 1024 / count}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--workers", type=int, default=0, help="also run this many concurrent copies")
    parser.add_argument("--only", type=int, help=argparse.SUPPRESS)  # one variant, rate only (a worker)
    args = parser.parse_args()
    if args.only is not None:
        print(measure(args.count, args.rounds, list(VARIANTS.values())[args.only])["rate"])
        return
    print(f"batch stepping, N = {args.count}, {args.rounds} rounds (per CPU second of one process)")
    for name, overrides in VARIANTS.items():
        m = measure(args.count, args.rounds, overrides)
        print(f"  {name}: {m['rate'] / 1e6:.2f} M vehicle-steps/s; kernel state {m['state']} B/vehicle "
              f"(+ {m['const']} B of constants for the group); "
              f"process RSS {m['rss_per_vehicle'] / 1024:.1f} KiB/vehicle")
    if args.workers:
        alone = measure(args.count, args.rounds, list(VARIANTS.values())[0])["rate"]
        procs = [subprocess.Popen([sys.executable, __file__, "--count", str(args.count), "--rounds",
                                   str(args.rounds), "--only", "0"], stdout=subprocess.PIPE, text=True)
                 for _ in range(args.workers)]
        rates = [float(p.communicate()[0]) for p in procs]
        total = sum(rates)
        print(f"  {args.workers} concurrent workers: {', '.join(f'{r / 1e6:.2f}' for r in rates)} M/s each "
              f"(per CPU second), {total / alone:.2f} x one alone ({alone / 1e6:.2f} M/s)")
    print(f"  peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
