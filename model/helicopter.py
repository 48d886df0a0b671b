"""The MARVIN-derived helicopter: one discrete step of the source's Ec 4.4.1-4.4.15.

The order of operations is the source's and matters: every line uses the
values the previous lines just updated (``model-notes.md``, "One simulation
step"). Units: mm, mm/s, steps, steps/s, rpm, servo units; the period in s.

Additions to the source's model (each zero-effect at hover in calm air, so the
hover equilibrium and u^h are the source's):

* **Drag on the airspeed.** The source has no air: the helicopter only
  accelerates by tilting. Here the air moves at ``wind_mm_s`` (model frame,
  set by the caller each step, :mod:`model.wind`) and every velocity update
  gets ``-drag_per_s * (v - wind) * T`` (``HelicopterParams.drag_per_s``, 1/s,
  the same on the three axes: a linear drag, like the speed-stability
  derivatives X_u, Y_v, Z_w of an identified small helicopter). The
  linearisation (:mod:`model.linear`) includes it.
* **The rotor does not turn backwards**: Ec 4.4.1 is clamped at Wr >= 0 (it
  only matters once the engine has failed and the rotor has spun down).
* **Actuator faults** (:class:`ActuatorFaults`): a servo stuck where it is or
  slowed down, the tail rotor lost (it gives no thrust: the tail term acts as
  if ``sph = sph_min``), the engine out (the throttle has no effect: Ec 4.4.1
  runs with ``sth = 0`` and the rotor spins down under the collective's load).
  The servos group still reports the commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from model.params import HelicopterParams
from model.units import RAD_PER_STEP, W360, normalize_steps, sincos_steps

__all__ = ["HelicopterModel", "ActuatorFaults", "NO_ACTUATOR_FAULTS"]

_HALF_TURN = W360 / 2


@dataclass(frozen=True)
class ActuatorFaults:
    """Failed actuators of the plant; servo channels in INPUT_NAMES order (0 spc .. 4 sth).

    ``stuck``: channels whose servo stays where it is; ``slow``: channels whose
    servo lag becomes ``slow_alpha`` (per step, instead of ``servo_alpha``);
    ``tail_rotor_lost``: no tail-rotor thrust; ``engine_out``: throttle without effect.
    """

    stuck: frozenset[int] = frozenset()
    slow: frozenset[int] = frozenset()
    tail_rotor_lost: bool = False
    engine_out: bool = False
    slow_alpha: float = 0.02

    def __post_init__(self) -> None:
        if not set(self.stuck) | set(self.slow) <= set(range(5)):
            raise ValueError(f"servo channels are 0..4, got stuck {sorted(self.stuck)} slow {sorted(self.slow)}")
        if not 0 < self.slow_alpha <= 1:
            raise ValueError(f"slow_alpha must be in (0, 1], got {self.slow_alpha!r}")


NO_ACTUATOR_FAULTS = ActuatorFaults()


class HelicopterModel:
    """The plant: state (11 values) and outputs (13), advanced by :meth:`step`.

    ``step(u)`` takes the commanded inputs (spc, spx, spy, sph, sth) -- already
    integers inside their ranges, as ``satura`` produces them -- passes them
    through the servo lag and integrates one period. The model never saturates
    or rounds by itself, so it can be linearised and driven with exact u^h.

    ``wind_mm_s`` (x, y, z air velocity, mm/s) and ``faults``
    (:class:`ActuatorFaults`) are set by whoever owns the environment; both
    default to none. ``touchdown_mm_s`` is the vertical speed (mm/s, <= 0)
    with which the last step reached the ground, 0 if it did not.
    """

    __slots__ = (
        "params", "period_s",
        "x", "y", "z", "vx", "vy", "vz", "Bx", "By", "Bz", "Wx", "Wy", "Wz", "Wr",
        "u_applied", "on_ground", "wind_mm_s", "faults", "touchdown_mm_s",
        "_alpha", "_drag", "_c_lift", "_c_yaw_col", "_c_yaw_tail", "_c_side", "_sph_neutral",
        "_g", "_gT", "_rx", "_ry",
    )

    def __init__(self, params: HelicopterParams, period_s: float, *, x: float = 0.0, y: float = 0.0,
                 z: float = 0.0, yaw_steps: float = 0.0, rotor_rpm: float | None = None,
                 inputs: tuple[float, ...] | None = None) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period must be a finite number of seconds > 0, got {period_s!r}")
        self.period_s = period_s
        self.set_params(params)
        p = params
        self.x, self.y, self.z = float(x), float(y), float(z)
        self.vx = self.vy = self.vz = 0.0
        self.Bx = self.By = 0.0
        self.Bz = normalize_steps(float(yaw_steps))
        self.Wx = self.Wy = self.Wz = 0.0
        self.Wr = float(p.E6 if rotor_rpm is None else rotor_rpm)
        self.u_applied = list(params.hover_inputs if inputs is None else inputs)
        self.on_ground = self.z <= 0.0
        self.wind_mm_s = (0.0, 0.0, 0.0)
        self.faults = NO_ACTUATOR_FAULTS
        self.touchdown_mm_s = 0.0

    def set_params(self, params: HelicopterParams) -> None:
        """Use ``params`` from the next step on (the state is kept)."""
        self.params = p = params
        T = self.period_s
        self._alpha = p.servo_alpha
        self._drag = p.drag_per_s
        self._g = p.gravity
        self._gT = p.gravity * T
        self._c_lift = p.E3 * p.gravity * T / (p.spc_max * p.E2)
        self._c_yaw_col = p.E9 * W360 * T / (p.E6 * p.k3 * p.spc_max)
        self._c_yaw_tail = p.E9 * W360 * T / p.sph_max
        self._sph_neutral = p.k4 * p.sph_max
        self._c_side = p.gravity / (p.E10 * p.k4 * p.sph_max)
        self._rx = p.E4x / p.E5x
        self._ry = p.E4y / p.E5y

    def step(self, u) -> None:
        """Advance one period with commanded inputs ``u`` = (spc, spx, spy, sph, sth)."""
        ua = self.u_applied
        a = self._alpha
        faults = self.faults
        if faults is not NO_ACTUATOR_FAULTS:
            spc, spx, spy, sph, sth = self._faulty_inputs(u, faults)
        elif a == 1.0:
            spc, spx, spy, sph, sth = u
            ua[0], ua[1], ua[2], ua[3], ua[4] = spc, spx, spy, sph, sth
        else:
            spc = ua[0] = ua[0] + a * (u[0] - ua[0])
            spx = ua[1] = ua[1] + a * (u[1] - ua[1])
            spy = ua[2] = ua[2] + a * (u[2] - ua[2])
            sph = ua[3] = ua[3] + a * (u[3] - ua[3])
            sth = ua[4] = ua[4] + a * (u[4] - ua[4])
        p = self.params
        T = self.period_s
        # 1. rotor speed
        wr_ratio = self.Wr / p.E1
        Wr = self.Wr + p.k1 * sth - p.k2 * wr_ratio * wr_ratio * spc
        if Wr < 0.0:
            Wr = 0.0
        self.Wr = Wr
        # 2-3. vertical (drag on the vertical airspeed: an addition)
        drag = self._drag
        wind_x, wind_y, wind_z = self.wind_mm_s
        vz = self.vz + spc * self._c_lift * Wr - self._gT - drag * (self.vz - wind_z) * T
        z = self.z + vz * T
        # 4. roll and pitch rates are set by the cyclic, not integrated
        Wx = spx * self._rx
        Wy = spy * self._ry
        # 5. yaw rate: collective torque and tail rotor
        Wz = self.Wz + (Wr * (spc - p.E7) * self._c_yaw_col + (sph - p.E8) * self._c_yaw_tail)
        # 6. ground contact
        on_ground = z <= 0.0
        if on_ground:
            self.touchdown_mm_s = 0.0 if self.on_ground else min(vz, 0.0)
            z = vz = Wx = Wy = Wz = 0.0
        else:
            self.touchdown_mm_s = 0.0
        # 7. roll/pitch increments in the helicopter frame
        bx = self.Bx + Wx * T
        by = self.By + Wy * T
        # 8. yaw
        Bz = self.Bz + Wz * T
        if Bz > _HALF_TURN or Bz <= -_HALF_TURN:
            Bz = normalize_steps(Bz)
        # 9. carry roll/pitch through this step's yaw rotation (its angle in steps)
        rot = Wz * T
        if rot:
            sa, ca = sincos_steps(rot)
            Bx = by * sa + bx * ca
            By = by * ca - bx * sa
        else:
            Bx, By = bx, by
        # 10. accelerations in the helicopter frame (small angles)
        g = self._g
        axh = RAD_PER_STEP * By * g
        ayh = -RAD_PER_STEP * Bx * g - (sph - self._sph_neutral) * self._c_side
        # 11. to the model frame
        sy, cy = sincos_steps(Bz)
        # 12-13. horizontal
        if on_ground:
            vx = vy = 0.0
        else:
            vx = self.vx + (axh * cy - ayh * sy - drag * (self.vx - wind_x)) * T
            vy = self.vy + (axh * sy + ayh * cy - drag * (self.vy - wind_y)) * T
        self.x += vx * T
        self.y += vy * T
        self.z, self.vx, self.vy, self.vz = z, vx, vy, vz
        self.Bx, self.By, self.Bz = Bx, By, Bz
        self.Wx, self.Wy, self.Wz = Wx, Wy, Wz
        self.on_ground = on_ground

    def _faulty_inputs(self, u, faults: ActuatorFaults) -> tuple[float, ...]:
        """The inputs that act this step when actuators have failed (updates ``u_applied``)."""
        ua = self.u_applied
        for i in range(5):
            if i in faults.stuck:
                continue
            a = faults.slow_alpha if i in faults.slow else self._alpha
            ua[i] = ua[i] + a * (u[i] - ua[i])
        spc, spx, spy, sph, sth = ua
        if faults.tail_rotor_lost:
            sph = float(self.params.sph_min)
        if faults.engine_out:
            sth = 0.0
        return spc, spx, spy, sph, sth

    def state(self) -> tuple[float, ...]:
        """The 11 states (x, y, z, vx, vy, vz, Bx, By, Bz, Wz, Wr)."""
        return (self.x, self.y, self.z, self.vx, self.vy, self.vz,
                self.Bx, self.By, self.Bz, self.Wz, self.Wr)

    def outputs(self) -> tuple[float, ...]:
        """The 13 outputs (x, y, z, vx, vy, vz, Bx, By, Bz, Wx, Wy, Wz, Wr)."""
        return (self.x, self.y, self.z, self.vx, self.vy, self.vz,
                self.Bx, self.By, self.Bz, self.Wx, self.Wy, self.Wz, self.Wr)

    def set_state(self, state) -> None:
        """Overwrite the 11 states (STATE_NAMES order)."""
        (self.x, self.y, self.z, self.vx, self.vy, self.vz,
         self.Bx, self.By, Bz, self.Wz, self.Wr) = (float(v) for v in state)
        self.Bz = normalize_steps(Bz)
        self.on_ground = self.z <= 0.0
