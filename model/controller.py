"""The LQR control law u = u^h - K(Bz) (x - x^h), then ``satura``.

The yaw error is normalised so the turn is always the shorter one (the
source's ``o_diff``). With :class:`~model.kappa.ExactKappa` the gain is never
formed: the (x, y) and (vx, vy) errors are rotated into the heading frame and
multiplied by K(0) -- the same numbers, a fraction of the work.
"""

from __future__ import annotations

import math
import operator

from model.kappa import ExactKappa, Kappa
from model.params import HelicopterParams
from model.units import W360

__all__ = ["satura", "LqrController"]

_RAD_PER_STEP = 2.0 * math.pi / W360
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
        out.append(int(math.floor(value + 0.5)) if value >= 0 else -int(math.floor(-value + 0.5)))
    return out, clamped


class LqrController:
    """u = satura(u^h - kappa(Bz) (x - x^h)) for the 11 states (STATE_NAMES order)."""

    def __init__(self, params: HelicopterParams, kappa: Kappa) -> None:
        self.kappa = kappa
        self.u_hover = params.hover_inputs
        self.bounds = params.input_bounds
        self._exact_rows = ([list(map(float, row)) for row in kappa.K0]
                            if isinstance(kappa, ExactKappa) else None)
        self.saturated = False

    def actuation(self, state, reference) -> list[int]:
        """Integer inputs for ``state`` tracking ``reference`` (both 11 values)."""
        d = list(map(operator.sub, state, reference))
        dyaw = d[8]
        if dyaw > _HALF or dyaw <= -_HALF:
            d[8] = math.remainder(dyaw, W360)
        rows = self._exact_rows
        if rows is not None:
            psi = state[8] * _RAD_PER_STEP
            c, s = math.cos(psi), math.sin(psi)
            ex, ey, evx, evy = d[0], d[1], d[3], d[4]
            d[0], d[1] = c * ex + s * ey, c * ey - s * ex
            d[3], d[4] = c * evx + s * evy, c * evy - s * evx
        else:
            rows = self.kappa.gain(state[8]).tolist()
        uh = self.u_hover
        u = [uh[i] - sum(map(_mul, rows[i], d)) for i in range(5)]
        out, self.saturated = satura(u, self.bounds)
        return out
