"""Cost of one guidance step: the Python TwoPhaseGuidance against the compiled one (model/kernel/guidance.c).

    python bench/bench_kernel_guidance.py [--steps N] [--vehicles N]

The guidance flies the figure-eight (64 waypoints, flowed through as one
chain) at 2 m/s with the vehicle on its reference, over and over. Prints
microseconds per ``reference()`` call for the Python class, for
CompiledGuidance (the ctypes call, the state copied in and the tuple out)
and for the bare ctypes call; nanoseconds per step with the same C code in a
C loop (one guidance, and a batch of N guidances over the rows of one
array, each stepped once per period, as a batch engine calls it); and the
bytes of state per guidance for a few ring sizes; and the real-time factor of
``sitl-tools fly --pattern figure8`` (lockstep, default configuration) with
either guidance in the airframe (best of 5). Numbers, not pass/fail.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import model.marvin
from model.guidance import TwoPhaseGuidance
from model.kernel import build
from model.kernel.guidance import CompiledGuidance, piece_capacity, state_size
from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from sitl.runtime.config import Config
from tools.fly import fly_pattern
from tools.patterns import pattern_points

PERIOD_S = 0.05
SPEED_MM_S = 2000.0
HERE = Path(__file__).resolve().parent

# The C loops: each step gives every guidance the state "on its reference" (x, y, z, yaw of
# the last reference) and, when one has arrived at the end of the chain, orders the chain again.
HARNESS = r"""
#include <math.h>
#include "guidance.h"
#include "layout.h"

static void restart(double *g, const double *gs, double *x, int n, const double *chain) {
    hero_guidance_goto(g, gs, x, chain[0], chain[1], chain[2], chain[3], NAN, n - 1, chain + 4);
}

void bench_batch(double *g, int stride, const double *gs, int vehicles, int steps, int n, const double *chain) {
    double x[11] = {0};
    for (int t = 0; t < steps; t++)
        for (int i = 0; i < vehicles; i++) {
            double *gi = g + (long)i * stride;
            x[0] = gi[GD_REF0]; x[1] = gi[GD_REF0 + 1]; x[2] = gi[GD_REF0 + 2]; x[8] = gi[GD_REF0 + 8];
            if (gi[GD_PIECE_LEN] == 0) restart(gi, gs, x, n, chain);
            hero_guidance_reference(gi, gs, x);
        }
}
"""


def figure8() -> list[tuple]:
    return [(x, y, z, None) for x, y, z in pattern_points("figure8", 8000.0, 3000.0)]


def fly(guidance, steps: int, chain) -> float:
    """Seconds for ``steps`` reference calls on the chain, the vehicle on its reference."""
    state = [0.0] * 11
    state[2] = 3000.0
    guidance.reference(state)
    guidance.hold(state)
    guidance.speed_mm_s = SPEED_MM_S
    t0 = time.perf_counter()
    for k in range(steps):
        if guidance.arrived or k == 0:
            guidance.goto(state, *chain[0], None, chain[1:])
        ref = guidance.reference(state)
        state[0], state[1], state[2], state[8] = ref[0], ref[1], ref[2], ref[8]
    return time.perf_counter() - t0


def harness() -> ctypes.CDLL:
    """The kernel's guidance.c with the C loops above, compiled with the kernel's flags."""
    lib = build.load_library()  # registers the layouts
    del lib
    folder = Path(tempfile.mkdtemp(prefix="bench-guidance-"))
    (folder / "layout.h").write_text(build._header())
    (folder / "harness.c").write_text(HARNESS)
    out = folder / "harness.so"
    kernel = Path(build.__file__).parent
    subprocess.run([os.environ.get("CC", "cc"), *build.FLAGS, "-I", str(folder), "-I", str(kernel), "-o", str(out),
                    str(kernel / "guidance.c"), str(folder / "harness.c"), "-lm"], check=True)
    return ctypes.CDLL(str(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--vehicles", type=int, default=10_000)
    args = parser.parse_args()
    heli, chain = HelicopterParams(), figure8()
    make = (GuidanceParams(), EnvelopeParams(), PERIOD_S, heli)
    py = TwoPhaseGuidance(*make)
    c = CompiledGuidance(*make, max_ahead=len(chain))
    t_py = min(fly(py, args.steps, chain) for _ in range(3)) / args.steps
    t_c = min(fly(c, args.steps, chain) for _ in range(3)) / args.steps
    print(f"reference() per call: Python {t_py * 1e6:.2f} us, CompiledGuidance {t_c * 1e6:.2f} us "
          f"(x{t_py / t_c:.1f})")
    call, gp, sp, xp = c._reference, c._gp, c._sp, c._xp
    t0 = time.perf_counter()
    for _ in range(args.steps):
        call(gp, sp, xp)
    print(f"  of which the bare ctypes call (C step included): {(time.perf_counter() - t0) / args.steps * 1e6:.2f} us")

    lib = harness()
    lib.bench_batch.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                                ctypes.c_int, ctypes.c_void_p]
    flat = np.array([v if v is not None else np.nan for w in chain for v in w], float)
    capacity = piece_capacity(len(chain))
    size = state_size(capacity)
    for vehicles, steps in ((1, 20 * args.steps), (args.vehicles, max(1, 200_000 // args.vehicles * 10))):
        rows = np.zeros((vehicles, size))
        for row in rows:
            g = CompiledGuidance(*make, max_ahead=len(chain), state=row)
            g.hold((0.0, 0.0, 3000.0) + (0.0,) * 8)
            g.speed_mm_s = SPEED_MM_S
        sp = g._sp
        best = min(_timed(lib.bench_batch, rows, size, sp, vehicles, steps, len(chain), flat) for _ in range(3))
        per = best / (vehicles * steps)
        print(f"C loop, {vehicles} guidance(s) x {steps} steps: {per * 1e9:.0f} ns per vehicle-step "
              f"({1 / per / 1e6:.1f} M vehicle-steps/s)")
    for n in (2, 4, 8, 16, 64):
        cap = piece_capacity(n)
        print(f"state per guidance, max_ahead {n}: {cap} pieces, {state_size(cap) * 8} bytes")
    for name, guidance in (("Python", TwoPhaseGuidance), ("compiled", CompiledGuidance)):
        model.marvin.TwoPhaseGuidance = guidance
        factor = max(fly_pattern(Config(), pattern="figure8", speed_m_s=1.0).realtime_factor for _ in range(5))
        print(f"fly --pattern figure8 with the {name} guidance: real-time factor {factor:.0f}")


def _timed(fn, rows, size, sp, vehicles, steps, n, flat) -> float:
    t0 = time.perf_counter()
    fn(rows.ctypes.data, size, sp, vehicles, steps, n, flat.ctypes.data)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
