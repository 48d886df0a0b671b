"""The primitive kinematic model (the source's UAVSimulator, section 4.3).

No dynamics: the heading turns at once towards the target, the commanded
speed is split by the climb angle into horizontal and vertical parts, the
position is integrated each period, the vehicle brakes near the target and
arrives inside the tolerance box. It implements the same
:class:`~model.airframe.Airframe` interface as the MARVIN airframe, so either
can be chosen at start-up. It has no air, servos or sensors: wind, faults
and the estimator leave it unchanged (it flies on its exact state). Units:
mm, mm/s, steps, s.
"""

from __future__ import annotations

import math

from model.airframe import Airframe
from model.guidance import GOTO, HOLD, IDLE, VERTICAL
from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from model.units import RAD_PER_STEP, W360, normalize_steps

__all__ = ["PrimitiveAirframe", "BRAKING_TIME_S"]

BRAKING_TIME_S = 1.0
"""Near the target the speed is limited to distance / BRAKING_TIME_S (no overshoot)."""


class PrimitiveAirframe(Airframe):
    """Kinematic point with a heading; same orders and readings as the MARVIN airframe."""

    name = "primitive"
    controlled = False

    def __init__(self, heli: HelicopterParams, guidance: GuidanceParams, period_s: float, *,
                 x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw_steps: float = 0.0,
                 envelope: EnvelopeParams | None = None) -> None:
        self.params = heli
        self.guidance_params = guidance
        self.envelope = envelope or EnvelopeParams()
        self.period_s = period_s
        self.x, self.y, self.z = float(x), float(y), float(z)
        self.yaw = normalize_steps(float(yaw_steps))
        self.vx = self.vy = self.vz = self.wz = 0.0
        self.speed_mm_s = 1000.0
        self.arrived = False
        self.saturated = False
        self._mode = HOLD if z > 0 else IDLE
        self._target = (self.x, self.y, self.z, self.yaw)
        self._acceptance: float | None = None
        self._hover_inputs = heli.hover_inputs

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def phase(self) -> int:
        return 2 if self._mode == GOTO else 0

    @property
    def on_ground(self) -> bool:
        return self.z <= 0.0

    def retune(self, guidance: GuidanceParams, servo_alpha: float | None = None,
               envelope: EnvelopeParams | None = None) -> None:
        if servo_alpha is not None:
            raise ValueError("the primitive model has no servo lag")
        self.guidance_params = guidance
        if envelope is not None:
            self.envelope = envelope

    def set_ahead(self, ahead) -> None:
        """Nothing to do: the kinematic model brakes by distance alone."""

    def idle(self) -> None:
        self._mode, self.arrived = IDLE, False

    def hold(self) -> None:
        self._mode, self.arrived = HOLD, True
        self._target = (self.x, self.y, self.z, self.yaw)

    def vertical(self, z_mm: float) -> None:
        self._mode, self.arrived = VERTICAL, False
        self._target = (self.x, self.y, z_mm, self.yaw)

    def goto(self, x_mm, y_mm, z_mm, heading_steps, acceptance_mm=None, ahead=()) -> None:
        self._mode, self.arrived = GOTO, False
        self._target = (x_mm, y_mm, z_mm, self.yaw if heading_steps is None else heading_steps)
        self._acceptance = acceptance_mm

    def step(self) -> None:
        T, g, env = self.period_s, self.guidance_params, self.envelope
        tx, ty, tz, tyaw = self._target
        old_yaw = self.yaw
        if self._mode == IDLE or self._mode == HOLD:
            self.vx = self.vy = self.vz = 0.0
        else:
            dx, dy, dz = tx - self.x, ty - self.y, tz - self.z
            sh, sv = math.hypot(dx, dy), dz
            dist = math.hypot(sh, sv)
            limit = env.climb_rate_mm_s if self._mode == VERTICAL else env.clamp_speed(self.speed_mm_s)
            v = min(limit, dist / BRAKING_TIME_S)
            alpha = math.atan2(sv, sh)
            vh, self.vz = v * math.cos(alpha), v * math.sin(alpha)
            if sh > 1e-9:
                heading = math.atan2(dy, dx)  # 0 North, counter-clockwise (x North, y West)
                self.yaw = normalize_steps(heading / RAD_PER_STEP)
                self.vx, self.vy = vh * dx / sh, vh * dy / sh
            else:
                self.vx = self.vy = 0.0
            self.x += self.vx * T
            self.y += self.vy * T
            self.z = max(0.0, self.z + self.vz * T)
            if self._mode == VERTICAL:
                self.arrived = abs(self.z - tz) <= g.tolerance_z_mm or (tz <= 0 and self.z <= 0)
            else:
                if self._acceptance is not None:
                    inside = math.hypot(self.x - tx, self.y - ty) <= self._acceptance
                else:
                    inside = abs(self.x - tx) <= g.tolerance_xy_mm and abs(self.y - ty) <= g.tolerance_xy_mm
                self.arrived = inside and abs(self.z - tz) <= g.tolerance_z_mm
                if self.arrived:
                    self.yaw = normalize_steps(tyaw)
        self.wz = math.remainder(self.yaw - old_yaw, W360) / T

    def outputs(self) -> tuple[float, ...]:
        return (self.x, self.y, self.z, self.vx, self.vy, self.vz, 0.0, 0.0, self.yaw,
                0.0, 0.0, self.wz, self.params.E6)

    def inputs(self) -> tuple[float, ...]:
        if self._mode == IDLE:
            p = self.params
            return (float(p.spc_min), 0.0, 0.0, float(p.E8), float(p.sth_min))
        return tuple(float(round(v)) for v in self._hover_inputs)

    def reference(self) -> tuple[float, ...]:
        tx, ty, tz, tyaw = self._target
        return (tx, ty, tz, 0.0, 0.0, 0.0, 0.0, 0.0, tyaw, 0.0, self.params.E6)
