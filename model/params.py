"""Parameters of the helicopter model, its controller and its guidance, in one place.

Every number the physics and the control law use lives in one of these frozen
dataclasses; their defaults are the values of the source (chapter 4.4, with the
hover corrections E2 = E7*E3*E6/max(spc) and k4 = E8/max(sph)) and of
``model-notes.md``. Configuration files override them (``sitl.runtime.config``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

__all__ = [
    "HelicopterParams",
    "PlantError",
    "ControlParams",
    "GuidanceParams",
    "EnvelopeParams",
    "DESIGN_LAWS",
    "SERVO_ALPHA_MIN",
    "servo_time_constant_s",
    "INPUT_NAMES",
    "STATE_NAMES",
    "OUTPUT_NAMES",
]

INPUT_NAMES = ("spc", "spx", "spy", "sph", "sth")
"""The five servo inputs: collective, cyclic x, cyclic y, tail rotor, throttle."""

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "Bx", "By", "Bz", "Wz", "Wr")
"""The eleven states, in the order of the linearised model and of K's columns."""

OUTPUT_NAMES = ("x", "y", "z", "vx", "vy", "vz", "Bx", "By", "Bz", "Wx", "Wy", "Wz", "Wr")
"""The thirteen outputs: the states plus Wx, Wy (set from the cyclic, not integrated)."""


SERVO_ALPHA_MIN = 0.1
"""The slowest servo lag accepted: measured, every law flies the figure-eight at 0.07 and not at 0.05
(the inputs saturate); 0.1 keeps a margin (``tests/test_flight.py`` flies it)."""


def servo_time_constant_s(alpha: float, period_s: float = 0.05) -> float:
    """The time constant of the servo lag ``u_applied += alpha (u_cmd - u_applied)`` per period."""
    return math.inf if alpha <= 0 else 0.0 if alpha >= 1 else -period_s / math.log(1.0 - alpha)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class HelicopterParams:
    """The MARVIN-derived model's constants (units: mm, s, steps, rpm, servo units).

    ``k1..k4`` and ``E1..E10`` as the source names them; ``*_min/*_max`` are the
    integer input ranges (``max(spc)`` and ``max(sph)`` of the equations are
    ``spc_max`` and ``sph_max``); ``servo_alpha`` is the first-order servo lag
    ``u_applied += alpha * (u_cmd - u_applied)`` per step (1 disables it);
    ``gravity`` is g in mm/s^2. ``drag_per_s`` (1/s, >= 0) is an addition to
    the source's model: linear drag on the airspeed, ``dv/dt -= drag (v - wind)``
    on every axis (``model.helicopter``); 0 gives the source's model exactly.
    """

    k1: float = 1 / 50
    k2: float = 1 / 70
    k3: float = 2.0
    k4: float = 0.36
    E1: float = 1100.0
    E2: float = 806.4
    E3: float = 1.5
    E4x: float = 1024.0
    E4y: float = 1024.0
    E5x: float = 500.0
    E5y: float = 500.0
    E6: float = 1120.0
    E7: float = 720.0
    E8: float = 360.0
    E9: float = 4.8
    E10: float = 10.0
    spc_min: int = 0
    spc_max: int = 1500
    spx_min: int = -500
    spx_max: int = 500
    spy_min: int = -500
    spy_max: int = 500
    sph_min: int = 0
    sph_max: int = 1000
    sth_min: int = 0
    sth_max: int = 1000
    servo_alpha: float = 0.5
    gravity: float = 9810.0
    drag_per_s: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
        for name in ("k1", "k2", "k3", "k4", "E1", "E2", "E3", "E5x", "E5y", "E6", "E10", "gravity"):
            _positive(name, getattr(self, name))
        for name in INPUT_NAMES:
            lo, hi = getattr(self, f"{name}_min"), getattr(self, f"{name}_max")
            if lo >= hi:
                raise ValueError(f"{name}_min ({lo}) must be below {name}_max ({hi})")
        if not SERVO_ALPHA_MIN <= self.servo_alpha <= 1:
            raise ValueError(
                f"servo_alpha must be in [{SERVO_ALPHA_MIN:g}, 1], got {self.servo_alpha!r}: a slower servo "
                f"(time constant above {servo_time_constant_s(SERVO_ALPHA_MIN):.2f} s per 50 ms step) is one "
                "the controller cannot stabilise within the input ranges (the figure-eight saturates and "
                "diverges), although its linear design is stable")
        if not 0 <= self.drag_per_s <= 10:
            raise ValueError(f"drag_per_s must be in 0..10 (1/s), got {self.drag_per_s!r}")

    @property
    def input_bounds(self) -> tuple[tuple[int, int], ...]:
        """(min, max) of each input, in INPUT_NAMES order."""
        return tuple((getattr(self, f"{n}_min"), getattr(self, f"{n}_max")) for n in INPUT_NAMES)

    @property
    def hover_inputs(self) -> tuple[float, float, float, float, float]:
        """u^h: spc = E7, spx = spy = 0, sph = E8, sth = k2/k1 (E6/E1)^2 E7."""
        sth = self.k2 / self.k1 * (self.E6 / self.E1) ** 2 * self.E7
        return (self.E7, 0.0, 0.0, self.E8, sth)

    @property
    def idle_inputs(self) -> tuple[float, float, float, float, float]:
        """The inputs on the ground: no collective, cyclic centred, tail neutral, throttle closed --
        with spc = sth = 0 the rotor keeps its speed (Ec 4.4.1)."""
        return (float(self.spc_min), 0.0, 0.0, float(self.E8), float(self.sth_min))

    def hover_residuals(self) -> dict[str, float]:
        """How far the parameters are from the source's hover equations (0 = consistent).

        ``lift``: spc^h/max(spc) * E3 * Wr^h/E2 - 1 (vertical balance, Ecs II.2);
        ``tail``: (E8 - k4 max(sph)) / (k4 max(sph)) (no lateral thrust at hover);
        ``sth``: whether sth^h lies inside the throttle range (0 inside).
        """
        sth = self.hover_inputs[4]
        return {
            "lift": self.E7 / self.spc_max * self.E3 * self.E6 / self.E2 - 1.0,
            "tail": (self.E8 - self.k4 * self.sph_max) / (self.k4 * self.sph_max),
            "sth": 0.0 if self.sth_min <= sth <= self.sth_max else sth,
        }


@dataclass(frozen=True)
class PlantError:
    """How the helicopter flown differs from the one its DSP was designed for (``[plant]``): a factor
    on each of the source's constants of ``[model]`` (:class:`HelicopterParams`' k1..k4 and E1..E10;
    each field names the constant it scales; 1: as designed; finite, > 0).

    The control law, the on-board model (the Kalman filter's prediction), the guidance and the
    DSP's logic all use ``[model]``; only the plant, the simulated helicopter, flies ``[model]``
    with these factors applied (:meth:`applied`), so a flight or a campaign measures what a
    parameter error costs the design -- not a family of helicopters each with a design of its own.
    """

    k1: float = 1.0
    k2: float = 1.0
    k3: float = 1.0
    k4: float = 1.0
    E1: float = 1.0
    E2: float = 1.0
    E3: float = 1.0
    E4x: float = 1.0
    E4y: float = 1.0
    E5x: float = 1.0
    E5y: float = 1.0
    E6: float = 1.0
    E7: float = 1.0
    E8: float = 1.0
    E9: float = 1.0
    E10: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} must be a finite factor > 0 (1: as designed), got {value!r}")

    def _factors(self) -> dict[str, float]:
        """The factors other than 1, by the constant they scale."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != 1.0}

    @property
    def none(self) -> bool:
        """Every factor 1: the plant is the model."""
        return not self._factors()

    def applied(self, heli: HelicopterParams) -> HelicopterParams:
        """``heli`` with each constant times its factor (``heli`` itself when :attr:`none`);
        ValueError if the result is not a valid model."""
        changes = {name: getattr(heli, name) * factor for name, factor in self._factors().items()}
        return replace(heli, **changes) if changes else heli


def _default_q() -> tuple[float, ...]:
    # Bryson-style: 1/(acceptable deviation)^2 in the model's units.
    # x, y, z [mm]; vx, vy, vz [mm/s]; Bx, By, Bz [steps]; Wz [steps/s]; Wr [rpm]
    return (1 / 60**2, 1 / 60**2, 1 / 60**2, 1 / 250**2, 1 / 250**2, 1 / 250**2,
            1 / 40**2, 1 / 40**2, 1 / 12**2, 1 / 25**2, 1 / 40**2)


def _default_r() -> tuple[float, ...]:
    # spc, spx, spy, sph, sth [servo units]: actuation penalised, tail rotor most.
    return (1 / 120**2, 1 / 120**2, 1 / 120**2, 1 / 60**2, 1 / 120**2)


def _default_rate() -> tuple[float, ...]:
    # spc, spx, spy, sph, sth [servo units per step of servo travel / alpha]: the cyclic's servo
    # rate, so that the cyclic moves smoothly (issue 11: its total variation and reversals)
    return (0.0, 1 / 8**2, 1 / 8**2, 0.0, 0.0)


DESIGN_LAWS = ("lqi", "lqr", "seed")
"""The control laws :class:`ControlParams` may name (``model.design`` builds them)."""


def _default_qi() -> tuple[float, ...]:
    # integrals of the x, y, z [mm s] and yaw [steps s] errors: slow enough to stay out of
    # the way of the tracking, fast enough to remove a trim error in ~10 s
    return (1 / 400**2, 1 / 400**2, 1 / 150**2, 1 / 40**2)


@dataclass(frozen=True)
class ControlParams:
    """The LQR design: diagonal weights, the control law and the kappa(yaw) method.

    ``q`` weights the 11 states (STATE_NAMES order, model units), ``r`` the 5
    inputs (INPUT_NAMES order), ``rate`` (>= 0, 1/servo units^2) the servo
    rate of each input: the distance u - ua between the command and the
    position the servo has reached, which the lag closes by alpha a step
    (laws with the lag's states, ``lqr`` and ``lqi``; ``seed`` has none and
    ignores it). ``law`` is one of DESIGN_LAWS:

    * ``lqi`` (default) -- designed on the model with the servo lag's five
      states, plus the integrals of the x, y, z and yaw errors weighted by
      ``qi`` (mm s, steps s): offsets from model errors or wind are removed;
      anti-windup freezes an integral while the inputs saturate and bounds it
      to ``max_integral_mm_s``/``max_integral_yaw_steps_s``;
    * ``lqr`` -- the same design without integrators (plain LQR with the lag);
    * ``seed`` -- the source's plain LQR on the 11 states, designed without
      the servo lag (the law the seed flew: one switch away).

    ``kappa`` is ``exact`` (closed form K(psi) = K(0) T(psi)), ``table``
    (per-yaw Riccati solves over 0..W360/2, extended by the symmetry detected
    in them, as the source's gnrKij/kappa) or ``lin`` (linearise and solve at
    every step, as the source's lin.m). ``max_position_error_mm`` and
    ``max_velocity_error_mm_s`` bound the horizontal errors the gain sees
    (``model.controller``): a safety net that keeps a saturated vehicle from
    diverging after an upset, far above the errors of a tracked trajectory.
    ``cyclic_hold_units`` (laws with the lag's states; ``seed`` ignores it):
    the cyclic's integer commands (spx, spy) keep their last value while the
    law's command stays within this many servo units of it -- a deadband on
    the servo commands that keeps the rounding from flipping a unit back and
    forth on the estimate's noise (0.5 or less: plain rounding; measured,
    README: 0.75 takes the 1 m/s figure-eight's cyclic reversals from 1.1 to
    0.8 per second and leaves a mismatched model's hover within 4 mm, where a
    full unit left it 8 mm off).
    """

    q: tuple[float, ...] = field(default_factory=_default_q)
    r: tuple[float, ...] = field(default_factory=_default_r)
    law: str = "lqi"
    qi: tuple[float, ...] = field(default_factory=_default_qi)
    kappa: str = "exact"
    rate: tuple[float, ...] = field(default_factory=_default_rate)
    max_position_error_mm: float = 1500.0
    max_velocity_error_mm_s: float = 2500.0
    max_integral_mm_s: float = 2000.0
    max_integral_yaw_steps_s: float = 400.0
    cyclic_hold_units: float = 0.75

    KAPPA_METHODS = ("exact", "table", "lin")

    def __post_init__(self) -> None:
        if len(self.q) != 11:
            raise ValueError(f"q needs 11 weights (one per state {STATE_NAMES}), got {len(self.q)}")
        if len(self.r) != 5:
            raise ValueError(f"r needs 5 weights (one per input {INPUT_NAMES}), got {len(self.r)}")
        if len(self.qi) != 4:
            raise ValueError(f"qi needs 4 weights (integrals of x, y, z, yaw), got {len(self.qi)}")
        for i, w in enumerate(self.q):
            if not (math.isfinite(w) and w >= 0):
                raise ValueError(f"q[{i}] ({STATE_NAMES[i]}) must be finite and >= 0, got {w!r}")
        for i, w in enumerate(self.r):
            _positive(f"r[{i}] ({INPUT_NAMES[i]})", w)
        for i, w in enumerate(self.qi):
            _positive(f"qi[{i}] ({('x', 'y', 'z', 'yaw')[i]})", w)
        if len(self.rate) != 5:
            raise ValueError(f"rate needs 5 weights (one per input {INPUT_NAMES}), got {len(self.rate)}")
        for i, w in enumerate(self.rate):
            if not (math.isfinite(w) and w >= 0):
                raise ValueError(f"rate[{i}] ({INPUT_NAMES[i]}) must be finite and >= 0, got {w!r}")
        if not (math.isfinite(self.cyclic_hold_units) and self.cyclic_hold_units >= 0):
            raise ValueError(f"cyclic_hold_units must be finite and >= 0, got {self.cyclic_hold_units!r}")
        for name in ("max_position_error_mm", "max_velocity_error_mm_s", "max_integral_mm_s",
                     "max_integral_yaw_steps_s"):
            _positive(name, getattr(self, name))
        if self.law not in DESIGN_LAWS:
            raise ValueError(f"law must be one of {DESIGN_LAWS}, got {self.law!r}")
        if self.kappa not in self.KAPPA_METHODS:
            raise ValueError(f"kappa must be one of {self.KAPPA_METHODS}, got {self.kappa!r}")


@dataclass(frozen=True)
class GuidanceParams:
    """The two-phase approach and the tolerance box (units: mm, steps).

    ``tolerance_xy_mm``/``tolerance_z_mm``: half-sides of the box in which a
    waypoint counts as reached. ``heading_tolerance_steps``: phase 1 (altitude
    and heading) ends when the heading error is below it and the altitude is
    inside the box. ``corner_deviation_mm``: how far the reference may leave
    the polyline where it rounds a corner it flies through (it never cuts a
    corner by more). ``max_lead_mm``: a safety net -- the reference stops
    advancing (smoothly) while it is further than this from the vehicle, so
    an upset vehicle is not left behind. ``takeoff_height_mm``: the height of
    a take-off.
    """

    tolerance_xy_mm: float = 500.0
    tolerance_z_mm: float = 300.0
    heading_tolerance_steps: float = 57.0  # about 5 degrees
    corner_deviation_mm: float = 30.0
    max_lead_mm: float = 1500.0
    takeoff_height_mm: float = 3000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _positive(f.name, getattr(self, f.name))


@dataclass(frozen=True)
class EnvelopeParams:
    """What the airframe can fly: the limits the guidance plans the reference within.

    Units: mm/s, mm/s^2, mm/s^3, steps/s, steps/s^2. ``cruise_speed_mm_s``:
    the fastest horizontal speed (a commanded speed above it is flown at it,
    and said). ``accel_mm_s2``: horizontal acceleration and braking along the
    path (a tilt of atan(accel/g); 2 m/s^2 is about 11.5 deg);
    ``lateral_accel_mm_s2``: the centripetal acceleration allowed in a turn
    (the turn's speed is sqrt(lateral_accel * radius)); ``jerk_mm_s3``: how
    fast either acceleration may change. ``climb_rate_mm_s`` and
    ``descent_rate_mm_s``: vertical speeds, reached with ``vertical_accel_mm_s2``.
    ``yaw_rate_steps_s`` and ``yaw_accel_steps_s2``: heading changes.
    Defaults: a MARVIN-class helicopter (8 m/s cruise, 30 deg/s yaw).
    """

    cruise_speed_mm_s: float = 8000.0
    accel_mm_s2: float = 2000.0
    lateral_accel_mm_s2: float = 2000.0
    jerk_mm_s3: float = 4000.0
    climb_rate_mm_s: float = 1000.0
    descent_rate_mm_s: float = 800.0
    vertical_accel_mm_s2: float = 1000.0
    yaw_rate_steps_s: float = 340.0  # about 30 deg/s
    yaw_accel_steps_s2: float = 680.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _positive(f.name, getattr(self, f.name))
        g = HelicopterParams().gravity
        for name in ("accel_mm_s2", "lateral_accel_mm_s2"):
            if getattr(self, name) > 0.5 * g:
                raise ValueError(f"{name} must be at most g/2 = {0.5 * g:g} mm/s^2 (a tilt the "
                                 f"small-angle model flies), got {getattr(self, name)!r}")

    def clamp_speed(self, speed_mm_s: float) -> float:
        """The horizontal speed flown when ``speed_mm_s`` is commanded."""
        return min(speed_mm_s, self.cruise_speed_mm_s)

