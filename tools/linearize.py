"""``sitl-tools linearize``: the hover point and the linearised model at a yaw (the source's lin0/lin).

Prints the operating point x^h, u^h; A, B, C, D (exact Jacobians of one
step, :func:`model.linear.linearize`); the eigenvalues of A; the source's
controllability/observability study -- the ranks of M = [B AB .. A^10 B]
(state controllability), Ms = [CB CAB .. CA^10 B D] (output
controllability) and N = [C; CA; ..; CA^10] (observability); the LQR gain at
that yaw with its closed-loop spectral radius; and how far the parameters
are from the hover equations. ``--json`` prints all of it as one object
(the matrices as lists of rows), which ``sitl-tools validate-linear
--matrices`` reads back.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tools._common import add_design_args, design_config, finite

__all__ = ["add_arguments", "run", "linearization_report"]


def linearization_report(config, yaw_steps: float) -> dict:
    """Everything the subcommand prints, as plain data."""
    from model.kappa import weights
    from model.linear import controllability_ranks, design_ab, design_layout, linearize
    from model.lqr import closed_loop_spectral_radius, lqr_gain
    from model.params import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES

    lin = linearize(config.model, config.period_s, yaw_steps)
    ranks = controllability_ranks(lin)
    eig = np.linalg.eigvals(lin.A)
    eig = eig[np.lexsort((eig.imag, -np.abs(eig)))]
    Q, R, N = weights(config.control)
    law = config.control.law
    try:
        A_design, B_design = design_ab(config.model, config.period_s, yaw_steps, law)
        K = lqr_gain(A_design, B_design, Q, R, N)
        radius = closed_loop_spectral_radius(A_design, B_design, K)
        K_list = K.tolist()
    except (np.linalg.LinAlgError, ValueError):
        K_list, radius = None, None
    return {
        "yaw_steps": float(yaw_steps), "period_s": config.period_s,
        "state_names": list(STATE_NAMES), "input_names": list(INPUT_NAMES),
        "output_names": list(OUTPUT_NAMES),
        "x_hover": lin.x_hover.tolist(), "u_hover": lin.u_hover.tolist(),
        "A": lin.A.tolist(), "B": lin.B.tolist(), "C": lin.C.tolist(), "D": lin.D.tolist(),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "ranks": ranks,
        "controllable": ranks["M"] == lin.A.shape[0],
        "output_controllable": ranks["Ms"] == lin.C.shape[0],
        "observable": ranks["N"] == lin.A.shape[0],
        "law": law, "design_states": list(design_layout(law).names),
        "K": K_list, "closed_loop_spectral_radius": radius,
        "hover_residuals": config.model.hover_residuals(),
    }


def _matrix(name: str, M, rows, cols) -> str:
    M = np.asarray(M)
    cells = [[("0" if v == 0 else f"{v:.4g}") for v in row] for row in M]
    width = max(6, max(len(c) for row in cells for c in row) + 1, max(len(c) for c in cols) + 1)
    lines = [f"{name} ({M.shape[0]}x{M.shape[1]}):", "      " + "".join(f"{c:>{width}}" for c in cols)]
    for r, row in zip(rows, cells):
        lines.append(f"  {r:<4}" + "".join(f"{c:>{width}}" for c in row))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("--yaw", type=finite, default=0.0, metavar="STEPS",
                        help="heading of the hover point, steps from North counter-clockwise "
                             "(W360 = 4096 per turn; default 0, as lin0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_design_args(parser)


def run(args: argparse.Namespace) -> int:
    config = design_config(args)
    rep = linearization_report(config, args.yaw)
    if args.json:
        print(json.dumps(rep))
        return 0
    S, U, Y = rep["state_names"], rep["input_names"], rep["output_names"]
    print(f"Hover point at yaw {args.yaw:g} steps ({args.yaw * 360 / 4096:g} deg), "
          f"period {config.period_s * 1e3:g} ms:")
    print("  x^h: " + "  ".join(f"{n} {v:g}" for n, v in zip(S, rep["x_hover"])))
    print("  u^h: " + "  ".join(f"{n} {v:.6g}" for n, v in zip(U, rep["u_hover"])))
    print()
    print(_matrix("A", rep["A"], S, S))
    print(_matrix("B", rep["B"], S, U))
    print(_matrix("C", rep["C"], Y, S))
    print(_matrix("D", rep["D"], Y, U))
    print()
    eig = ", ".join(f"{re:.6g}" if im == 0 else f"{re:.6g}{im:+.3g}j" for re, im in rep["eigenvalues"])
    print(f"eigenvalues of A: {eig}")
    r = rep["ranks"]
    n, p = len(S), len(Y)
    print(f"rank M  = {r['M']:>2} of {n}: {'controllable' if rep['controllable'] else 'NOT controllable'}")
    print(f"rank Ms = {r['Ms']:>2} of {p}: "
          f"{'output controllable' if rep['output_controllable'] else 'NOT output controllable'}")
    print(f"rank N  = {r['N']:>2} of {n}: {'observable' if rep['observable'] else 'NOT observable'}")
    print()
    if rep["K"] is None:
        print("LQR: no stabilising solution for the configured weights")
    else:
        print(_matrix(f"K (LQR gain of the {rep['law']} law, [control] q, r, qi)", rep["K"], U,
                      rep["design_states"]))
        print(f"closed-loop spectral radius max|eig(A - B K)| on the {rep['law']} design model "
              f"(with the servo lag's states where the law has them) = {rep['closed_loop_spectral_radius']:.6f}")
    res = rep["hover_residuals"]
    print("hover equations: " + ", ".join(f"{k} {v:.3g}" for k, v in res.items())
          + ("  (consistent)" if all(abs(v) < 1e-9 for v in res.values()) else "  (NOT consistent)"))
    return 0
