"""Airframes: a flight model and its autopilot behind one interface.

The vehicle's logic (``sitl.core.vehicle``) gives an airframe orders -- ``idle``,
``hold``, ``vertical``, ``goto`` -- and calls :meth:`Airframe.step` once per
control period. Two airframes exist, chosen at start-up by name
(:data:`model.airframes.AIRFRAMES`): ``marvin`` (:mod:`model.marvin`, the
MARVIN-derived model flown by the LQR controller and the two-phase guidance,
the source's UAVRealSimulator) and ``primitive`` (:mod:`model.primitive`, the
source's kinematic UAVSimulator).

"Airframe" here is the flown helicopter as the DSP sees it: the physics *and*
the on-board autopilot that turns orders into servo inputs (in ArduPilot's and
RotorPy's SITL the word names the physics alone; here that is
:class:`model.helicopter.HelicopterModel`, the plant).
Units: mm, mm/s, steps, steps/s, rpm, servo units, s.
"""

from __future__ import annotations

from model.helicopter import ActuatorFaults
from model.params import EnvelopeParams, GuidanceParams

__all__ = ["Airframe"]


class Airframe:
    """The interface every airframe implements.

    Orders: :meth:`idle`, :meth:`hold`, :meth:`vertical`, :meth:`goto`;
    ``speed_mm_s`` is the horizontal speed in force (read every step).
    Environment: :meth:`fly_in` (the wind field it flies in, sampled every step)
    and :meth:`set_faults` (failed actuators and sensors); a model without air
    or without those parts ignores them.
    Readings: :meth:`outputs` (13 values, OUTPUT_NAMES order: the truth),
    :meth:`estimated_outputs` (the same 13 as the on-board estimator believes
    them: what the vehicle reports and flies on), :meth:`inputs`
    (the 5 servo inputs applied last), :meth:`reference` (x^h, 11 values),
    ``arrived`` (target of goto/vertical inside the tolerance box),
    ``on_ground`` and ``saturated`` (some input clamped at the last step).
    """

    name = ""
    controlled = True
    """Flown by the ``[control]`` law (and its kappa); False for a model that moves without one."""
    period_s: float
    speed_mm_s: float
    arrived: bool
    on_ground: bool
    saturated: bool
    touchdown_mm_s: float = 0.0
    """Vertical speed (mm/s, <= 0) with which the last step reached the ground; 0 if it did not."""

    def step(self) -> None: ...
    @property
    def tilt_steps(self) -> float:
        """The larger of the true roll and pitch magnitudes (steps): what a crash is judged by."""
        bx, by = self.outputs()[6:8]
        return max(abs(bx), abs(by))
    @property
    def servo_alpha(self) -> float | None:
        """The servo lag flown (alpha of the first-order servo model); None for a model without servos."""
        return None
    def retune(self, guidance: GuidanceParams, servo_alpha: float | None = None,
               envelope: EnvelopeParams | None = None) -> None:
        """Fly with new guidance parameters (envelope, and servo lag where the model has one) from now on.

        A value the airframe cannot fly raises ValueError (with the reason) and changes nothing.
        """
    def set_ahead(self, ahead: tuple[tuple[float, float, float, float | None], ...]) -> None:
        """The waypoints (x, y, z mm, heading steps or None) after the current ``goto``'s that the
        flight may flow into without stopping, in order (empty: stop at the current one)."""
    def idle(self) -> None: ...
    def hold(self) -> None: ...
    def vertical(self, z_mm: float) -> None: ...
    def goto(self, x_mm: float, y_mm: float, z_mm: float, heading_steps: float | None,
             acceptance_mm: float | None = None,
             ahead: tuple[tuple[float, float, float, float | None], ...] = ()) -> None: ...
    def fly_in(self, wind) -> None:
        """Fly in ``wind`` (a :class:`model.wind.WindField`, None for still air) from the next step:
        the airframe samples it at its true position every step. A model without air ignores it."""
    air_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The air velocity (model frame, mm/s) the last step was flown in (truth)."""
    def set_faults(self, actuators: ActuatorFaults, sensors) -> None:
        """Fly with these failed actuators and sensors (``model.sensors.SensorFaults``) from now on."""
    def outputs(self) -> tuple[float, ...]: ...
    def estimated_outputs(self) -> tuple[float, ...]:
        return self.outputs()
    def estimated_wind_mm_s(self) -> tuple[float, float, float] | None:
        """The air velocity (model frame, mm/s) the autopilot infers; None if it infers none."""
        return None
    def inputs(self) -> tuple[float, ...]: ...
    def reference(self) -> tuple[float, ...]: ...
    @property
    def mode(self) -> str: ...
    @property
    def phase(self) -> int: ...
