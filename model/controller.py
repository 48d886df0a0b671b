"""The control law: u = u^ff - K(Bz) (z - z^ref), then ``satura`` (and the cyclic's hold).

z is the state the law was designed on (:func:`model.linear.design_layout`):
the 11 plant states; for ``lqr`` and ``lqi`` also the five inputs the servos
apply (the servo lag, modelled here exactly as the plant has it:
``ua += alpha (u - ua)`` with the commands this controller sent); for ``lqi``
also the integrals of the x, y, z and yaw errors. The reference z^ref is the
guidance's trajectory point (position, velocity, attitude, yaw, yaw rate) and
u^ff the inputs that fly it (hover inputs plus the cyclic its attitude
changes need), so on a trajectory the gain works on small errors.

The yaw error is normalised so the turn is always the shorter one (the
source's ``o_diff``). The horizontal position and velocity errors are limited
in magnitude (``ControlParams.max_position_error_mm`` and
``max_velocity_error_mm_s``) before the gain is applied, as in nested
saturation: the helicopter's horizontal axes are a chain of four integrators
(rate -> attitude -> velocity -> position) that no saturated linear feedback
stabilises globally; with bounded outer errors the attitude loop always has
authority left, so an upset is recovered at a bounded tilt instead of
diverging. They are a safety net: a tracked trajectory's errors stay far
inside them. Anti-windup: the integrals do not grow while an input
saturates (or while told not to, e.g. on the ground) and are bounded
(``max_integral_mm_s``, ``max_integral_yaw_steps_s``). The cyclic's integer
commands hold their last value while the clamped command is within
``ControlParams.cyclic_hold_units`` of it (laws with the lag's states).

With :class:`~model.kappa.ExactKappa` the gain is never formed: the (x, y),
(vx, vy) and integral pairs are rotated into the heading frame and
multiplied by K(0), compiled to straight-line code -- the same numbers, a
fraction of the work.
"""

from __future__ import annotations

import math
import operator

from model.kappa import ExactKappa, Kappa
from model.params import ControlParams, HelicopterParams
from model.units import W360, sincos_steps

__all__ = ["satura", "compile_law", "LqrController", "NEGLIGIBLE_GAIN", "take_law_settings"]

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


_CYCLIC = (1, 2)
"""The inputs the hold applies to: spx, spy."""


def compile_law(K0, layout, bounds, alpha: float, period_s: float, max_position_error_mm: float,
                max_velocity_error_mm_s: float, max_integral_mm_s: float, max_integral_yaw_steps_s: float,
                cyclic_hold: float = 0.0):
    """The whole control law with kappa's closed form, as one straight-line function.

    ``law(state, reference, feedforward, servos, integrals, integrate, last) -> (inputs, clamped)``
    does what :meth:`LqrController.actuation` does with a generic K -- bounded
    errors, the yaw the short way round, the (x, y)-like pairs rotated into
    the heading frame, ``satura(u^ff - K(0) d)``, the cyclic held at ``last``
    (the previous command) while within ``cyclic_hold`` of it, then the servo
    model and the integrals (anti-windup) updated in place -- with K(0), the bounds and
    the limits inlined: the control law runs every period, and written out
    this way it costs a fraction of the generic path (a test checks the two
    agree). Gains smaller than NEGLIGIBLE_GAIN times the largest gain of
    their row are rounding residues (exact zeros of the decoupled axes) and
    are left out.
    """
    n = layout.size
    lag, integral = n > 11, n > 16
    r = repr
    L = ["def law(state, ref, f, ua, integ, integrate, last):",
         "    x, y, z, vx, vy, vz, bx, by, bz, wz, wr = state",
         "    rx, ry, rz, rvx, rvy, rvz, rbx, rby, rbz, rwz, rwr = ref",
         "    ex = x - rx", "    ey = y - ry", "    n2 = ex * ex + ey * ey",
         f"    if n2 > {r(max_position_error_mm ** 2)}:",
         f"        k = {r(float(max_position_error_mm))} / sqrt(n2)", "        ex *= k", "        ey *= k",
         "    evx = vx - rvx", "    evy = vy - rvy", "    n2 = evx * evx + evy * evy",
         f"    if n2 > {r(max_velocity_error_mm_s ** 2)}:",
         f"        k = {r(float(max_velocity_error_mm_s))} / sqrt(n2)", "        evx *= k", "        evy *= k",
         "    d8 = bz - rbz",
         f"    if d8 > {r(_HALF)} or d8 <= {r(-_HALF)}:", f"        d8 = remainder(d8, {r(float(W360))})",
         "    s, c = sincos_steps(bz)",
         "    d0 = c * ex + s * ey", "    d1 = c * ey - s * ex", "    d2 = z - rz",
         "    d3 = c * evx + s * evy", "    d4 = c * evy - s * evx", "    d5 = vz - rvz",
         "    d6 = bx - rbx", "    d7 = by - rby", "    d9 = wz - rwz", "    d10 = wr - rwr",
         "    f0, f1, f2, f3, f4 = f"]
    if lag:
        L += [f"    d{11 + i} = ua[{i}] - f{i}" for i in range(5)]
    if integral:
        L += ["    ix, iy, iz, iyaw = integ", "    d16 = c * ix + s * iy", "    d17 = c * iy - s * ix",
              "    d18 = iz", "    d19 = iyaw"]
    L.append("    clamped = False")
    for i, row in enumerate(K0):
        row = [float(k) for k in row]
        scale = max(abs(k) for k in row)
        terms = [f"{k!r} * d{j}" for j, k in enumerate(row) if abs(k) > NEGLIGIBLE_GAIN * scale]
        lo, hi = bounds[i]
        L += [f"    u{i} = f{i} - ({' + '.join(terms) or '0.0'})",
              f"    if u{i} < {lo!r}:", f"        u{i} = {lo!r}", "        clamped = True",
              f"    elif u{i} > {hi!r}:", f"        u{i} = {hi!r}", "        clamped = True",
              f"    o{i} = int(u{i} + 0.5) if u{i} >= 0 else -int(0.5 - u{i})"]
        if cyclic_hold > 0 and i in _CYCLIC:
            L += [f"    if abs(u{i} - last[{i}]) < {float(cyclic_hold)!r}:", f"        o{i} = last[{i}]"]
    if lag:
        L += [f"    ua[{i}] += {r(float(alpha))} * (o{i} - ua[{i}])" for i in range(5)]
    if integral:
        T = float(period_s)
        lim, ylim = float(max_integral_mm_s), float(max_integral_yaw_steps_s)
        L += ["    if integrate and not clamped:",
              f"        ix += {r(T)} * ex", f"        iy += {r(T)} * ey", "        n2 = ix * ix + iy * iy",
              f"        if n2 > {r(lim * lim)}:", f"            k = {r(lim)} / sqrt(n2)",
              "            ix *= k", "            iy *= k",
              f"        iz += {r(T)} * d2", f"        iyaw += {r(T)} * d8",
              "        integ[0] = ix", "        integ[1] = iy",
              f"        integ[2] = {r(lim)} if iz > {r(lim)} else {r(-lim)} if iz < {r(-lim)} else iz",
              f"        integ[3] = {r(ylim)} if iyaw > {r(ylim)} else {r(-ylim)} if iyaw < {r(-ylim)} else iyaw"]
    L.append(f"    return [{', '.join(f'o{i}' for i in range(len(K0)))}], clamped")
    namespace: dict = {"sqrt": math.sqrt, "sincos_steps": sincos_steps, "remainder": math.remainder}
    exec(compile("\n".join(L) + "\n", "<lqr law>", "exec"), namespace)
    return namespace["law"]


def _limited(a: float, b: float, limit: float) -> tuple[float, float]:
    """The pair (a, b) scaled down to magnitude ``limit`` if longer, direction kept."""
    norm = math.hypot(a, b)
    if norm > limit:
        scale = limit / norm
        return a * scale, b * scale
    return a, b


def take_law_settings(law, params: HelicopterParams, kappa: Kappa, period_s: float,
                      control: ControlParams | None) -> ControlParams:
    """Set on ``law`` (a controller, Python or compiled) what it flies by: kappa and its layout, the
    period, the servo lag, the error and integral bounds, u^h and the input bounds; the control
    settings used (``control``, or the defaults of kappa's law)."""
    control = control or ControlParams(law=kappa.layout.law)
    law.kappa = kappa
    law.layout = kappa.layout
    law.period_s = period_s
    law.alpha = params.servo_alpha
    law.max_position_error_mm = control.max_position_error_mm
    law.max_velocity_error_mm_s = control.max_velocity_error_mm_s
    law.max_integral_mm_s = control.max_integral_mm_s
    law.max_integral_yaw_steps_s = control.max_integral_yaw_steps_s
    law.u_hover = params.hover_inputs
    law.bounds = params.input_bounds
    law.cyclic_hold = control.cyclic_hold_units if kappa.layout.size > 11 else 0.0
    return control


class LqrController:
    """u = satura(u^ff - kappa(Bz) (z - z^ref)) on the design state of ``kappa.layout``.

    ``servos`` is the controller's model of the inputs the servos apply (the
    lag states), ``integrals`` the four error integrals (model frame: x, y in
    mm s, z in mm s, yaw in steps s), ``command`` the last command sent (5
    inputs, the law's integers or the idle inputs on the ground: the cyclic's
    hold compares with it, and the airframe sends it). Call :meth:`reset` when the
    servos' positions are known afresh (on the ground) -- it also clears the
    integrals.
    """

    def __init__(self, params: HelicopterParams, kappa: Kappa, period_s: float,
                 control: ControlParams | None = None, servos=None) -> None:
        control = take_law_settings(self, params, kappa, period_s, control)
        self._lag = self.layout.size > 11
        self._integral = self.layout.size > 16
        self._law = (compile_law(kappa.K0, self.layout, self.bounds, self.alpha, period_s,
                                 self.max_position_error_mm, self.max_velocity_error_mm_s,
                                 self.max_integral_mm_s, self.max_integral_yaw_steps_s, self.cyclic_hold)
                     if isinstance(kappa, ExactKappa) else None)
        self.saturated = False
        self.reset(self.u_hover if servos is None else servos)

    def reset(self, servos) -> None:
        """The servos stand at ``servos`` (5 inputs), commanded there; the integrals start from zero."""
        self.servos = [float(v) for v in servos]
        self.integrals = [0.0, 0.0, 0.0, 0.0]
        self.command = satura(self.servos, self.bounds)[0]

    def reset_on_ground(self, command) -> None:
        """The controller is off and ``command`` goes to the servos: follow them, forget the integrals."""
        a = self.alpha
        ua = self.servos
        for i in range(5):
            ua[i] += a * (command[i] - ua[i])
        integ = self.integrals
        integ[0] = integ[1] = integ[2] = integ[3] = 0.0
        self.command = list(command)

    def actuation(self, state, reference, feedforward=None, integrate: bool = True) -> list[int]:
        """Integer inputs for ``state`` tracking ``reference`` (both 11 values, STATE_NAMES order).

        ``feedforward``: the 5 inputs that fly the reference (default u^h).
        ``integrate``: whether the integrals may grow this step (not on the ground).
        """
        f = self.u_hover if feedforward is None else feedforward
        if self._law is not None:
            out, self.saturated = self._law(state, reference, f, self.servos, self.integrals, integrate,
                                            self.command)
            self.command = out
            return list(out)
        x, y, z, vx, vy, vz, bx, by, bz, wz, wr = state
        rx, ry, rz, rvx, rvy, rvz, rbx, rby, rbz, rwz, rwr = reference
        ex, ey = _limited(x - rx, y - ry, self.max_position_error_mm)
        evx, evy = _limited(vx - rvx, vy - rvy, self.max_velocity_error_mm_s)
        ez = z - rz
        eyaw = bz - rbz
        if eyaw > _HALF or eyaw <= -_HALF:
            eyaw = math.remainder(eyaw, W360)
        d = [ex, ey, ez, evx, evy, vz - rvz, bx - rbx, by - rby, eyaw, wz - rwz, wr - rwr]
        ua = self.servos
        if self._lag:
            d += [ua[0] - f[0], ua[1] - f[1], ua[2] - f[2], ua[3] - f[3], ua[4] - f[4]]
        integ = self.integrals
        if self._integral:
            d += integ
        rows = self.kappa.gain(bz).tolist()
        u = [f[i] - sum(map(_mul, rows[i], d)) for i in range(5)]
        out, clamped = satura(u, self.bounds)
        self.saturated = clamped
        hold, last = self.cyclic_hold, self.command
        if hold > 0:
            for i in _CYCLIC:
                lo, hi = self.bounds[i]
                if abs(min(max(u[i], lo), hi) - last[i]) < hold:
                    out[i] = last[i]
        self.command = list(out)
        if self._lag:
            a = self.alpha
            ua[0] += a * (out[0] - ua[0])
            ua[1] += a * (out[1] - ua[1])
            ua[2] += a * (out[2] - ua[2])
            ua[3] += a * (out[3] - ua[3])
            ua[4] += a * (out[4] - ua[4])
        if self._integral and integrate and not clamped:
            T = self.period_s
            lim = self.max_integral_mm_s
            ix, iy = _limited(integ[0] + T * ex, integ[1] + T * ey, lim)
            iz = integ[2] + T * ez
            iyaw = integ[3] + T * eyaw
            ylim = self.max_integral_yaw_steps_s
            integ[0], integ[1] = ix, iy
            integ[2] = lim if iz > lim else -lim if iz < -lim else iz
            integ[3] = ylim if iyaw > ylim else -ylim if iyaw < -ylim else iyaw
        return out
