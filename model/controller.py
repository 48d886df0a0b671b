"""The LQR control law u = u^h - K(Bz) (x - x^h), then ``satura``.

The yaw error is normalised so the turn is always the shorter one (the
source's ``o_diff``). The horizontal position and velocity errors are limited
in magnitude (``ControlParams.max_position_error_mm`` and
``max_velocity_error_mm_s``) before the gain is applied, as in nested
saturation: the helicopter's horizontal axes are a chain of four integrators
(rate -> attitude -> velocity -> position) that no saturated linear feedback
stabilises globally; with bounded outer errors the attitude loop always has
authority left, so an overshoot or a stopped reference is recovered at a
bounded tilt instead of diverging. Inside the limits the law is the plain LQR. With :class:`~model.kappa.ExactKappa` the gain is never
formed: the (x, y) and (vx, vy) errors are rotated into the heading frame and
multiplied by K(0) -- the same numbers, a fraction of the work.
"""

from __future__ import annotations

import math
import operator

from model.kappa import ExactKappa, Kappa
from model.params import HelicopterParams
from model.units import RAD_PER_STEP, W360

__all__ = ["satura", "LqrController"]

_HALF = W360 / 2
_mul = operator.mul


def satura(u, bounds) -> tuple[list[int], bool]:
    """Clamp each input into its (min, max) and round it to the nearest integer.

    Returns the integer inputs and whether any of them had to be clamped.
    Halves round away from zero, as C's ``lround`` does.
    """
    out, clamped = [], False
    for value, (lo, hi) in zip(u, bounds):
        if value < lo:
            value, clamped = lo, True
        elif value > hi:
            value, clamped = hi, True
        # int() truncates towards zero, so this is floor(|v| + 0.5) with the sign of v
        out.append(int(value + 0.5) if value >= 0 else -int(0.5 - value))
    return out, clamped


NEGLIGIBLE_GAIN = 1e-12
"""Relative size below which a gain is a rounding residue of the Riccati solve, not a gain."""


def compile_feedback(K, u_hover, bounds):
    """A function ``(d0..d10) -> (inputs, clamped)``: ``satura(u^h - K d, bounds)`` with K inlined.

    The control law runs every period; written out as straight-line
    arithmetic -- the product, then the clamping and rounding of
    :func:`satura` input by input -- it costs a fraction of a generic
    matrix-vector product in Python (a test checks the two agree). Gains
    smaller than NEGLIGIBLE_GAIN times the largest gain of their row are
    rounding residues (exact zeros of the decoupled axes) and are left out.
    """
    lines = [f"def feedback({', '.join(f'd{j}' for j in range(11))}):", "    clamped = False"]
    for i, row in enumerate(K):
        row = [float(k) for k in row]
        scale = max(abs(k) for k in row)
        terms = [f"{k!r} * d{j}" for j, k in enumerate(row) if abs(k) > NEGLIGIBLE_GAIN * scale]
        lo, hi = bounds[i]
        lines += [f"    u{i} = {float(u_hover[i])!r} - ({' + '.join(terms) or '0.0'})",
                  f"    if u{i} < {lo!r}:", f"        u{i} = {lo!r}", "        clamped = True",
                  f"    elif u{i} > {hi!r}:", f"        u{i} = {hi!r}", "        clamped = True"]
    rounded = ", ".join(f"int(u{i} + 0.5) if u{i} >= 0 else -int(0.5 - u{i})" for i in range(len(K)))
    lines.append(f"    return [{rounded}], clamped")
    namespace: dict = {}
    exec(compile("\n".join(lines) + "\n", "<lqr feedback>", "exec"), namespace)
    return namespace["feedback"]


def _limited(a: float, b: float, limit: float) -> tuple[float, float]:
    """The error pair (a, b) scaled down to magnitude ``limit`` if longer, direction kept."""
    norm = math.hypot(a, b)
    if norm > limit:
        scale = limit / norm
        return a * scale, b * scale
    return a, b


class LqrController:
    """u = satura(u^h - kappa(Bz) (x - x^h)) for the 11 states (STATE_NAMES order)."""

    def __init__(self, params: HelicopterParams, kappa: Kappa,
                 max_position_error_mm: float = math.inf, max_velocity_error_mm_s: float = math.inf) -> None:
        self.kappa = kappa
        self.max_position_error_mm = max_position_error_mm
        self.max_velocity_error_mm_s = max_velocity_error_mm_s
        self.u_hover = params.hover_inputs
        self.bounds = params.input_bounds
        self._exact = (compile_feedback(kappa.K0, self.u_hover, self.bounds)
                       if isinstance(kappa, ExactKappa) else None)
        self.saturated = False

    def actuation(self, state, reference) -> list[int]:
        """Integer inputs for ``state`` tracking ``reference`` (both 11 values)."""
        x, y, z, vx, vy, vz, bx, by, bz, wz, wr = state
        rx, ry, rz, rvx, rvy, rvz, rbx, rby, rbz, rwz, rwr = reference
        ex, ey = _limited(x - rx, y - ry, self.max_position_error_mm)
        evx, evy = _limited(vx - rvx, vy - rvy, self.max_velocity_error_mm_s)
        eyaw = bz - rbz
        if eyaw > _HALF or eyaw <= -_HALF:
            eyaw = math.remainder(eyaw, W360)
        if self._exact is not None:
            psi = bz * RAD_PER_STEP
            c, s = math.cos(psi), math.sin(psi)
            out, self.saturated = self._exact(c * ex + s * ey, c * ey - s * ex, z - rz, c * evx + s * evy,
                                              c * evy - s * evx, vz - rvz, bx - rbx, by - rby, eyaw,
                                              wz - rwz, wr - rwr)
            return out
        d = (ex, ey, z - rz, evx, evy, vz - rvz, bx - rbx, by - rby, eyaw, wz - rwz, wr - rwr)
        rows = self.kappa.gain(bz).tolist()
        uh = self.u_hover
        out, self.saturated = satura([uh[i] - sum(map(_mul, rows[i], d)) for i in range(5)], self.bounds)
        return out
