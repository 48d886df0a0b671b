"""Time to build the full kappa table (``sitl-tools gains``): the source needed more than 10 minutes.

Run ``OPENBLAS_NUM_THREADS=1 python bench/bench_gains.py``. Prints the median of
``--repeat`` runs of :func:`model.kappa.build_gain_table` over all 2049 yaws of
0..W360/2 (including the 16 parity probes and the constant/parity analysis):

a. ``--method table``: one independent Riccati solve per yaw, all yaws at once
   with the vectorised doubling solver (:func:`model.lqr.lqr_gains`);
b. ``--method exact``: the closed form K(0) T(psi) (one solve);
c. before: one ``scipy.linalg.solve_discrete_are`` call per yaw (``solver=lqr_gain``);
d. the reference: one ``control.dlqr`` call per yaw (what the tests compare with),
   timed on a sample and scaled to 2049 + 32 solves.

Also: the closed-form check the subcommand runs before writing, and writing the
C header. No pass/fail: numbers to compare (goals: a < 1 s, b < 20 ms).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from model.kappa import PARITY_PROBES, build_gain_table, weights  # noqa: E402
from model.kappa_file import KappaFile  # noqa: E402
from model.linear import linearize  # noqa: E402
from model.lqr import lqr_gain  # noqa: E402
from model.params import ControlParams, HelicopterParams  # noqa: E402


def median_time(fn, repeat: int) -> float:
    fn()  # warm up imports and caches
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--skip-slow", action="store_true", help="skip (c) and (d)")
    args = parser.parse_args()
    p, T = HelicopterParams(), 0.05
    Q, R, N = weights(ControlParams())
    n = 2049 + 2 * len(PARITY_PROBES)
    t_table = median_time(lambda: build_gain_table(p, T, Q, R, N, method="table"), args.repeat)
    t_exact = median_time(lambda: build_gain_table(p, T, Q, R, N, method="exact"), args.repeat)
    print(f"full table (2049 yaws), median of {args.repeat}:")
    print(f"  a. --method table (vectorised doubling, {n} solves): {t_table * 1e3:8.1f} ms")
    print(f"  b. --method exact (closed form, 1 solve):             {t_exact * 1e3:8.2f} ms")
    if not args.skip_slow:
        t_old = median_time(lambda: build_gain_table(p, T, Q, R, N, solver=lqr_gain), max(1, args.repeat // 2))
        print(f"  c. before: solve_discrete_are per yaw:                {t_old * 1e3:8.1f} ms "
              f"(a is x{t_old / t_table:.1f} faster)")
        try:
            import control
        except ImportError:
            print("  d. control.dlqr per yaw: python-control not installed")
        else:
            lins = [linearize(p, T, float(y)) for y in range(0, 2049, 16)]
            t0 = time.perf_counter()
            for lin in lins:
                control.dlqr(lin.A, lin.B, Q, R)
            per = (time.perf_counter() - t0) / len(lins)
            print(f"  d. control.dlqr per yaw ({per * 1e3:.2f} ms a call):        {per * n * 1e3:8.1f} ms")
    from tools.gains import check_closed_form
    from tools.header import render_header

    table = build_gain_table(p, T, Q, R, N)
    t_check = median_time(lambda: check_closed_form(table, p, T, Q, R, N=N), args.repeat)
    kf = KappaFile(table=table, params=p, period_s=T, Q=Q, R=R, method="table", step=1, N=N)
    t_header = median_time(lambda: render_header(kf), args.repeat)
    print(f"  closed-form check of the table (4096 yaws):           {t_check * 1e3:8.2f} ms")
    varying = int((~table.constant).sum())
    print(f"  rendering Kis.h ({varying} x 2049 gains, law {ControlParams().law}):         {t_header * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
