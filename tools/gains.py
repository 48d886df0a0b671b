"""``sitl-tools gains``: the kappa(yaw) table (the source's gnrKij + Kij), checked, in one file.

    sitl-tools gains --out kis.npz                    # one Riccati solve per yaw
    sitl-tools gains --out kis.npz --method exact     # the closed form K(0) T(psi)
    sitl --kappa-file kis.npz ...                     # fly it
    sitl-tools header kis.npz --out Kis.h             # the DSP's C header

K is tabulated over yaw 0..W360/2 (every ``--step`` steps), the gains that
do not vary are averaged, the parity of each one that does is detected
(:func:`model.kappa.build_gain_table`). Before anything is written the table
is checked against the closed form K(psi) = K(0) T(psi) at every tabulated
yaw and its opposite -- when Q is rotation-invariant; otherwise the closed
form does not apply and the parity check (which refuses a table that cannot
be extended by symmetry) is all there is. A failed check writes nothing and
exits with status 1. The file format is documented in ``model.kappa_file``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from tools._common import ProgressBar, add_design_args, design_config, output_path, positive

__all__ = ["add_arguments", "run", "ClosedFormCheck", "check_closed_form", "make_gains"]


@dataclass(frozen=True)
class ClosedFormCheck:
    """The table against K(0) T(psi): ``applies`` is False (with ``reason``) for a Q that is not
    rotation-invariant; ``max_rel`` is the largest difference relative to each row's largest gain."""

    applies: bool
    reason: str
    max_rel: float
    yaws: int
    passed: bool


def check_closed_form(table, params, period_s, Q, R, rel_tol: float = 1e-9, N=None) -> ClosedFormCheck:
    """Compare every tabulated yaw and its opposite with the closed form."""
    from model.kappa import ExactKappa, SymmetryError
    from model.units import W360

    try:
        exact = ExactKappa(params, period_s, Q, R, N=N)
    except SymmetryError as exc:
        return ClosedFormCheck(False, str(exc), float("nan"), 0, True)
    yaws = np.asarray(table.yaws)
    pos = exact.gains(yaws)
    neg = exact.gains(-yaws)
    flipped = np.where(table.parity < 0, -table.values, table.values)
    scale = np.max(np.abs(pos), axis=(0, 2))[None, :, None]
    scale = np.where(scale > 0, scale, 1.0)
    err = max(float(np.max(np.abs(table.values - pos) / scale)),
              float(np.max(np.abs(flipped - neg) / scale)))
    n = len(np.unique(np.mod(np.concatenate([yaws, -yaws]), W360)))
    return ClosedFormCheck(True, "", err, n, bool(err <= rel_tol))


def make_gains(config, *, method: str = "table", step: int = 1, rel_tol: float = 1e-9, progress=None):
    """Build the table for ``config`` (its [model], [control] weights and period) -> KappaFile."""
    from model.kappa import build_gain_table, weights
    from model.kappa_file import KappaFile

    Q, R, N = weights(config.control)
    table = build_gain_table(config.model, config.period_s, Q, R, N, step=step, rel_tol=rel_tol,
                             progress=progress, method=method)
    return KappaFile(table=table, params=config.model, period_s=config.period_s, Q=Q, R=R,
                     method=method, step=step, rel_tol=rel_tol, N=N)


def _step(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 1 <= value <= 2048:
        raise argparse.ArgumentTypeError(f"{text}: the table step must be in 1..2048")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("--out", required=True, metavar="FILE.npz", help="where to write the table")
    parser.add_argument("--step", type=_step, default=1, metavar="N",
                        help="tabulate every N yaw steps (default 1: all 2049 yaws of 0..W360/2; "
                             "coarser tables are interpolated linearly)")
    parser.add_argument("--method", choices=("table", "exact"), default="table",
                        help="table: one Riccati solve per yaw, as gnrKij (default); "
                             "exact: the closed form K(0) T(psi), one solve")
    parser.add_argument("--tol", type=positive, default=1e-9, metavar="REL",
                        help="tolerance of the constant/parity detection and of the closed-form "
                             "check, relative to each row's largest gain (default 1e-9)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    add_design_args(parser)


def _names(mask, states):
    from model.params import INPUT_NAMES

    return [f"K[{INPUT_NAMES[i]},{states[j]}]" for i, j in zip(*np.nonzero(mask))]


def run(args: argparse.Namespace) -> int:
    from model.kappa import SymmetryError
    from model.linear import layout_of_size
    from model.kappa_file import save_kappa_file
    from sitl.runtime.participant import UserError

    out = output_path(args.out, "--out")
    config = design_config(args)
    if config.sim.model != "marvin":
        print(f"sitl-tools gains: note: [sim] model is {config.sim.model!r}; the table is for the "
              "marvin model", file=sys.stderr)
    bar = ProgressBar(f"gains ({args.method})")
    t0 = time.perf_counter()
    try:
        kf = make_gains(config, method=args.method, step=args.step, rel_tol=args.tol, progress=bar)
    except SymmetryError as exc:
        print(f"sitl-tools gains: FAILED: {exc}; nothing written", file=sys.stderr)
        return 1
    except np.linalg.LinAlgError as exc:
        raise UserError(f"the configuration's LQR design has no solution: {exc}") from None
    build_s = time.perf_counter() - t0
    t = kf.table
    layout = layout_of_size(kf.Q.shape[0])
    states = layout.names
    check = check_closed_form(t, kf.params, kf.period_s, kf.Q, kf.R, args.tol, kf.N)
    varying = ~t.constant
    cols = sorted(set(np.nonzero(varying)[1].tolist()))
    summary = {
        "out": str(out), "method": args.method, "step": args.step, "yaws": len(t.yaws),
        "build_s": build_s, "period_ms": kf.period_s * 1e3,
        "constant": int(t.constant.sum()), "varying": int(varying.sum()),
        "law": layout.law, "states": list(states),
        "odd": _names(t.parity < 0, states), "even": _names(t.parity > 0, states),
        "varying_columns_as_source": cols == list(layout.yaw_columns),
        "closed_form_check": {"applies": check.applies, "reason": check.reason,
                              "max_rel": None if not check.applies else check.max_rel,
                              "yaws": check.yaws, "passed": check.passed},
        "written": False,
    }
    if check.passed:
        save_kappa_file(out, kf)
        summary["written"] = True
    if args.json:
        print(json.dumps(summary))
    else:
        from model.params import INPUT_NAMES

        print(f"gains: {len(t.yaws)} yaws 0..2048 (step {args.step}), method {args.method}, law "
              f"{layout.law} ({layout.size} design states): built in {build_s:.3f} s")
        print(f"  {summary['constant']} constant gains (averaged), {summary['varying']} vary with the yaw "
              f"(columns {', '.join(states[c] for c in cols)}"
              f"{': those the heading rotates, as the source says' if summary['varying_columns_as_source'] else ''})")
        print("  parity (+ even, - odd, . constant), columns in the order of the design states:")
        print("    " + " ".join(states))
        for i, name in enumerate(INPUT_NAMES):
            print(f"    {name:<4} " + "".join(".+-"[int(p)] for p in t.parity[i]))
        if check.applies:
            print(f"  closed-form check K(psi) = K(0) T(psi) at {check.yaws} yaws: max relative "
                  f"difference {check.max_rel:.2e} (tolerance {args.tol:g}): "
                  f"{'passed' if check.passed else 'FAILED'}")
        else:
            print(f"  closed-form check does not apply ({check.reason}); the parity check passed")
        if check.passed:
            print(f"  wrote {out}")
    if not check.passed:
        print(f"sitl-tools gains: FAILED: the table differs from the closed form by {check.max_rel:.3g} "
              f"(relative), more than {args.tol:g}; nothing written", file=sys.stderr)
        return 1
    return 0
