"""Benchmark of batch stepping: N compiled airframes stepped together (numbers only, no pass/fail).

Builds N vehicles of the configuration (:func:`sitl.runtime.simulation.build_vehicle`, each
on its own seed, its guidance sized for one leg at a time: ``max_ahead=0``), takes them off,
puts them in one :class:`model.kernel.airframe.CompiledGroup` (its arena: a row per vehicle,
guidance rings of :data:`LEG_PIECES` pieces, one design's constants shared), climbs, sends
each along its own 100 km leg (they cruise for the whole timing), then times only
``hero_group_fly`` stepping all of them ``--rounds`` steps each (wind, guidance, law, plant and
estimator of every vehicle; in C, lane after lane, each for all its steps but where a noise block
runs low, and four packable lanes side by side -- model/kernel/pack.h: the truth variant's, which
cruise; the building is not timed) and prints:

* vehicle-steps per CPU second of this process (``time.process_time``: the rate of one
  core, whatever else the machine runs), the best of ``--repeat`` timings,
* the same with the Kalman filter and its sensors, and with 5 m/s wind and moderate turbulence
  (the noise blocks refilled from numpy whenever one runs low, as BatchRun does),
* the kernel's bytes per vehicle: its arena row with its watch row (no flight log is kept), and apart from
  it the arrays the arena does not hold (the wind field, with its block of turbulence
  deviates once turbulence blows, and the Kalman filter with its sensors); the constants
  of the whole group; and the resident memory per vehicle of the process that measured the
  variant (each variant runs in a fresh process; the Python objects around them included),
* ``--workers 2``: how two processes scale, the truth variant: both built once, then
  ``--cycles`` times one of them timed alone and, seconds later, both timed together, in
  vehicle-steps per wall second (the throughput; this VM's pace drifts by tens of percent
  over minutes, so alone and together are compared cycle by cycle, not minutes apart), and
  the median and range of the cycles' ratios; then the same for a compute-only loop in the same
  processes, which touches no memory: what the machine's two cores give each other at the time
  (a VM's two vCPUs may share a physical core, or the host's other guests).

    python bench/bench_batch.py [--count 10000] [--rounds 200] [--repeat 3] [--workers 2 [--cycles 5]]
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


def timed(work, steps: int) -> dict:
    """``work()`` timed: its ``steps``, and the CPU and wall seconds it took."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    work()
    return {"steps": steps, "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}


class Bench:
    """``count`` vehicles of one variant (``overrides``: configuration sections), built, taken off,
    climbed and sent along their legs, ready to be timed; the building is not timed."""

    def __init__(self, count: int, overrides: dict) -> None:
        config = Config()
        for section, values in overrides.items():
            config = config.override(section, **values)
        rss0 = rss_kib()
        vehicles = [build_vehicle(config.override("sim", seed=k), home=Home(0.0, 0.0, 0.0), max_ahead=0)
                    for k in range(count)]
        for v in vehicles:
            v.take_off()
        airframes = [v.airframe for v in vehicles]
        self.group = CompiledGroup(airframes, log_steps=0, ring_pieces=LEG_PIECES)  # no flight log kept
        self.rss_per_vehicle = (rss_kib() - rss0) * 1024 / count
        self.lanes = np.arange(count, dtype=np.int64)
        self.group.fly_steps(self.lanes, 90)  # the climb to the take-off height
        for k, af in enumerate(airframes):  # a long leg, each its own direction
            angle = 2 * np.pi * k / count
            af.goto(100_000_000.0 * np.cos(angle), 100_000_000.0 * np.sin(angle), 3000.0, None)

    def time(self, rounds: int) -> dict:
        """Step every vehicle ``rounds`` steps (noise blocks refilled from numpy as they run low, as in
        BatchRun), :func:`timed`."""
        return timed(lambda: self.group.fly_steps(self.lanes, rounds), len(self.lanes) * rounds)

    def sizes(self) -> dict:
        arena, outside, const = self.group.state_bytes()
        return {"arena": arena, "outside": outside, "const": const, "rss_per_vehicle": self.rss_per_vehicle}


CONTROL_ITERATIONS = 3_000_000
"""The compute-only loop's length (about half a second here, like a timing of the bench's)."""


def _compute_only() -> None:
    x = 0.0
    for _ in range(CONTROL_ITERATIONS):
        x = x * 0.5 + 1.0


def control() -> dict:
    """The machine's own scaling, for comparison: a loop of float arithmetic that never leaves the
    core's registers and L1 cache (the interpreter's), :func:`timed` (its iterations are its "steps")."""
    return timed(_compute_only, CONTROL_ITERATIONS)


def serve(variant: int, count: int, rounds: int) -> None:
    """A worker process: build ``variant``, print its sizes, then for each line on stdin print a
    JSON timing: ``time`` of ``rounds`` steps, ``control`` of the compute-only loop; stop at
    anything else."""
    bench = Bench(count, list(VARIANTS.values())[variant])
    print(json.dumps(bench.sizes()), flush=True)
    for line in sys.stdin:
        what = line.strip()
        if what == "time":
            print(json.dumps(bench.time(rounds)), flush=True)
        elif what == "control":
            print(json.dumps(control()), flush=True)
        else:
            return


class Worker:
    """This script serving one variant in a fresh process (its memory its own)."""

    def __init__(self, variant: int, count: int, rounds: int) -> None:
        self.p = subprocess.Popen([sys.executable, __file__, "--count", str(count), "--rounds", str(rounds),
                                   "--serve", str(variant)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.sizes = self._answer()

    def _answer(self) -> dict:
        line = self.p.stdout.readline()
        if not line:
            raise SystemExit(f"a benchmark process failed (exit {self.p.wait()})")
        return json.loads(line)

    def start_timing(self, what: str = "time") -> None:
        self.p.stdin.write(what + "\n")
        self.p.stdin.flush()

    def timing(self) -> dict:
        return self._answer()

    def close(self) -> None:
        self.p.communicate("quit\n")


def timed_together(workers: list[Worker], what: str = "time") -> list[dict]:
    """One timing (``what``: ``time`` or ``control``) in each of ``workers`` at the same time (all
    started, then all waited for)."""
    for w in workers:
        w.start_timing(what)
    return [w.timing() for w in workers]


def scaling(workers: list[Worker], cycles: int, what: str = "time") -> list[tuple[float, float]]:
    """After one timing of each worker alone (its first, not counted), ``cycles`` times: one worker
    timed alone (each in turn), then all of them together, seconds apart in the same processes (so
    a change of the machine's pace between the two is as small as it can be); each cycle's rate
    alone and together (the sum of the workers' rates, as workers streaming runs deliver them), in
    steps per wall second. ``what``: the bench's timing, or the ``control`` loop's."""
    for w in workers:
        timed_together([w], what)
    out = []
    for k in range(cycles):
        alone = timed_together([workers[k % len(workers)]], what)[0]
        together = timed_together(workers, what)
        out.append((alone["steps"] / alone["wall_s"], sum(t["steps"] / t["wall_s"] for t in together)))
    return out


def ratios(cycles: list[tuple[float, float]]) -> str:
    """The median and range of the cycles' together / alone."""
    r = sorted(together / alone for alone, together in cycles)
    return f"median {r[len(r) // 2]:.2f} x (range {r[0]:.2f}-{r[-1]:.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=3, help="timings of --rounds rounds each; the best is printed")
    parser.add_argument("--workers", type=int, default=0, help="also time this many concurrent copies")
    parser.add_argument("--cycles", type=int, default=5, help="with --workers: alone-then-together cycles")
    parser.add_argument("--serve", type=int, help=argparse.SUPPRESS)  # a worker process of one variant
    args = parser.parse_args()
    if args.count < 1 or args.rounds < 1 or args.repeat < 1 or args.cycles < 1:
        parser.error("--count, --rounds, --repeat and --cycles must be at least 1")
    if args.workers == 1 or args.workers < 0:
        parser.error("--workers: 2 or more (or 0: none)")
    if args.serve is not None:
        serve(args.serve, args.count, args.rounds)
        return
    print(f"batch stepping, N = {args.count}, best of {args.repeat} x {args.rounds} rounds "
          f"(per CPU second of one process; each variant in a process of its own)")
    for k, name in enumerate(VARIANTS):
        worker = Worker(k, args.count, args.rounds)
        rate = max(t["steps"] / t["cpu_s"] for t in (timed_together([worker])[0] for _ in range(args.repeat)))
        worker.close()
        m = worker.sizes
        print(f"  {name}: {rate / 1e6:.2f} M vehicle-steps/s; kernel state {m['arena']} B/vehicle in the "
              f"group's arena + {m['outside']} B/vehicle outside it (+ {m['const']} B of constants for the "
              f"group); process RSS {m['rss_per_vehicle'] / 1024:.1f} KiB/vehicle")
    if args.workers:
        workers = [Worker(0, args.count, args.rounds) for _ in range(args.workers)]
        try:
            cycles = scaling(workers, args.cycles)
            machine = scaling(workers, args.cycles, "control")
        finally:
            for w in workers:
                w.close()
        print(f"  {args.workers} workers (truth variant), per wall second, {args.cycles} cycles of one alone "
              f"then all together: " + "; ".join(f"{a / 1e6:.2f} -> {t / 1e6:.2f} M/s" for a, t in cycles))
        print(f"  together / alone: {ratios(cycles)}; the machine's own, a compute-only loop in the same "
              f"processes: {ratios(machine)}")


if __name__ == "__main__":
    main()
