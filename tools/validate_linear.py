"""``sitl-tools validate-linear``: is the linearisation right? (the source's sim_discreto.mdl)

Around hover, each input in turn gets a small doublet (+a for ``--pulse``
seconds, -a as long, then back to hover); the nonlinear model
(:class:`model.helicopter.HelicopterModel`, servo lag included) and the
linear one (x' = A x + B u, y = C x + D u, driven by the same *applied*
inputs the lag produced) fly it side by side for ``--horizon`` seconds.

For each input i and output o the relative difference is

    e[i, o] = max_t |y_nonlinear - y_linear| / max(max_t |y_nonlinear - y_hover|, 1e-3 s_o)

with s_o the largest response of output o to any input (so an output that
barely responds is judged against a floor, and a linear model predicting a
response where there is none is caught). Everything is flown twice, at
amplitude a and a/2. For a correct linearisation the difference is second
order: e is O(a) and halves with a. A wrong Jacobian leaves a first-order
difference that does not shrink. The check fails -- exit status 1 and a loud
message -- if the largest e exceeds ``--threshold`` (default 1 %: with the
default amplitudes a correct linearisation stays below 0.1 %, so anything
over 1 % is an error in the Jacobian, not nonlinearity), or if some e above
1e-9 (rounding) shrinks by less than a factor 1.5 when a halves.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from tools._common import add_design_args, design_config, finite, positive

__all__ = ["add_arguments", "run", "LinearValidation", "validate_linear", "DEFAULT_AMPLITUDES",
           "linear_model_from_json"]

DEFAULT_AMPLITUDES = (1.0, 1.0, 1.0, 0.02, 1.0)
"""Doublet amplitudes (servo units) of spc, spx, spy, sph, sth. The tail rotor's is small because
its yaw authority is large: a bigger doublet turns the heading enough for the frame rotation to be
visibly nonlinear."""

_ROUNDING = 1e-9  # relative differences below this are rounding, not modelling
_MIN_SHRINK = 1.5  # a second-order difference halves with the amplitude; a first-order one stays


@dataclass(frozen=True)
class LinearValidation:
    """Result of :func:`validate_linear`. ``rel`` and ``rel_half`` are e[i, o] (5 x 13) at the
    amplitude and at half of it; ``worst`` names the pair of the largest e."""

    yaw_steps: float
    rel: np.ndarray
    rel_half: np.ndarray
    max_rel: float
    worst: tuple[str, str]
    first_order: list[tuple[str, str]]
    threshold: float
    passed: bool

    def summary(self) -> str:
        verdict = "passed" if self.passed else "FAILED"
        text = (f"yaw {self.yaw_steps:g}: largest relative difference {self.max_rel:.3g} "
                f"({self.worst[1]} after a {self.worst[0]} doublet; threshold {self.threshold:g}): {verdict}")
        if self.first_order:
            text += ("\n  differences that do not shrink with the amplitude (first order: the Jacobian "
                     "is wrong): " + ", ".join(f"{o} from {i}" for i, o in self.first_order))
        return text


def _responses(params, period_s, lin, amplitudes, pulse_steps, steps):
    """(nonlinear deviations, linear outputs) per input: arrays (5, steps, 13)."""
    from model.helicopter import HelicopterModel
    from model.units import W360

    uh = np.array(params.hover_inputs, float)
    yaw = float(lin.yaw_steps)
    nl = np.zeros((5, steps, 13))
    li = np.zeros((5, steps, 13))
    for i in range(5):
        heli = HelicopterModel(params, period_s, z=1e6, yaw_steps=yaw, inputs=tuple(uh))
        y0 = np.array(heli.outputs())
        dx = np.zeros(11)
        for k in range(steps):
            u = uh.copy()
            u[i] += amplitudes[i] * (1.0 if k < pulse_steps else -1.0 if k < 2 * pulse_steps else 0.0)
            heli.step(tuple(u))
            du = np.array(heli.u_applied) - uh
            dx = lin.A @ dx + lin.B @ du
            li[i, k] = lin.C @ dx + lin.D @ du
            d = np.array(heli.outputs()) - y0
            d[8] = math.remainder(d[8], W360)
            nl[i, k] = d
    return nl, li


def _relative(nl, li):
    resp = np.max(np.abs(nl), axis=1)  # (5, 13)
    scale = np.max(resp, axis=0)  # per output
    denom = np.maximum(resp, 1e-3 * scale)
    err = np.max(np.abs(nl - li), axis=1)
    return np.where(denom > 0, err / np.where(denom > 0, denom, 1.0), np.where(err > 0, np.inf, 0.0))


def validate_linear(params, period_s: float, yaw_steps: float = 0.0, lin=None,
                    amplitudes=DEFAULT_AMPLITUDES, pulse_s: float = 1.0, horizon_s: float = 10.0,
                    threshold: float = 0.01) -> LinearValidation:
    """Compare ``lin`` (default: :func:`model.linear.linearize` at ``yaw_steps``) with the model."""
    from model.linear import linearize
    from model.params import INPUT_NAMES, OUTPUT_NAMES

    if lin is None:
        lin = linearize(params, period_s, yaw_steps)
    pulse = max(1, round(pulse_s / period_s))
    steps = max(2 * pulse + 1, round(horizon_s / period_s))
    amp = np.asarray(amplitudes, float)
    rel = _relative(*_responses(params, period_s, lin, amp, pulse, steps))
    rel_half = _relative(*_responses(params, period_s, lin, amp / 2, pulse, steps))
    i, o = np.unravel_index(int(np.argmax(rel)), rel.shape)
    max_rel = float(rel[i, o])
    stuck = (rel > _ROUNDING) & (rel < _MIN_SHRINK * rel_half)
    first_order = [(INPUT_NAMES[a], OUTPUT_NAMES[b]) for a, b in zip(*np.nonzero(stuck))]
    passed = bool(max_rel <= threshold and not first_order)
    return LinearValidation(float(lin.yaw_steps), rel, rel_half, max_rel,
                            (INPUT_NAMES[i], OUTPUT_NAMES[o]), first_order, threshold, passed)


def linear_model_from_json(path: str, period_s: float):
    """A LinearModel from the JSON of ``sitl-tools linearize --json`` (UserError if malformed)."""
    from model.linear import LinearModel
    from sitl.runtime.participant import UserError

    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise UserError(f"--matrices {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--matrices {path}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"--matrices {path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise UserError(f"--matrices {path}: expected the object sitl-tools linearize --json prints")
    shapes = {"A": (11, 11), "B": (11, 5), "C": (13, 11), "D": (13, 5), "x_hover": (11,), "u_hover": (5,)}
    arrays = {}
    for key, shape in shapes.items():
        try:
            a = np.array(data[key], dtype=float)
        except KeyError:
            raise UserError(f"--matrices {path}: missing {key!r}") from None
        except (TypeError, ValueError):
            raise UserError(f"--matrices {path}: {key!r} is not a matrix of numbers") from None
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise UserError(f"--matrices {path}: {key!r} must be {shape} finite numbers, got shape {a.shape}")
        arrays[key] = a
    yaw = data.get("yaw_steps", 0.0)
    period = data.get("period_s", period_s)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (yaw, period)):
        raise UserError(f"--matrices {path}: yaw_steps and period_s must be numbers")
    if not math.isclose(period, period_s, rel_tol=1e-9):
        raise UserError(f"--matrices {path}: linearised for a {period * 1e3:g} ms period, the "
                        f"configuration's is {period_s * 1e3:g} ms (use --period)")
    return LinearModel(yaw_steps=float(yaw), period_s=float(period), **arrays)


def _amplitudes(text: str) -> tuple[float, ...]:
    parts = text.split(",")
    if len(parts) != 5:
        raise argparse.ArgumentTypeError("give 5 amplitudes: spc,spx,spy,sph,sth")
    values = tuple(positive(p) for p in parts)
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("--yaw", type=finite, action="append", metavar="STEPS",
                        help="heading of the hover point (repeatable; default 0 and 700: a generic "
                             "heading exercises both the sine and cosine terms)")
    parser.add_argument("--matrices", metavar="FILE.json",
                        help="validate this linearisation (the JSON of sitl-tools linearize --json) "
                             "instead of the built-in one")
    parser.add_argument("--amplitudes", type=_amplitudes, default=DEFAULT_AMPLITUDES,
                        metavar="SPC,SPX,SPY,SPH,STH",
                        help="doublet amplitudes in servo units (default " +
                             ",".join(f"{a:g}" for a in DEFAULT_AMPLITUDES) + ")")
    parser.add_argument("--pulse", type=positive, default=1.0, metavar="S", help="doublet half-length (default 1 s)")
    parser.add_argument("--horizon", type=positive, default=10.0, metavar="S", help="simulated time per input (default 10 s)")
    parser.add_argument("--threshold", type=positive, default=0.01, metavar="REL",
                        help="largest relative difference allowed (default 0.01)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_design_args(parser)


def run(args: argparse.Namespace) -> int:
    from model.params import INPUT_NAMES, OUTPUT_NAMES

    config = design_config(args)
    if args.matrices:
        if args.yaw:
            from sitl.runtime.participant import UserError

            raise UserError("--yaw and --matrices exclude each other: the matrices carry their yaw")
        lin = linear_model_from_json(args.matrices, config.period_s)
        cases = [(lin.yaw_steps, lin)]
    else:
        cases = [(y, None) for y in (args.yaw or [0.0, 700.0])]
    results = [validate_linear(config.model, config.period_s, yaw, lin, amplitudes=args.amplitudes,
                               pulse_s=args.pulse, horizon_s=args.horizon, threshold=args.threshold)
               for yaw, lin in cases]
    ok = all(r.passed for r in results)
    if args.json:
        print(json.dumps({"passed": ok, "results": [
            {"yaw_steps": r.yaw_steps, "max_rel": r.max_rel, "worst": list(r.worst), "passed": r.passed,
             "threshold": r.threshold, "first_order": [list(p) for p in r.first_order],
             "rel": r.rel.tolist(), "rel_half_amplitude": r.rel_half.tolist()} for r in results]}))
    else:
        for r in results:
            print(f"relative difference, nonlinear vs linear, after a doublet on each input (yaw {r.yaw_steps:g}):")
            print("        " + " ".join(f"{n:>8}" for n in OUTPUT_NAMES))
            for i, name in enumerate(INPUT_NAMES):
                print(f"  {name:<4}  " + " ".join(f"{v:8.1e}" for v in r.rel[i]))
            print("  " + r.summary())
    if not ok:
        print("sitl-tools validate-linear: THE LINEARISATION IS WRONG: the linear model does not follow "
              "the nonlinear one around hover (see above)", file=sys.stderr)
        return 1
    return 0
