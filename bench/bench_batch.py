"""Benchmark of the batch engine: numbers only, no pass/fail on time.

Prints, at N vehicles (default 10,000) on one core:

* vehicle-steps/s of the full vehicle (model + controller + guidance + the
  DSP's waypoint sequencing) flying the 8 m figure-eight at 1 m/s, with and
  without the online tracking-error measurement (distance to the 65-point
  polyline every step);
* the same step written in numpy (the plant and the control law only, with
  the control law's summation order kept so it can agree with the scalar
  path): why the engine is a C kernel;
* bytes per vehicle (the arrays the engine holds, over N);
* two worker processes (each its own N vehicles) against one: the speed-up.

    python bench/bench_batch.py [--count 10000] [--steps 400]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from model.units import RAD_PER_STEP  # noqa: E402
from sitl.core.batch import BatchFlight  # noqa: E402
from sitl.runtime.config import Config  # noqa: E402
from tools.patterns import pattern_points  # noqa: E402


def figure8_batch(count: int, track: bool, config: Config | None = None) -> BatchFlight:
    c = config or Config()
    alt = c.guidance.takeoff_height_mm
    pts = pattern_points("figure8", 8000.0, alt)
    path = np.array([(0.0, 0.0, alt)] + list(pts))
    return BatchFlight(c.model, count, control=c.control, guidance=c.guidance, period_s=c.period_s,
                       waypoints=[(x, y, z, 0.0, None) for x, y, z in pts], speeds_mm_s=1000.0, timeouts_s=300.0,
                       takeoff_height_mm=alt, buffer_capacity=c.dsp.buffer_capacity,
                       default_speed_mm_s=c.dsp.default_speed_mm_s, path_mm=path, track=track)


def rate(count: int, steps: int, track: bool) -> tuple[float, int]:
    """Vehicle-steps/s over the first ``steps`` periods (take-off and the figure-eight), and bytes held."""
    b = figure8_batch(count, track)
    b.step()  # warm (the kernel is loaded)
    done = 0
    t0 = time.process_time()  # CPU seconds of this process: the machine's other load does not count
    for _ in range(steps):
        done += b.step()
    wall = time.process_time() - t0
    return done / wall, b.bytes_per_vehicle * count


def numpy_rate(count: int, steps: int) -> float:
    """The plant and the exact-kappa control law in numpy (per-term sums in the scalar order), steps/s."""
    c = Config()
    p = c.model
    T = c.period_s
    from sitl.core.batch import _gain, _plant_constants

    k = _plant_constants(p, T)
    K = _gain(p, T, c.control)
    n = count
    x = np.zeros((13, n))
    x[12] = p.E6
    x[2] = 3000.0
    ua = np.tile(np.array(p.hover_inputs)[:, None], (1, n))
    ref = np.zeros((11, n))
    ref[2] = 3000.0
    ref[10] = p.E6
    lo = np.array([b[0] for b in p.input_bounds], float)[:, None]
    hi = np.array([b[1] for b in p.input_bounds], float)[:, None]
    uh = np.array(p.hover_inputs)[:, None]
    t0 = time.process_time()
    for _ in range(steps):
        X, Y, Z, VX, VY, VZ, BX, BY, BZ, WX, WY, WZ, WR = x
        psi = BZ * RAD_PER_STEP
        cs, sn = np.cos(psi), np.sin(psi)
        ex, ey = X - ref[0], Y - ref[1]
        norm = np.hypot(ex, ey)
        scale = np.where(norm > 400.0, 400.0 / np.maximum(norm, 1e-300), 1.0)
        ex, ey = ex * scale, ey * scale
        evx, evy = VX - ref[3], VY - ref[4]
        d = [cs * ex + sn * ey, cs * ey - sn * ex, Z - ref[2], cs * evx + sn * evy, cs * evy - sn * evx,
             VZ - ref[5], BX, BY, np.remainder(BZ - ref[8] + 2048, 4096) - 2048, WZ, WR - ref[10]]
        u = np.empty((5, n))
        for r in range(5):
            acc = K[r, 0] * d[0]
            for j in range(1, 11):
                if K[r, j]:
                    acc = acc + K[r, j] * d[j]
            u[r] = uh[r, 0] - acc
        u = np.clip(u, lo, hi)
        u = np.where(u >= 0, np.floor(u + 0.5), -np.floor(0.5 - u))
        ua += k["ALPHA"] * (u - ua)
        spc, spx, spy, sph, sth = ua
        wr_ratio = WR / k["E1"]
        WR = WR + k["K1"] * sth - k["K2"] * wr_ratio * wr_ratio * spc
        VZ = VZ + spc * k["C_LIFT"] * WR - k["GT"]
        Z = Z + VZ * T
        WX, WY = spx * k["RX"], spy * k["RY"]
        WZ = WZ + (WR * (spc - k["E7"]) * k["C_YAW_COL"] + (sph - k["E8"]) * k["C_YAW_TAIL"])
        ground = Z <= 0.0
        Z, VZ, WX, WY, WZ = (np.where(ground, 0.0, v) for v in (Z, VZ, WX, WY, WZ))
        bx, by = BX + WX * T, BY + WY * T
        BZ = BZ + WZ * T
        rot = WZ * T * RAD_PER_STEP
        sa, ca = np.sin(rot), np.cos(rot)
        BX, BY = by * sa + bx * ca, by * ca - bx * sa
        axh = RAD_PER_STEP * BY * k["G"]
        ayh = -RAD_PER_STEP * BX * k["G"] - (sph - k["SPH_NEUTRAL"]) * k["C_SIDE"]
        yaw = BZ * RAD_PER_STEP
        sy, cy = np.sin(yaw), np.cos(yaw)
        VX = np.where(ground, 0.0, VX + (axh * cy - ayh * sy) * T)
        VY = np.where(ground, 0.0, VY + (axh * sy + ayh * cy) * T)
        x = np.stack([X + VX * T, Y + VY * T, Z, VX, VY, VZ, BX, BY, BZ, WX, WY, WZ, WR])
    return n * steps / (time.process_time() - t0)


def _worker(args) -> tuple[int, float, float]:
    """Vehicle-steps done and the wall interval (start, end) they took, in one worker process."""
    count, steps = args
    b = figure8_batch(count, False)
    b.step()
    done = 0
    t0 = time.time()
    for _ in range(steps):
        done += b.step()
    return done, t0, time.time()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=10_000, help="vehicles (default 10000)")
    parser.add_argument("--steps", type=int, default=400, help="control periods timed (default 400 = 20 s)")
    args = parser.parse_args()
    n, steps = args.count, args.steps
    print(f"batch engine, N = {n}, {steps} control periods of the 8 m figure-eight at 1 m/s, one core")
    full, held = rate(n, steps, track=False)
    print(f"  full vehicle (model + controller + guidance + sequencing):   {full / 1e6:6.2f} M vehicle-steps/s")
    tracked, _ = rate(n, steps, track=True)
    print(f"  the same with the online tracking error (65-point polyline): {tracked / 1e6:6.2f} M vehicle-steps/s")
    np_rate = numpy_rate(n, max(20, steps // 10))
    print(f"  numpy, plant + control law only (no guidance):              {np_rate / 1e6:6.2f} M vehicle-steps/s")
    print(f"  memory: {held / n:.0f} bytes per vehicle ({held / 1e6:.1f} MB for {n})")
    ctx = multiprocessing.get_context("spawn")
    throughput = {}
    for workers in (1, 2):
        with ctx.Pool(workers) as pool:
            parts = pool.map(_worker, [(n, steps)] * workers)
        span = max(p[2] for p in parts) - min(p[1] for p in parts)  # wall time: the workers share the machine
        throughput[workers] = sum(p[0] for p in parts) / span
    print(f"  wall-clock throughput: one worker process {throughput[1] / 1e6:.2f} M/s, two "
          f"{throughput[2] / 1e6:.2f} M/s: x{throughput[2] / throughput[1]:.2f}")
    load = os.getloadavg()[0]
    print(f"  (rates above are per CPU second; cores here: {os.cpu_count()}, load average now {load:.1f})")
    return 0 if math.isfinite(full) else 1


if __name__ == "__main__":
    sys.exit(main())
