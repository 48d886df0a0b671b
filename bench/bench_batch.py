"""Benchmark of batch stepping: N compiled airframes stepped together (numbers only, no pass/fail).

Builds N vehicles of the configuration (:func:`sitl.runtime.simulation.build_vehicle`, each
on its own seed, its guidance sized for one leg at a time: ``max_ahead=0``), takes them off,
puts them in one :class:`model.kernel.airframe.CompiledGroup` (its arena: a row per vehicle,
guidance rings of :data:`LEG_PIECES` pieces, one design's constants shared), climbs, sends
each along its own 100 km leg (they cruise for the whole timing), then times only
``hero_group_fly`` stepping all of them ``--rounds`` steps each (wind, guidance, law, plant and
estimator of every vehicle; in C, lane after lane, each for all its steps but where a noise block
runs low; the building is not timed) and prints:

* vehicle-steps per CPU second of this process (``time.process_time``: the rate of one
  core, whatever else the machine runs), the best of ``--repeat`` timings,
* the same with the Kalman filter and its sensors, and with 5 m/s wind and moderate turbulence
  (the noise blocks refilled from numpy whenever one runs low, as BatchRun does),
* the kernel's bytes per vehicle: its arena row with its watch row (no flight log is kept), and apart from
  it the arrays the arena does not hold (the wind field, with its block of turbulence
  deviates once turbulence blows, and the Kalman filter with its sensors); the constants
  of the whole group; and the resident memory per vehicle of the process that measured the
  variant (each variant runs in a fresh process; the Python objects around them included),
* ``--workers 2``: each of two concurrent processes' rate (per CPU second of its own) and
  their sum against one process alone, the truth variant.

    python bench/bench_batch.py [--count 10000] [--rounds 200] [--repeat 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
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


LEG_PIECES = 1
"""The guidance ring's pieces in the group: each vehicle flies one leg, ordered at rest, which is one
piece (a hold's stop would replace it; a second leg ordered before the first is flown would not fit
and raise GuidanceCapacityError)."""


def measure(count: int, rounds: int, overrides: dict, repeat: int = 1, ready=None) -> dict:
    """Build, take off and climb ``count`` vehicles, send them along their legs, then time ``rounds``
    rounds ``repeat`` times; ``ready``: called before the timing (a worker waits there for its
    siblings). The best rate (vehicle-steps per CPU second) and the sizes."""
    config = Config()
    for section, values in overrides.items():
        config = config.override(section, **values)
    rss0 = rss_kib()
    vehicles = [build_vehicle(config.override("sim", seed=k), home=Home(0.0, 0.0, 0.0), max_ahead=0)
                for k in range(count)]
    for v in vehicles:
        v.take_off()
    airframes = [v.airframe for v in vehicles]
    group = CompiledGroup(airframes, log_steps=0, ring_pieces=LEG_PIECES)  # no flight log kept
    rss1 = rss_kib()
    lanes = np.arange(count, dtype=np.int64)
    group.fly_steps(lanes, 90)  # the climb to the take-off height
    for k, af in enumerate(airframes):  # a long leg, each its own direction
        angle = 2 * np.pi * k / count
        af.goto(100_000_000.0 * np.cos(angle), 100_000_000.0 * np.sin(angle), 3000.0, None)
    if ready is not None:
        ready()
    rates = []
    for _ in range(repeat):
        cpu0 = time.process_time()
        group.fly_steps(lanes, rounds)  # noise blocks refilled from numpy as they run low, as in BatchRun
        rates.append(count * rounds / (time.process_time() - cpu0))
    arena, outside, const = group.state_bytes()
    return {"rate": max(rates), "arena": arena, "outside": outside, "const": const,
            "rss_per_vehicle": (rss1 - rss0) * 1024 / count}


def _wait_for_go() -> None:
    """A worker: say it is ready to time, and wait for the word to start (a line on stdin)."""
    print("ready", flush=True)
    sys.stdin.readline()


def _worker(variant: int, count: int, rounds: int, repeat: int) -> subprocess.Popen:
    """This script measuring ``variant`` in a fresh process (its memory its own), once it is told to go."""
    return subprocess.Popen([sys.executable, __file__, "--count", str(count), "--rounds", str(rounds),
                             "--repeat", str(repeat), "--only", str(variant)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def run_workers(variant: int, workers: int, count: int, rounds: int, repeat: int) -> list[dict]:
    """``measure`` of ``variant`` in each of ``workers`` processes, all built first, then timed together."""
    procs = [_worker(variant, count, rounds, repeat) for _ in range(workers)]
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            raise SystemExit("a benchmark process failed before timing")
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    return [json.loads(p.communicate()[0]) for p in procs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=3, help="timings of --rounds rounds each; the best is printed")
    parser.add_argument("--workers", type=int, default=0, help="also run this many concurrent copies")
    parser.add_argument("--only", type=int, help=argparse.SUPPRESS)  # one variant in this process (a worker)
    args = parser.parse_args()
    if args.count < 1 or args.rounds < 1 or args.repeat < 1:
        parser.error("--count, --rounds and --repeat must be at least 1")
    if args.only is not None:
        print(json.dumps(measure(args.count, args.rounds, list(VARIANTS.values())[args.only], args.repeat,
                                 _wait_for_go)))
        return
    print(f"batch stepping, N = {args.count}, best of {args.repeat} x {args.rounds} rounds "
          f"(per CPU second of one process; each variant in a process of its own)")
    for k, name in enumerate(VARIANTS):
        m = run_workers(k, 1, args.count, args.rounds, args.repeat)[0]
        print(f"  {name}: {m['rate'] / 1e6:.2f} M vehicle-steps/s; kernel state {m['arena']} B/vehicle in the "
              f"group's arena + {m['outside']} B/vehicle outside it (+ {m['const']} B of constants for the "
              f"group); process RSS {m['rss_per_vehicle'] / 1024:.1f} KiB/vehicle")
        if k == 0:
            alone = m["rate"]
    if args.workers:
        rates = [m["rate"] for m in run_workers(0, args.workers, args.count, args.rounds, args.repeat)]
        print(f"  {args.workers} concurrent workers (truth variant): {', '.join(f'{r / 1e6:.2f}' for r in rates)} "
              f"M/s each (per CPU second), {sum(rates) / alone:.2f} x one alone ({alone / 1e6:.2f} M/s)")


if __name__ == "__main__":
    main()
