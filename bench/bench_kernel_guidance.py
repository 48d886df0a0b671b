"""Cost of one guidance step: the Python TwoPhaseGuidance against the compiled one (model/kernel/guidance.c).

    python bench/bench_kernel_guidance.py [--steps N] [--vehicles N] [--ahead N]

The guidance flies the 8 m figure-eight (64 waypoints) at 2 m/s round and
round with the vehicle on its reference, ordered as the vehicle's logic
does: on arrival, the next waypoint with the ``--ahead`` ones after it.
Prints microseconds per step (the order when one is due, and
``reference()``) for the Python class and for CompiledGuidance (the ctypes
call, the state copied in and the tuple out), and the bare ctypes call;
nanoseconds per vehicle-step with the same logic in a C loop (one guidance,
and a batch of N guidances over the rows of one array, each stepped once
per period, as a batch engine calls it); the bytes of state per guidance
for a few ring sizes; and the real-time factor of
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
from model.guidance import GOTO, TwoPhaseGuidance
from model.kernel import build
from model.kernel.guidance import CompiledGuidance, piece_capacity, state_size
from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from sitl.runtime.config import Config
from tools.fly import fly_pattern
from tools.patterns import pattern_points

PERIOD_S = 0.05
SPEED_MM_S = 2000.0

# The C loop, the vehicle's logic in miniature: each step gives every guidance the state "on
# its reference" (x, y, z, yaw of its last reference); a guidance that has arrived (or is not
# flying yet) is ordered to the next waypoint with the next n_ahead ones ahead, as the
# vehicle's buffer feeds them.
HARNESS = r"""
#include <math.h>
#include "guidance.h"
#include "layout.h"

int bench_batch(double *g, int stride, const double *gs, int vehicles, int steps, int m, const double *points,
                int n_ahead, int *next) {
    double x[11] = {0}, ahead[4 * 64];
    int refused = 0;
    for (int t = 0; t < steps; t++)
        for (int i = 0; i < vehicles; i++) {
            double *gi = g + (long)i * stride;
            x[0] = gi[GD_REF0]; x[1] = gi[GD_REF0 + 1]; x[2] = gi[GD_REF0 + 2]; x[8] = gi[GD_REF0 + 8];
            if (gi[GD_MODE] != GDM_GOTO || gi[GD_ARRIVED] != 0) {
                int k = next[i];
                next[i] = (k + 1) % m;
                for (int j = 0; j < n_ahead; j++)
                    for (int c = 0; c < 4; c++) ahead[4 * j + c] = points[4 * ((k + 1 + j) % m) + c];
                const double *p = points + 4 * k;
                refused += hero_guidance_goto(gi, gs, x, p[0], p[1], p[2], p[3], NAN, n_ahead, ahead) != 0;
            }
            hero_guidance_reference(gi, gs, x);
        }
    return refused;
}
"""


def figure8() -> list[tuple]:
    return [(x, y, z, None) for x, y, z in pattern_points("figure8", 8000.0, 3000.0)]


def fly(guidance, steps: int, points, n_ahead: int) -> float:
    """Seconds for ``steps`` reference calls round the figure-eight (the C loop's logic in Python)."""
    state = [0.0] * 11
    state[2] = 3000.0
    guidance.reference(state)
    guidance.hold(state)
    guidance.speed_mm_s = SPEED_MM_S
    m, k = len(points), 0
    t0 = time.perf_counter()
    for _ in range(steps):
        if guidance.mode != GOTO or guidance.arrived:
            ahead = [points[(k + 1 + j) % m] for j in range(n_ahead)]
            guidance.goto(state, *points[k], None, ahead)
            k = (k + 1) % m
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
    parser.add_argument("--ahead", type=int, default=16, help="waypoints ahead (default 16, the vehicle's buffer)")
    args = parser.parse_args()
    points, n = figure8(), args.ahead
    make = (GuidanceParams(), EnvelopeParams(), PERIOD_S, HelicopterParams())
    py = TwoPhaseGuidance(*make)
    c = CompiledGuidance(*make, max_ahead=n)
    t_py = min(fly(py, args.steps, points, n) for _ in range(3)) / args.steps
    t_c = min(fly(c, args.steps, points, n) for _ in range(3)) / args.steps
    print(f"figure-eight at {SPEED_MM_S / 1e3:g} m/s, {n} waypoints ahead; per step (order on arrival + reference()):")
    print(f"  Python {t_py * 1e6:.2f} us, CompiledGuidance {t_c * 1e6:.2f} us (x{t_py / t_c:.1f})")
    call, gp, sp, xp = c._reference, c._gp, c._sp, c._xp
    t0 = time.perf_counter()
    for _ in range(args.steps):
        call(gp, sp, xp)
    print(f"  the bare ctypes call of hero_guidance_reference: {(time.perf_counter() - t0) / args.steps * 1e6:.2f} us")

    lib = harness()
    lib.bench_batch.restype = ctypes.c_int
    lib.bench_batch.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                                ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p]
    flat = np.array([v if v is not None else np.nan for w in points for v in w], float)
    size = state_size(piece_capacity(n))
    for vehicles, steps in ((1, 20 * args.steps), (args.vehicles, max(1, 2_000_000 // args.vehicles))):
        rows = np.zeros((vehicles, size))
        for row in rows:
            g = CompiledGuidance(*make, max_ahead=n, state=row)
            g.hold((0.0, 0.0, 3000.0) + (0.0,) * 8)
            g.speed_mm_s = SPEED_MM_S
        nxt = np.zeros(vehicles, np.intc)
        best = min(_timed(lib.bench_batch, rows, size, g._sp, vehicles, steps, len(points), flat, n, nxt)
                   for _ in range(3))
        per = best / (vehicles * steps)
        print(f"C loop, {vehicles} guidance(s) x {steps} steps: {per * 1e9:.0f} ns per vehicle-step "
              f"({1 / per / 1e6:.1f} M vehicle-steps/s, {size * 8} bytes of state each)")
    for k in (2, 4, 8, 16, 64):
        cap = piece_capacity(k)
        print(f"state per guidance, max_ahead {k}: {cap} pieces, {state_size(cap) * 8} bytes")
    for name, guidance in (("Python", TwoPhaseGuidance), ("compiled", CompiledGuidance)):
        model.marvin.TwoPhaseGuidance = guidance
        factor = max(fly_pattern(Config(), pattern="figure8", speed_m_s=1.0).realtime_factor for _ in range(5))
        print(f"fly --pattern figure8 with the {name} guidance: real-time factor {factor:.0f}")


def _timed(fn, rows, size, sp, vehicles, steps, m, flat, n, nxt) -> float:
    t0 = time.perf_counter()
    refused = fn(rows.ctypes.data, size, sp, vehicles, steps, m, flat.ctypes.data, n, nxt.ctypes.data)
    elapsed = time.perf_counter() - t0
    if refused:
        raise SystemExit(f"{refused} orders did not fit the ring of {piece_capacity(n)} pieces")
    return elapsed


if __name__ == "__main__":
    main()
