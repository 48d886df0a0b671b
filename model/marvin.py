"""The MARVIN airframe: the MARVIN-derived helicopter model flown by the LQR and the two-phase guidance.

The source's UAVRealSimulator (section 4.4): :class:`~model.helicopter.HelicopterModel`
(the plant), :class:`~model.controller.LqrController` with kappa(yaw), and
:class:`~model.guidance.TwoPhaseGuidance`, behind the
:class:`~model.airframe.Airframe` interface. Units: mm, mm/s, steps, steps/s,
rpm, servo units, s.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np

from model.airframe import Airframe
from model.controller import LqrController
from model.estimator import Estimator, TruthEstimator
from model.guidance import IDLE, TwoPhaseGuidance
from model.helicopter import ActuatorFaults, HelicopterModel
from model.kappa import GainTable, make_kappa
from model.linear import design_ab
from model.lqr import closed_loop_spectral_radius
from model.params import ControlParams, EnvelopeParams, GuidanceParams, HelicopterParams

__all__ = ["MarvinAirframe", "design_controller", "lagged_spectral_radius", "MAX_SPECTRAL_RADIUS"]


def design_controller(heli: HelicopterParams, control: ControlParams, period_s: float,
                      gain_table: GainTable | None = None, servos=None, controller_class=LqrController):
    """The controller ``control`` describes, designed on ``heli`` (with its servo lag): a
    ``controller_class`` (LqrController or its compiled twin) flying the designed kappa.

    Raises ValueError saying why when the design has no stabilising solution
    (e.g. a servo lag the LQR cannot stabilise) or a given table does not fit
    the law (its number of design states).
    """
    kappa = _designed_kappa(heli, control, period_s) if gain_table is None else _checked_kappa(
        heli, control, period_s, gain_table)
    return controller_class(heli, kappa, period_s, control, servos)


@functools.lru_cache(maxsize=256)
def _designed_kappa(heli: HelicopterParams, control: ControlParams, period_s: float):
    """The kappa ``control`` designs on ``heli`` (checked, see design_controller): a pure function of
    frozen settings, so vehicles of one design (a fleet, a batch) share one solve."""
    return _checked_kappa(heli, control, period_s, None)


def _checked_kappa(heli: HelicopterParams, control: ControlParams, period_s: float, gain_table):
    try:
        kappa = make_kappa(heli, period_s, control, gain_table)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"the LQR design ({control.law}) has no stabilising solution for this model "
                         f"(servo_alpha {heli.servo_alpha:g}): {exc}") from None
    if kappa.layout.law != control.law:
        raise ValueError(f"the gain table is designed for the {kappa.layout.law} law "
                         f"({kappa.layout.size} states), the configuration's law is {control.law}")
    radius = lagged_spectral_radius(heli, period_s, kappa.gain(0.0))
    if radius > MAX_SPECTRAL_RADIUS:
        raise ValueError(
            f"servo_alpha {heli.servo_alpha:g}: the {control.law} law does not stabilise this servo lag "
            f"(closed-loop spectral radius {radius:.4f} with the lag, above {MAX_SPECTRAL_RADIUS:g}"
            + (": the seed law is designed without the lag; use law lqi or lqr" if control.law == "seed" else "")
            + ")")
    return kappa


MAX_SPECTRAL_RADIUS = 0.98
"""The largest closed-loop spectral radius (plant with its servo lag, integrators left out) a
design is flown with: measured, the seed law flies the figure-eight at 0.966 (servo_alpha 0.25)
and fails at 0.993 (0.2)."""


def lagged_spectral_radius(heli: HelicopterParams, period_s: float, K) -> float:
    """max |eig| of the plant with its servo lag under the gain K (5 x 11, 16 or 20) at yaw 0,
    integrators left out (their slow poles are a design choice, not a margin)."""
    A, B = design_ab(heli, period_s, 0.0, "lqr")
    K = np.asarray(K, float)[:, :16]
    if K.shape[1] == 11:  # designed without the lag: it ignores the servos' positions
        K = np.hstack([K, np.zeros((5, 5))])
    return closed_loop_spectral_radius(A, B, K)


class MarvinAirframe(Airframe):
    """HelicopterModel + LqrController + TwoPhaseGuidance, flown on an estimate.

    ``navigation`` (:mod:`model.estimator`) is what the controller and the
    guidance see: the plant's truth by default (``TruthEstimator``), or the
    Kalman filter on the sensors. The wind and the actuator faults act on the
    plant (:meth:`fly_in`, :meth:`set_faults`).
    """

    name = "marvin"
    _plant_class = HelicopterModel
    _controller_class = LqrController

    @property
    def servo_alpha(self) -> float:
        return self.params.servo_alpha

    def _guidance(self, params: GuidanceParams, envelope: EnvelopeParams, period_s: float, heli: HelicopterParams):
        return TwoPhaseGuidance(params, envelope, period_s, heli)

    def __init__(self, heli: HelicopterParams, control: ControlParams, guidance: GuidanceParams,
                 period_s: float, *, x: float = 0.0, y: float = 0.0, z: float = 0.0,
                 yaw_steps: float = 0.0, navigation: Estimator | None = None,
                 envelope: EnvelopeParams | None = None, gain_table: GainTable | None = None,
                 flown: HelicopterParams | None = None) -> None:
        self.period_s = period_s
        self.params = heli
        """The helicopter as designed: the law's, the on-board model's and the guidance's; the plant
        flies ``flown`` (default the same; ``[plant]``'s parameter error applied to it, see
        :class:`~model.params.PlantError`)."""
        self.control = control
        self._gain_table = gain_table
        idle = heli.idle_inputs
        self.plant = self._plant_class(heli if flown is None else flown, period_s, x=x, y=y, z=z,
                                       yaw_steps=yaw_steps, inputs=heli.hover_inputs if z > 0 else idle)
        self.controller = design_controller(heli, control, period_s, gain_table, self.plant.u_applied,
                                            self._controller_class)
        self.guidance = self._guidance(guidance, envelope or EnvelopeParams(), period_s, heli)
        self.navigation = navigation if navigation is not None else TruthEstimator()
        self.navigation.attach(self.plant)
        self._ref = self.guidance.reference(self.navigation.state())
        self._idle_command = list(idle)
        self.controller.command = list(idle)  # the command sent: the law's last, idle until it flies
        self.saturated = False
        self.wind = None
        self.air_mm_s = (0.0, 0.0, 0.0)
        self._air_moving = False
        self._steps = 0
        self._period_ms = round(period_s * 1000)
        if z > 0:
            self.hold()

    def retune(self, guidance: GuidanceParams, servo_alpha: float | None = None,
               envelope: EnvelopeParams | None = None) -> None:
        """New guidance, envelope or servo lag; a new lag redesigns the controller on it.

        ValueError (nothing changed) when the lag is out of range or the
        design cannot stabilise it.
        """
        if servo_alpha is not None:
            params = replace(self.params, servo_alpha=servo_alpha)
            table = self._gain_table
            if table is not None:  # a table is the design of one lag: tabulate the new one
                from model.kappa import build_gain_table, weights

                try:
                    table = build_gain_table(params, self.period_s, *weights(self.control), step=8)
                except np.linalg.LinAlgError as exc:
                    raise ValueError(f"servo_alpha {servo_alpha:g}: no stabilising LQR design: {exc}") from None
            controller = design_controller(params, self.control, self.period_s, table, self.controller.servos,
                                           self._controller_class)
            controller.integrals = self.controller.integrals
            controller.command = self.controller.command
            self.params, self._gain_table, self.controller = params, table, controller
            self.plant.set_params(replace(self.plant.params, servo_alpha=servo_alpha))  # (its error kept)
            self.navigation.set_params(params)
        self.guidance.params = guidance
        if envelope is not None:
            self.guidance.envelope = envelope

    def set_ahead(self, ahead) -> None:
        self.guidance.set_ahead(ahead)

    # orders
    def idle(self) -> None:
        self.guidance.idle()

    def _estimate(self):
        """The estimated state as the guidance's orders take it (11 values)."""
        return self.navigation.state()

    def hold(self) -> None:
        self.guidance.hold(self._estimate())

    def vertical(self, z_mm: float) -> None:
        self.guidance.vertical(self._estimate(), z_mm)

    def goto(self, x_mm, y_mm, z_mm, heading_steps, acceptance_mm=None, ahead=()) -> None:
        self.guidance.goto(self._estimate(), x_mm, y_mm, z_mm, heading_steps, acceptance_mm, ahead)

    def fly_in(self, wind) -> None:
        self.wind = wind

    def _blow(self) -> None:
        """The air at the true position for the step about to be flown (the wind's time: steps flown)."""
        wind = self.wind
        if wind is None or wind.quiet:
            if self._air_moving:
                self.plant.wind_mm_s = self.air_mm_s = (0.0, 0.0, 0.0)
                self._air_moving = False
            return
        plant = self.plant
        air = self.air_mm_s = wind.sample(self._steps * self._period_ms / 1000.0, plant.z, plant.vx, plant.vy)
        self.plant.wind_mm_s = air
        self._air_moving = True

    def set_faults(self, actuators: ActuatorFaults, sensors) -> None:
        self.plant.faults = actuators
        self.navigation.set_faults(sensors)

    @property
    def speed_mm_s(self) -> float:
        return self.guidance.speed_mm_s

    @speed_mm_s.setter
    def speed_mm_s(self, value: float) -> None:
        self.guidance.speed_mm_s = value

    @property
    def arrived(self) -> bool:
        return self.guidance.arrived

    @property
    def mode(self) -> str:
        return self.guidance.mode

    @property
    def phase(self) -> int:
        return self.guidance.phase

    @property
    def on_ground(self) -> bool:
        return self.plant.on_ground

    @property
    def touchdown_mm_s(self) -> float:
        return self.plant.touchdown_mm_s

    @property
    def tilt_steps(self) -> float:
        plant = self.plant
        bx, by = abs(plant.Bx), abs(plant.By)
        return bx if bx > by else by

    def step(self) -> None:
        """The air at the vehicle -> guidance and control law on the estimate -> plant -> estimator, one period."""
        self._blow()
        plant = self.plant
        state = self.navigation.state()
        controller = self.controller
        if self.guidance.mode == IDLE:
            controller.reset_on_ground(self._idle_command)
            self.saturated = False
        else:
            self._ref = self.guidance.reference(state)
            controller.actuation(state, self._ref, self.guidance.feedforward, not plant.on_ground)
            self.saturated = controller.saturated
        command = controller.command
        plant.step(command)
        self.navigation.update(command)
        self._steps += 1

    def outputs(self) -> tuple[float, ...]:
        return self.plant.outputs()

    def estimated_outputs(self) -> tuple[float, ...]:
        return self.navigation.outputs()

    def estimated_wind_mm_s(self) -> tuple[float, float, float] | None:
        return self.navigation.wind_estimate_mm_s()

    def inputs(self) -> tuple[float, ...]:
        return tuple(self.controller.command)

    def reference(self) -> tuple[float, ...]:
        return self._ref
