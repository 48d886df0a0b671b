"""The two-phase waypoint approach: a reference x^h that moves a little at a time.

Modes (set by the vehicle's logic):

* ``idle`` -- on the ground, controller off;
* ``hold`` -- hover around a point;
* ``vertical`` -- climb or descend straight to a height (take-off, landing);
* ``goto`` -- the source's two phases: (1) reach the waypoint's altitude and
  heading while holding the horizontal position; (2) advance horizontally at
  the commanded speed, still correcting the heading.

The reference never runs far from the vehicle: the horizontal "carrot" slows
down and waits when it is more than ``max_lead_mm`` ahead, the altitude and
yaw references stop at a bounded lead, and the carrot's speed is capped at
``speed_cap_mm_s`` and ramped (acceleration ``ACCEL_MM_S2``) so any commanded
speed, from 1 mm/s to 2^31-1 mm/s, is one the controller can follow.
Units: mm, mm/s, steps, s.
"""

from __future__ import annotations

import math

from model.params import GuidanceParams
from model.units import W360

__all__ = ["TwoPhaseGuidance", "IDLE", "HOLD", "VERTICAL", "GOTO"]

IDLE, HOLD, VERTICAL, GOTO = "idle", "hold", "vertical", "goto"

ACCEL_MM_S2 = 700.0
"""Acceleration and braking of the horizontal reference."""
Z_LEAD_MM = 800.0
"""Largest lead of the altitude reference over the vehicle's altitude."""
YAW_LEAD_STEPS = 170.0
"""Largest lead of the yaw reference over the vehicle's yaw (about 15 deg)."""


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class TwoPhaseGuidance:
    """Produces the reference x^h (11 values, STATE_NAMES order) step by step.

    Call a mode method when the vehicle's order changes, then
    :meth:`reference` once per control period with the current state.
    ``arrived`` tells whether the target of ``goto``/``vertical`` is reached
    (inside the tolerance box), ``phase`` is 1 or 2 during ``goto``.
    """

    def __init__(self, params: GuidanceParams, period_s: float, hover_rpm: float) -> None:
        self.params = params
        self.period_s = period_s
        self.hover_rpm = hover_rpm
        self.mode = IDLE
        self.phase = 0
        self.arrived = False
        self.speed_mm_s = 1000.0
        self.target = (0.0, 0.0, 0.0, 0.0)
        self.acceptance_mm: float | None = None
        self.pass_through = False
        self.rx = self.ry = self.rz = self.ryaw = 0.0
        self.rvx = self.rvy = self.rvz = 0.0
        self._carrot_speed = 0.0

    # -- orders ---------------------------------------------------------------
    def _start_from(self, state, keep_speed: bool = False) -> None:
        if self.mode == IDLE:  # the first order too: guidance starts idle
            self.rx, self.ry, self.rz, self.ryaw = state[0], state[1], state[2], state[8]
        if not keep_speed:
            self.rvx = self.rvy = self.rvz = 0.0
            self._carrot_speed = 0.0

    def idle(self) -> None:
        self.mode, self.phase, self.arrived = IDLE, 0, False

    def hold(self, state) -> None:
        """Hover around where the vehicle is now."""
        self._start_from(state)
        self.rx, self.ry, self.rz, self.ryaw = state[0], state[1], state[2], state[8]
        self.target = (self.rx, self.ry, self.rz, self.ryaw)
        self.mode, self.phase, self.arrived = HOLD, 0, True

    def vertical(self, state, z_mm: float) -> None:
        """Climb or descend to ``z_mm`` over the current horizontal position."""
        self._start_from(state)
        self.rx, self.ry = state[0], state[1]
        self.target = (self.rx, self.ry, z_mm, self.ryaw)
        self.mode, self.phase, self.arrived = VERTICAL, 1, False

    def goto(self, state, x_mm: float, y_mm: float, z_mm: float, heading_steps: float | None,
             acceptance_mm: float | None = None, pass_through: bool = False) -> None:
        """Start the two-phase approach to a waypoint (heading None: keep the yaw).

        ``pass_through``: another waypoint follows, so the reference does not
        brake at this one; flying on from a waypoint that was passed through
        keeps the reference's speed.
        """
        continuing = self.mode == GOTO and self.phase == 2 and self.pass_through
        self._start_from(state, keep_speed=continuing)
        yaw = self.ryaw if heading_steps is None else heading_steps
        self.target = (x_mm, y_mm, z_mm, yaw)
        self.acceptance_mm = acceptance_mm
        self.pass_through = pass_through
        self.mode, self.phase, self.arrived = GOTO, 1, False

    # -- one step -------------------------------------------------------------
    def reference(self, state) -> tuple[float, ...]:
        """Advance the reference one period and return x^h for ``state``."""
        p, T = self.params, self.period_s
        x, y, z, yaw = state[0], state[1], state[2], state[8]
        tx, ty, tz, tyaw = self.target
        mode = self.mode
        if mode == GOTO or mode == VERTICAL:
            if self.rz != tz:  # altitude reference: towards tz at the climb rate, bounded lead
                rate = p.climb_rate_mm_s * T
                stepz = _clamp(tz - self.rz, -rate, rate)
                if abs(self.rz + stepz - z) > Z_LEAD_MM and abs(self.rz + stepz - z) > abs(self.rz - z):
                    stepz = 0.0
                self.rz += stepz
                self.rvz = stepz / T
            else:
                self.rvz = 0.0
            if self.ryaw != tyaw:  # yaw reference: the short way round, bounded lead
                rate = p.yaw_rate_steps_s * T
                stepy = _clamp(math.remainder(tyaw - self.ryaw, W360), -rate, rate)
                lead = math.remainder(self.ryaw + stepy - yaw, W360)
                if abs(lead) > YAW_LEAD_STEPS and abs(lead) > abs(math.remainder(self.ryaw - yaw, W360)):
                    stepy = 0.0
                self.ryaw = math.remainder(self.ryaw + stepy, W360)
                if abs(math.remainder(tyaw - self.ryaw, W360)) < 1e-9:
                    self.ryaw = tyaw
            if mode == VERTICAL:
                self.arrived = abs(z - tz) <= p.tolerance_z_mm
            else:
                if (self.phase == 1 and abs(z - tz) <= p.tolerance_z_mm
                        and abs(math.remainder(tyaw - yaw, W360)) <= p.heading_tolerance_steps):
                    self.phase = 2
                if self.phase == 2:
                    if self.rx != tx or self.ry != ty or self._carrot_speed:
                        self._advance_carrot(x, y, tx, ty)
                    if self.acceptance_mm is not None:
                        inside = math.hypot(x - tx, y - ty) <= self.acceptance_mm
                    else:
                        inside = abs(x - tx) <= p.tolerance_xy_mm and abs(y - ty) <= p.tolerance_xy_mm
                    self.arrived = inside and abs(z - tz) <= p.tolerance_z_mm
        return (self.rx, self.ry, self.rz, self.rvx, self.rvy, self.rvz,
                0.0, 0.0, self.ryaw, 0.0, self.hover_rpm)

    def _advance_carrot(self, x: float, y: float, tx: float, ty: float) -> None:
        p, T = self.params, self.period_s
        ex, ey = tx - self.rx, ty - self.ry
        remaining = math.hypot(ex, ey)
        if remaining <= 1e-9:
            self.rx, self.ry, self.rvx, self.rvy, self._carrot_speed = tx, ty, 0.0, 0.0, 0.0
            return
        wanted = min(self.speed_mm_s, p.speed_cap_mm_s)
        if not self.pass_through:
            wanted = min(wanted, math.sqrt(2.0 * ACCEL_MM_S2 * remaining))
        lead = math.hypot(self.rx - x, self.ry - y)
        wanted *= _clamp((p.max_lead_mm - lead) / (0.5 * p.max_lead_mm), 0.0, 1.0)
        speed = self._carrot_speed
        dv = ACCEL_MM_S2 * T
        speed = _clamp(wanted, speed - 2.0 * dv, speed + dv)
        self._carrot_speed = speed
        advance = speed * T
        if advance >= remaining:
            self.rx, self.ry, self.rvx, self.rvy = tx, ty, 0.0, 0.0
            if not self.pass_through:
                self._carrot_speed = 0.0
            return
        ux, uy = ex / remaining, ey / remaining
        self.rx += ux * advance
        self.ry += uy * advance
        self.rvx, self.rvy = ux * speed, uy * speed
