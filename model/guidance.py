"""Guidance: the two-phase waypoint approach, flown as a smooth trajectory inside the envelope.

Modes (set by the vehicle's logic):

* ``idle`` -- on the ground, controller off;
* ``hold`` -- come to a smooth stop and hover there;
* ``vertical`` -- climb or descend to a height over the point where it stops (take-off, landing);
* ``goto`` -- the source's two phases: a leg that starts from a stop towards a
  waypoint at another altitude or heading first (phase 1) holds its
  horizontal position while the altitude and heading references move, until
  the vehicle is inside the altitude tolerance and the heading tolerance of
  the waypoint; then (phase 2) the reference flies the leg, still turning
  the heading and moving the altitude towards the waypoint's.

The horizontal reference is a point moving along a planned path: the polyline
of the waypoints, whose corners are either stops (the vehicle's logic decides:
a sharp turn, a hold, a change of altitude or heading that needs phase 1, or
no successor known yet) or flown through on a circular arc tangent to both
legs. An arc leaves the polyline by at most ``corner_deviation_mm`` and takes
at most what the previous corner left of its first leg and half of the next
(up to :data:`ARC_LEG_FRACTION` of it when that leaves no straight gap
between two arcs), so the reference never cuts a corner by more;
its speed is at most sqrt(lateral_accel * radius). Along the path the speed
follows the commanded speed, clamped to the envelope's cruise speed, and
brakes in time for every arc and stop ahead (a braking curve planned
backwards over the known path); the acceleration changes at most at the
envelope's jerk, so velocity is continuous and acceleration bounded. The
altitude and yaw references are the same kind of smooth axis, with the
envelope's climb/descent and yaw rates.

Feedforward: the reference carries its velocity, yaw rate and the attitude
its acceleration needs (small-angle model: a = 2 pi B g / W360 in the heading
frame) -- the path's acceleration plus the drag on the reference's velocity
(``drag_per_s``: the airspeed in calm air; a steady wind's share is left
to the integral action) --, and :attr:`TwoPhaseGuidance.feedforward` the inputs that fly it
(hover inputs plus the cyclic that changes the attitude), so the LQR only
corrects small errors. The reference flown is the planned one smoothed
(:data:`REFERENCE_STAGES` low-passes of :data:`REFERENCE_TAU_S`): position,
velocity, acceleration, yaw and yaw rate alike, so they stay one trajectory
whose attitude changes smoothly where the path's curvature steps. As a safety
net the path stops advancing (smoothly) while the reference flown is more
than ``max_lead_mm`` from the vehicle.
Units: mm, mm/s, mm/s^2, steps, steps/s, s.
"""

from __future__ import annotations

import math
from collections import deque

from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from model.units import W360, sincos_steps

__all__ = ["TwoPhaseGuidance", "IDLE", "HOLD", "VERTICAL", "GOTO", "Vertex", "corner_lift_s2"]

IDLE, HOLD, VERTICAL, GOTO = "idle", "hold", "vertical", "goto"

STOP_TAU_S = 0.15
"""The last part of every stop is an exponential approach with this time constant."""
BRAKE_FRACTION = 0.6
"""Braking curves are planned at this fraction of the envelope's acceleration: the rest absorbs the jerk limit."""
SNAP_MM = 0.5
"""A reference this close to its stop, and slower than SNAP_MM per second, is put on it (the reference
flown as well, every stage of its smoothing; the yaw flown within SNAP_MM steps)."""
REFERENCE_STAGES = 8
REFERENCE_TAU_S = 0.16
"""The reference flown is the planned one (the path's point, velocity and acceleration; the yaw and
its rate) through REFERENCE_STAGES first-order low-passes of REFERENCE_TAU_S each, alike, so that it
stays one trajectory: a path of lines and arcs steps its curvature at every arc and the yaw axis
starts and stops at every waypoint's heading, the attitude and cyclic they need must not (measured:
with the cyclic fed forward from a smoothed acceleration but the position and velocity unsmoothed,
the LQR corrected the mismatch at every waypoint, 270-300 units/s of cyclic total variation on the
1 m/s figure-eight). The smoothing delays the reference by about REFERENCE_STAGES * REFERENCE_TAU_S
(1.3 s) along the path; the inward rounding of its turns is put back (:func:`corner_lift_s2`).
Eight stages of 0.16 s rather than six of 0.1 s (issue 11, measured on the 1 m/s figure-eight):
the curvature steps of the arcs, one every waypoint, come at about 2 Hz, which eight stages pass
at 1/1400 of their amplitude where six passed 1/36, so the cyclic fed forward no longer swings at
every waypoint (cyclic reversals 1.81, 1.81 per second instead of 1.97, 1.73 on the estimate, 0.88,
0.71 instead of 0.95, 0.88 on the truth). Twelve stages of 0.15 s smooth more (truth 0.58, 0.65)
but their longer delay makes the 3 m/s figure-eight stop at its tight turn (README)."""
ARC_LEG_FRACTION = 0.75
"""An arc may take up to this fraction of the next leg when that leaves no line between it and the
previous corner's arc (a chain of arcs without straight gaps: no dip of the curvature to zero)."""
JERK_RISE_S = 0.25
"""The yaw acceleration rises to its limit in this time (the yaw's jerk limit)."""
Z_LEAD_MM = 800.0
"""Largest lead of the altitude reference over the vehicle's altitude."""
YAW_LEAD_STEPS = 170.0
"""Largest lead of the yaw reference over the vehicle's yaw (about 15 deg)."""

Vertex = tuple  # (x_mm, y_mm, z_mm, heading_steps or None)


def corner_lift_s2(period_s: float) -> float:
    """Half the variance (s^2) of the reference's smoothing kernel: what it moves a turn inwards by,
    per mm/s^2 of centripetal acceleration.

    A kernel of variance V delays a trajectory and adds V/2 times its acceleration (to second
    order): the REFERENCE_STAGES low-passes of weight w = T / (REFERENCE_TAU_S + T) each add
    (1 - w) / w^2 steps^2, REFERENCE_TAU_S (REFERENCE_TAU_S + T) in s^2. The guidance smooths the
    centripetal acceleration apart and moves the reference flown outwards by this times it (its
    velocity and acceleration by its rates), so the smoothing delays a turn without cutting it; the
    acceleration along the path only delays the point along the path, so it is left as it is (a
    stop is not overshot)."""
    return REFERENCE_STAGES * REFERENCE_TAU_S * (REFERENCE_TAU_S + period_s) / 2


def _speed_command(error: float, v_max: float, brake: float) -> float:
    """Signed speed that brings a reference ``error`` away to rest: braking curve, then exponential."""
    d = abs(error)
    v = d / STOP_TAU_S
    b = math.sqrt(2.0 * brake * d)
    if b < v:
        v = b
    if v > v_max:
        v = v_max
    return v if error > 0 else -v


def _track(v: float, a: float, v_cmd: float, accel: float, jerk: float, T: float) -> tuple[float, float]:
    """One step of a speed that follows ``v_cmd`` with |a| <= accel and |da/dt| <= jerk: (v, a).

    The acceleration aimed at is the largest from which, ramped back to zero
    at the jerk limit step by step, the speed lands on the command (so it
    does not overshoot it), and at most what closes the gap in one step.
    """
    ev = v_cmd - v
    d = abs(ev)
    if d == 0.0 and a == 0.0:
        return v, 0.0
    half = 0.5 * T
    a_des = jerk * (math.sqrt(half * half + 2.0 * d / jerk) - half)
    if a_des > d / T:
        a_des = d / T
    if a_des > accel:
        a_des = accel
    if ev < 0:
        a_des = -a_des
    da = jerk * T
    if a_des > a + da:
        a += da
    elif a_des < a - da:
        a -= da
    else:
        a = a_des
    return v + a * T, a


def _ramp_lead(v: float, a: float, brake: float, jerk: float) -> float:
    """About how far a reference at (v, a) travels while its acceleration turns round to braking.

    The braking curves are planned at a constant deceleration; the jerk limit
    makes the deceleration arrive late, so a curve is followed this much
    earlier (it shrinks to nothing as the reference slows).
    """
    forward = a if v >= 0 else -a
    return abs(v) * ((forward if forward > 0 else 0.0) + brake) / jerk


def _stopping_distance(v: float, brake: float) -> float:
    """How far a reference at speed ``v`` travels before it rests (inverse of :func:`_speed_command`)."""
    v = abs(v)
    return max(v * v / (2.0 * brake), v * STOP_TAU_S)


class _Axis:
    """A scalar reference (altitude, yaw) moved smoothly to a goal and stopped there."""

    __slots__ = ("p", "v", "a", "goal")

    def __init__(self, p: float) -> None:
        self.p, self.v, self.a, self.goal = p, 0.0, 0.0, p

    def reset(self, p: float) -> None:
        self.p, self.v, self.a, self.goal = p, 0.0, 0.0, p

    def stop_goal(self, brake: float) -> float:
        """Where it comes to rest if told to stop now."""
        return self.p + math.copysign(_stopping_distance(self.v, brake), self.v) if self.v else self.p

    def step(self, error: float, v_up: float, v_down: float, accel: float, jerk: float, T: float,
             hold: bool) -> None:
        """Advance one period; ``error`` = goal - p (already wrapped for yaw); ``hold``: do not lead further."""
        if error == 0.0 and self.v == 0.0 and self.a == 0.0:
            return
        brake = BRAKE_FRACTION * accel
        lead = _ramp_lead(self.v, self.a, brake, jerk)
        gap = error - lead if error > lead else error + lead if error < -lead else 0.0
        v_cmd = 0.0 if hold else _speed_command(gap, v_up if error > 0 else v_down, brake)
        if v_cmd == 0.0 and not hold and error:
            v_cmd = 0.5 * _speed_command(error, v_up if error > 0 else v_down, brake)
        v, a = _track(self.v, self.a, v_cmd, accel, jerk, T)
        step = v * T
        if abs(error) < SNAP_MM * 1e-3 + abs(step) and (error > 0) == (step > 0) and abs(v) < SNAP_MM:
            self.p += error
            self.v = self.a = 0.0
            return
        self.p += step
        self.v, self.a = v, a


class _Piece:
    """A line or an arc of the horizontal path, with its speed limits (mm, mm/s)."""

    __slots__ = ("length", "x0", "y0", "ux", "uy", "cx", "cy", "radius", "ang0", "turn", "vlim",
                 "stop_before", "ve", "vid", "z_goal", "heading")

    def __init__(self, x0, y0, ux, uy, length, vid, z_goal, heading, stop_before) -> None:
        self.x0, self.y0, self.ux, self.uy, self.length = x0, y0, ux, uy, length
        self.vid, self.z_goal, self.heading = vid, z_goal, heading
        self.stop_before = stop_before
        self.radius = 0.0
        self.cx = self.cy = self.ang0 = 0.0
        self.turn = 0.0
        self.vlim = math.inf
        self.ve = -1.0  # not planned yet

    def end(self) -> tuple[float, float]:
        return self.point(self.length)[:2]

    def point(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, tangent x, tangent y) at ``s`` mm along the piece."""
        if self.turn == 0.0:
            return self.x0 + self.ux * s, self.y0 + self.uy * s, self.ux, self.uy
        ang = self.ang0 + self.turn * s / self.radius
        c, sn = math.cos(ang), math.sin(ang)
        return (self.cx + self.radius * c, self.cy + self.radius * sn, -self.turn * sn, self.turn * c)


class TwoPhaseGuidance:
    """Produces the reference x^h (11 values, STATE_NAMES order) and its feedforward inputs, step by step.

    Call a mode method when the vehicle's order changes, then
    :meth:`reference` once per control period with the current state.
    ``arrived`` tells whether the target of ``goto``/``vertical`` is reached
    (inside the tolerance box), ``phase`` is 1 or 2 during ``goto``.
    ``speed_mm_s`` is the commanded horizontal speed (read every step; above
    the envelope's cruise speed it is flown at that speed).
    """

    def __init__(self, params: GuidanceParams, envelope: EnvelopeParams, period_s: float,
                 heli: HelicopterParams) -> None:
        self.params = params
        self.envelope = envelope
        self.period_s = period_s
        self.hover_rpm = heli.E6
        self.u_hover = heli.hover_inputs
        self._att_per_accel = W360 / (2 * math.pi * heli.gravity)  # steps of tilt per mm/s^2
        self._drag_per_s = heli.drag_per_s  # the tilt that holds a speed against the drag
        self._cyclic_per_rate = (heli.E5x / heli.E4x, heli.E5y / heli.E4y)  # servo units per step/s
        self.mode = IDLE
        self.phase = 0
        self.arrived = False
        self.speed_mm_s = 1000.0
        self.target: Vertex = (0.0, 0.0, 0.0, 0.0)
        self.acceptance_mm: float | None = None
        self.rx = self.ry = 0.0
        self.rvx = self.rvy = 0.0
        self._z = _Axis(0.0)
        self._yaw = _Axis(0.0)
        self._pieces: deque[_Piece] = deque()
        self._plan: deque[tuple[int, Vertex]] = deque()  # upcoming vertices (id, vertex) of the path
        self._next_vid = 0
        self._s = 0.0  # progress along the current piece, mm
        self._v = 0.0  # speed along the path, mm/s
        self._a = 0.0  # acceleration along the path, mm/s^2
        self._waiting = False  # holding at a stop for phase 1
        self._target_vid = -1
        self._leg_vid = -1  # the vertex the leg being flown leads to
        # the reference flown: the path's x, y, vx, vy, ax, ay, its centripetal acceleration qx, qy
        # (a share of ax, ay) and the yaw, yaw rate, low-passed REFERENCE_STAGES times (the last
        # stage is what is flown, lifted out of the turns by corner_lift_s2)
        self._smooth = [[0.0] * 8 for _ in range(REFERENCE_STAGES)]
        self._yaw_smooth = [[0.0, 0.0] for _ in range(REFERENCE_STAGES)]
        self._smooth_weight = period_s / (REFERENCE_TAU_S + period_s)
        self._corner_lift = corner_lift_s2(period_s)
        self._dq = (0.0, 0.0)  # the last step's change of the smoothed centripetal acceleration
        self._settled = True  # the reference flown is at rest on the path's point (see _settle)
        self._bx = self._by = 0.0  # the attitude it needs, steps
        self.feedforward = list(self.u_hover)
        self._ref = (0.0,) * 11

    # -- orders ---------------------------------------------------------------
    def _start_from(self, state) -> None:
        if self.mode == IDLE:  # the first order too: guidance starts idle
            self._waiting = False
            self.rx, self.ry = state[0], state[1]
            self.rvx = self.rvy = self._v = self._a = 0.0
            for f in self._smooth:
                f[:] = (state[0], state[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._dq = (0.0, 0.0)
            for f in self._yaw_smooth:
                f[:] = (state[8], 0.0)
            self._settled = True
            self._z.reset(state[2])
            self._yaw.reset(state[8])
            self._pieces.clear()
            self._plan.clear()
            self._s = 0.0

    def idle(self) -> None:
        self.mode, self.phase, self.arrived = IDLE, 0, False
        self._bx = self._by = 0.0

    def _stop_horizontally(self) -> None:
        """Replace the path by a smooth stop along the current direction of motion."""
        self._pieces.clear()
        self._plan.clear()
        self._s = 0.0
        speed = self._v
        if speed > 1e-9:
            ux, uy = self.rvx / speed, self.rvy / speed
            d = _stopping_distance(speed, BRAKE_FRACTION * self.envelope.accel_mm_s2)
            vid = self._new_vid()
            piece = _Piece(self.rx, self.ry, ux, uy, d, vid, self._z.goal, None, False)
            self._pieces.append(piece)
            self._plan.append((vid, (self.rx + ux * d, self.ry + uy * d, self._z.goal, None)))
            self._replan()
        else:
            self._v = self._a = 0.0

    def hold(self, state) -> None:
        """Come to a smooth stop and hover there (after a climb that arrived: at its height)."""
        finishing_climb = self.mode == VERTICAL and self.arrived
        self._start_from(state)
        self._waiting = False
        self._stop_horizontally()
        brake = BRAKE_FRACTION * self.envelope.vertical_accel_mm_s2
        if not finishing_climb:
            self._z.goal = self._z.stop_goal(brake)
        self._yaw.goal = self._yaw.stop_goal(BRAKE_FRACTION * self.envelope.yaw_accel_steps_s2)
        end = self._pieces[-1].end() if self._pieces else (self.rx, self.ry)
        self.target = (end[0], end[1], self._z.goal, self._yaw.goal)
        self.mode, self.phase, self.arrived = HOLD, 0, True

    def vertical(self, state, z_mm: float) -> None:
        """Climb or descend to ``z_mm`` over the point where the horizontal reference stops."""
        self._start_from(state)
        self._waiting = False
        self._stop_horizontally()
        self._z.goal = z_mm
        end = self._pieces[-1].end() if self._pieces else (self.rx, self.ry)
        self.target = (end[0], end[1], z_mm, self._yaw.goal)
        self.mode, self.phase, self.arrived = VERTICAL, 1, False

    def goto(self, state, x_mm: float, y_mm: float, z_mm: float, heading_steps: float | None,
             acceptance_mm: float | None = None, ahead=()) -> None:
        """Fly to a waypoint (heading None: keep the yaw), then through ``ahead``.

        ``ahead``: the waypoints (x, y, z, heading) that follow this one and
        that the flight may flow into without stopping, in order; the last
        one known is a stop until more are given (:meth:`set_ahead`). A
        waypoint the current path already leads to keeps the path (and the
        speed); any other starts a new path from where the reference comes to
        rest.
        """
        self._start_from(state)
        target = (float(x_mm), float(y_mm), float(z_mm), heading_steps)
        found = self._find(target) if self.mode == GOTO else None
        if found is None:  # a leg from where the path in force comes to rest
            self._waiting = False
            self._append(target, through=False)
            found = self._plan[-1][0]
        self._target_vid = found
        self.target = (target[0], target[1], target[2], self._plan_heading(found))
        self.acceptance_mm = acceptance_mm
        self.mode, self.arrived = GOTO, False
        self.phase = 1 if self._waiting else 2
        self.set_ahead(ahead)

    def set_ahead(self, ahead) -> None:
        """The waypoints after the target that the flight may flow into (see :meth:`goto`)."""
        if self.mode != GOTO:
            return
        ids = [vid for vid, _ in self._plan]
        try:
            k = ids.index(self._target_vid)
        except ValueError:
            return
        planned = [v for _, v in list(self._plan)[k + 1:]]
        ahead = [(float(w[0]), float(w[1]), float(w[2]), w[3]) for w in ahead]
        if ahead[:len(planned)] != planned:
            return  # the chain changed behind the reference's back: keep what is planned
        for w in ahead[len(planned):]:
            self._append(w, through=True)

    # -- planning -------------------------------------------------------------
    def _new_vid(self) -> int:
        self._next_vid += 1
        return self._next_vid

    def _find(self, target: Vertex) -> int | None:
        for vid, v in self._plan:
            if v[:3] == target[:3] and (target[3] is None or v[3] == target[3]):
                return vid
        return None

    def _plan_heading(self, vid: int):
        for v_id, v in self._plan:
            if v_id == vid:
                return self._yaw.goal if v[3] is None else v[3]
        return self._yaw.goal

    def _path_end(self) -> tuple[float, float, float, float]:
        """(x, y, direction x, direction y) where the path ends (direction 0, 0 if none)."""
        if not self._pieces:
            return self.rx, self.ry, 0.0, 0.0
        last = self._pieces[-1]
        x, y, tx, ty = last.point(last.length)
        return x, y, tx, ty

    def _append(self, w: Vertex, through: bool) -> None:
        """Add a leg to ``w``; ``through``: the path may round the corner where it starts."""
        env, p = self.envelope, self.params
        x0, y0, tx, ty = self._path_end()
        dx, dy = w[0] - x0, w[1] - y0
        seg = math.hypot(dx, dy)
        vid = self._new_vid()
        self._plan.append((vid, w))
        heading = w[3]
        if seg < 1e-9:  # a waypoint straight above or below: a leg of no length
            ux, uy = (tx, ty) if (tx or ty) else (1.0, 0.0)  # a direction for a leg that does not move
            piece = _Piece(x0, y0, ux, uy, 0.0, vid, w[2], heading, True)
            piece.vlim = 0.0
            self._pieces.append(piece)
            self._replan()
            return
        ux, uy = dx / seg, dy / seg
        corner = None
        if through and self._pieces and (tx or ty):
            last = self._pieces[-1]
            cross = tx * uy - ty * ux
            dot = max(-1.0, min(1.0, tx * ux + ty * uy))
            theta = math.atan2(abs(cross), dot)
            if theta < 1e-6:
                corner = "straight"
            elif last.turn == 0.0:
                half = math.tan(0.5 * theta)
                radius_dev = p.corner_deviation_mm / (1.0 / math.cos(0.5 * theta) - 1.0)
                available = last.length - (self._s if last is self._pieces[0] else 0.0)
                # the arc may use all of the last leg the previous corner left, but only half of the
                # next one (its own end may be rounded too): dense waypoints become a chain of arcs;
                # up to ARC_LEG_FRACTION of it when that leaves no straight gap between two arcs
                tangent = min(radius_dev * half, 0.5 * seg, available)
                if available <= ARC_LEG_FRACTION * seg:
                    tangent = min(radius_dev * half, available)
                if tangent > 1e-3:
                    corner = (tangent, tangent / half, math.copysign(1.0, cross), theta)
        if corner is None:
            stop_before = True
            start_x, start_y, length = x0, y0, seg
        elif corner == "straight":
            stop_before = False
            start_x, start_y, length = x0, y0, seg
        else:
            tangent, radius, turn, theta = corner
            stop_before = False
            last = self._pieces[-1]
            last.length -= tangent
            ax, ay = last.point(last.length)[:2]
            # the centre is on the inside of the turn, a radius from the tangent point
            cx, cy = ax - turn * ty * radius, ay + turn * tx * radius
            arc = _Piece(ax, ay, tx, ty, radius * theta, vid, w[2], heading, False)
            arc.radius, arc.cx, arc.cy, arc.turn = radius, cx, cy, turn
            arc.ang0 = math.atan2(ay - cy, ax - cx)
            arc.vlim = math.sqrt(env.lateral_accel_mm_s2 * radius)
            self._pieces.append(arc)
            start_x, start_y, length = x0 + ux * tangent, y0 + uy * tangent, seg - tangent
        line = _Piece(start_x, start_y, ux, uy, length, vid, w[2], heading, stop_before)
        line.vlim = math.inf
        self._pieces.append(line)
        self._replan()

    def _replan(self, changed: int = 3) -> None:
        """The braking curve, backwards from the end of the path: the speed each piece may start at.

        ``ve`` of a piece is the fastest speed from which every limit ahead
        (arcs, stops, the end) is still met on the braking curve of
        :func:`_speed_command`. Appending only raises the speeds near the
        end, so the pass stops where they no longer change (beyond the last
        ``changed`` pieces).
        """
        brake = BRAKE_FRACTION * self.envelope.accel_mm_s2
        ve_next = 0.0
        for k, piece in enumerate(reversed(self._pieces)):
            ve = 0.0 if piece.stop_before else min(
                piece.vlim, _speed_command(_stopping_distance(ve_next, brake) + piece.length, math.inf, brake))
            if k >= changed and ve == piece.ve:
                break
            piece.ve = ve_next = ve

    # -- one step -------------------------------------------------------------
    def _needs_phase1_now(self) -> bool:
        """Whether the leg that starts now, from rest, must first reach its altitude and heading."""
        piece = self._pieces[0]
        return (abs(piece.z_goal - self._z.p) > self.params.tolerance_z_mm or
                (piece.heading is not None and
                 abs(math.remainder(piece.heading - self._yaw.p, W360)) > self.params.heading_tolerance_steps))

    def _advance_path(self, x: float, y: float, T: float) -> None:
        env = self.envelope
        pieces = self._pieces
        piece = pieces[0]
        if self._waiting:
            return
        if self._s == 0.0 and self._v == 0.0 and piece.stop_before and not self._settled:
            return  # a stop is a stop: the reference flown comes to rest on it before the next leg
        if self._s == 0.0 and self._v == 0.0 and piece.stop_before and self._needs_phase1_now():
            self._waiting = True
            self.phase = 1
            self._z.goal = piece.z_goal
            if piece.heading is not None:
                self._yaw.goal = piece.heading
            return
        rem = piece.length - self._s
        brake = BRAKE_FRACTION * env.accel_mm_s2
        v_cmd = min(self.speed_mm_s, env.cruise_speed_mm_s, piece.vlim)
        stop_here = len(pieces) == 1 or pieces[1].stop_before
        ahead = rem if stop_here else _stopping_distance(pieces[1].ve, brake) + rem
        lead = _ramp_lead(self._v, self._a, brake, env.jerk_mm_s3)
        if ahead - lead < _stopping_distance(v_cmd, brake):  # else the braking curve is above v_cmd
            v_end = _speed_command(ahead - lead if ahead > lead else 0.0, v_cmd, brake)
            if v_end == 0.0 and ahead > 0.0:  # crawl the last of it (the lead is only an estimate)
                v_end = _speed_command(ahead, v_cmd, brake) * 0.5
            if v_end < v_cmd:
                v_cmd = v_end
        flown = self._smooth[-1]
        if (flown[0] - x) ** 2 + (flown[1] - y) ** 2 > self.params.max_lead_mm ** 2:
            v_cmd = 0.0
        v, a = _track(self._v, self._a, v_cmd, env.accel_mm_s2, env.jerk_mm_s3, T)
        if v <= 0.0:
            v = 0.0
            if a < 0.0:
                a = 0.0
        s = self._s + v * T
        if stop_here and piece.length - s < SNAP_MM and v * T < 2 * SNAP_MM + rem:
            s = piece.length  # at the stop (the last of an exponential approach)
        while s >= piece.length:
            if len(pieces) == 1:  # the end of the path: rest there
                s, v, a = piece.length, 0.0, 0.0
                break
            pieces.popleft()
            if pieces[0].stop_before:  # rest, then start the next leg from the stop
                s, v, a = 0.0, 0.0, 0.0
                piece = pieces[0]
                break
            s -= piece.length
            piece = pieces[0]
        self._s, self._v, self._a = s, v, a
        if v > 0.0:
            self._settled = False
        self._leg_vid = piece.vid
        # the plan keeps the vertices from the target on: the flown reference lags the path's point
        # (the smoothing), so the vehicle may reach its target after the point has passed the next
        keep = min(piece.vid, self._target_vid) if self.mode == GOTO else piece.vid
        while self._plan and self._plan[0][0] < keep:
            self._plan.popleft()

    def _settle(self, yx: _Axis) -> None:
        """The path's point at rest: put the reference flown on it once every stage is within SNAP_MM
        (mm, mm/s, mm/s^2) of it, and the yaw flown on the yaw axis once within SNAP_MM steps (and
        steps/s) of it at rest -- low-passes only approach their input."""
        target = (self.rx, self.ry, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if not self._settled and all(abs(f[i] - target[i]) < SNAP_MM for f in self._smooth for i in range(8)):
            for f in self._smooth:
                f[:] = target
            self._settled = True
        if yx.v == 0.0 and yx.a == 0.0 and yx.p == yx.goal:
            last = self._yaw_smooth[-1]
            if last[0] != yx.p and all(abs(math.remainder(f[0] - yx.p, W360)) < SNAP_MM and abs(f[1]) < SNAP_MM
                                       for f in self._yaw_smooth):
                for f in self._yaw_smooth:
                    f[:] = (yx.p, 0.0)

    def reference(self, state) -> tuple[float, ...]:
        """Advance the reference one period and return x^h for ``state``; sets :attr:`feedforward`."""
        p, env, T = self.params, self.envelope, self.period_s
        x, y, z, yaw = state[0], state[1], state[2], state[8]
        mode = self.mode
        pieces = self._pieces
        if pieces:
            self._advance_path(x, y, T)
            piece = pieces[0]
            if mode == GOTO and not self._waiting:
                self._z.goal = piece.z_goal
                if piece.heading is not None:
                    self._yaw.goal = piece.heading
            px, py, tx, ty = piece.point(self._s)
            v, a = self._v, self._a
            self.rx, self.ry = px, py
            self.rvx, self.rvy = tx * v, ty * v
            ax, ay = tx * a, ty * a  # along the path: jerk-limited, so continuous
            cx, cy = self._drag_per_s * self.rvx, self._drag_per_s * self.rvy  # against the drag
            qx = qy = 0.0
            if piece.turn:
                c = piece.turn * v * v / piece.radius  # centripetal, towards the inside (left for +1)
                qx, qy = -ty * c, tx * c
                cx += qx
                cy += qy
            if len(pieces) == 1 and self._s >= piece.length and v == 0.0 and not self._waiting:
                pieces.clear()  # at rest at the end of the path
        else:
            self.rvx = self.rvy = 0.0
            ax = ay = cx = cy = qx = qy = 0.0
        # altitude and yaw references
        zx = self._z
        if zx.goal != zx.p or zx.v or zx.a:  # (an axis at rest on its goal stays there)
            z_err = zx.goal - zx.p
            zx.step(z_err, env.climb_rate_mm_s, env.descent_rate_mm_s, env.vertical_accel_mm_s2,
                    env.jerk_mm_s3, T, abs(zx.p - z) > Z_LEAD_MM and (zx.p - z) * z_err > 0)
        yx = self._yaw
        if yx.goal != yx.p or yx.v or yx.a:
            y_err = math.remainder(yx.goal - yx.p, W360)
            lead = math.remainder(self._yaw_smooth[-1][0] - yaw, W360)  # of the yaw flown
            yx.step(y_err, env.yaw_rate_steps_s, env.yaw_rate_steps_s, env.yaw_accel_steps_s2,
                    env.yaw_accel_steps_s2 / JERK_RISE_S, T, abs(lead) > YAW_LEAD_STEPS and lead * y_err > 0)
            if yx.p > W360 / 2 or yx.p <= -W360 / 2:
                yx.p = math.remainder(yx.p, W360)
                yx.goal = yx.p + math.remainder(yx.goal - yx.p, W360)
        # the reference flown: the path's point, velocity and acceleration (along it, centripetal,
        # against the drag), the centripetal share apart, and the yaw and its rate, each low-passed
        # REFERENCE_STAGES times alike (one smooth trajectory); then lifted out of the turns, and
        # the attitude and the cyclic it needs
        w = self._smooth_weight
        last = self._smooth[-1]
        q0x, q0y = last[6], last[7]
        v0, v1, v2, v3, v4, v5, v6, v7 = self.rx, self.ry, self.rvx, self.rvy, cx + ax, cy + ay, qx, qy
        for f in self._smooth:  # each stage low-passes the one before (written out: every period)
            a0, a1, a2, a3, a4, a5, a6, a7 = f
            v0 = a0 + w * (v0 - a0)
            v1 = a1 + w * (v1 - a1)
            v2 = a2 + w * (v2 - a2)
            v3 = a3 + w * (v3 - a3)
            v4 = a4 + w * (v4 - a4)
            v5 = a5 + w * (v5 - a5)
            v6 = a6 + w * (v6 - a6)
            v7 = a7 + w * (v7 - a7)
            f[:] = (v0, v1, v2, v3, v4, v5, v6, v7)
        yaw_p, yaw_v = yx.p, yx.v
        for f in self._yaw_smooth:  # the yaw the short way round, kept in (-W360/2, W360/2]
            d = yaw_p - f[0]
            if d > W360 / 2 or d <= -W360 / 2:
                d = math.remainder(d, W360)
            yaw_p = f[0] + w * d
            if yaw_p > W360 / 2 or yaw_p <= -W360 / 2:
                yaw_p = math.remainder(yaw_p, W360)
            f[0] = yaw_p
            yaw_v = f[1] = f[1] + w * (yaw_v - f[1])
        if self._v == 0.0 and self._a == 0.0:
            self._settle(yx)
        fx, fy, fvx, fvy, ax, ay, qx, qy = self._smooth[-1]
        # out of the turns: the smoothed centripetal acceleration times corner_lift_s2, and its
        # first and second differences for the velocity and the acceleration (one trajectory)
        m = self._corner_lift
        dqx, dqy = qx - q0x, qy - q0y
        fx -= m * qx
        fy -= m * qy
        fvx -= m * dqx / T
        fvy -= m * dqy / T
        ax -= m * (dqx - self._dq[0]) / (T * T)
        ay -= m * (dqy - self._dq[1]) / (T * T)
        self._dq = (dqx, dqy)
        yaw_p, yaw_v = self._yaw_smooth[-1]
        s, c = sincos_steps(yaw)
        k = self._att_per_accel
        bx_ff = -k * (c * ay - s * ax)
        by_ff = k * (c * ax + s * ay)
        ff = self.feedforward
        ff[1] = (bx_ff - self._bx) / T * self._cyclic_per_rate[0]
        ff[2] = (by_ff - self._by) / T * self._cyclic_per_rate[1]
        self._bx, self._by = bx_ff, by_ff
        # arrival
        tx_, ty_, tz_, _ = self.target
        if mode == VERTICAL:
            self.arrived = abs(z - tz_) <= p.tolerance_z_mm
        elif mode == GOTO:
            if self._waiting:
                piece = pieces[0]  # waiting holds its leg in place
                if (abs(z - piece.z_goal) <= p.tolerance_z_mm and (piece.heading is None or abs(
                        math.remainder(piece.heading - yaw, W360)) <= p.heading_tolerance_steps)):
                    self._waiting = False
                    self.phase = 2
            elif self._leg_vid >= self._target_vid:
                if self.acceptance_mm is not None:
                    inside = math.hypot(x - tx_, y - ty_) <= self.acceptance_mm
                else:
                    inside = abs(x - tx_) <= p.tolerance_xy_mm and abs(y - ty_) <= p.tolerance_xy_mm
                self.arrived = inside and abs(z - tz_) <= p.tolerance_z_mm
        self._ref = ref = (fx, fy, zx.p, fvx, fvy, zx.v, bx_ff, by_ff, yaw_p, yaw_v, self.hover_rpm)
        return ref
