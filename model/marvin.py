"""The MARVIN airframe: the MARVIN-derived helicopter model flown by the LQR and the two-phase guidance.

The source's UAVRealSimulator (section 4.4): :class:`~model.helicopter.HelicopterModel`
(the plant), :class:`~model.controller.LqrController` with kappa(yaw), and
:class:`~model.guidance.TwoPhaseGuidance`, behind the
:class:`~model.airframe.Airframe` interface. Units: mm, mm/s, steps, steps/s,
rpm, servo units, s.
"""

from __future__ import annotations

from dataclasses import replace

from model.airframe import Airframe
from model.controller import LqrController
from model.estimator import Estimator, TruthEstimator
from model.guidance import IDLE, TwoPhaseGuidance
from model.helicopter import ActuatorFaults, HelicopterModel
from model.kappa import GainTable, make_kappa
from model.params import ControlParams, GuidanceParams, HelicopterParams

__all__ = ["MarvinAirframe"]


class MarvinAirframe(Airframe):
    """HelicopterModel + LqrController + TwoPhaseGuidance, flown on an estimate.

    ``navigation`` (:mod:`model.estimator`) is what the controller and the
    guidance see: the plant's truth by default (``TruthEstimator``), or the
    Kalman filter on the sensors. The wind and the actuator faults act on the
    plant (:meth:`set_wind`, :meth:`set_faults`).
    """

    name = "marvin"

    def __init__(self, heli: HelicopterParams, control: ControlParams, guidance: GuidanceParams,
                 period_s: float, *, x: float = 0.0, y: float = 0.0, z: float = 0.0,
                 yaw_steps: float = 0.0, navigation: Estimator | None = None,
                 gain_table: GainTable | None = None) -> None:
        self.period_s = period_s
        self.params = heli
        self.plant = HelicopterModel(heli, period_s, x=x, y=y, z=z, yaw_steps=yaw_steps,
                                     inputs=self._idle_inputs(heli))
        self.controller = LqrController(heli, make_kappa(heli, period_s, control, gain_table),
                                        control.max_position_error_mm, control.max_velocity_error_mm_s)
        self.guidance = TwoPhaseGuidance(guidance, period_s, heli.E6)
        self.navigation = navigation if navigation is not None else TruthEstimator()
        self.navigation.attach(self.plant)
        self._ref = self.guidance.reference(self.navigation.state())
        self._command = list(self._idle_inputs(heli))
        self.saturated = False
        if z > 0:
            self.hold()

    @staticmethod
    def _idle_inputs(p: HelicopterParams) -> tuple[float, ...]:
        # On the ground: no collective, cyclic centred, tail neutral, throttle
        # closed -- with spc = sth = 0 the rotor keeps its speed (Ec 4.4.1).
        return (float(p.spc_min), 0.0, 0.0, float(p.E8), float(p.sth_min))

    def retune(self, guidance: GuidanceParams, servo_alpha: float | None = None) -> None:
        self.guidance.params = guidance
        if servo_alpha is not None:
            self.params = replace(self.params, servo_alpha=servo_alpha)
            self.plant.set_params(self.params)
            self.navigation.set_params(self.params)

    def set_pass_through(self, pass_through: bool) -> None:
        self.guidance.pass_through = pass_through

    # orders
    def idle(self) -> None:
        self.guidance.idle()

    def hold(self) -> None:
        self.guidance.hold(self.navigation.state())

    def vertical(self, z_mm: float) -> None:
        self.guidance.vertical(self.navigation.state(), z_mm)

    def goto(self, x_mm, y_mm, z_mm, heading_steps, acceptance_mm=None, pass_through=False) -> None:
        self.guidance.goto(self.navigation.state(), x_mm, y_mm, z_mm, heading_steps, acceptance_mm,
                           pass_through)

    def set_wind(self, wx_mm_s: float, wy_mm_s: float, wz_mm_s: float) -> None:
        self.plant.wind_mm_s = (wx_mm_s, wy_mm_s, wz_mm_s)

    def set_faults(self, actuators: ActuatorFaults, sensors) -> None:
        self.plant.faults = actuators
        self.navigation.set_faults(sensors)

    @property
    def speed_mm_s(self) -> float:
        return self.guidance.speed_mm_s

    @speed_mm_s.setter
    def speed_mm_s(self, value: float) -> None:
        self.guidance.speed_mm_s = float(value)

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

    def step(self) -> None:
        plant = self.plant
        state = self.navigation.state()
        if self.guidance.mode == IDLE:
            self._command = list(self._idle_inputs(self.params))
            self.saturated = False
        else:
            self._ref = self.guidance.reference(state)
            self._command = self.controller.actuation(state, self._ref)
            self.saturated = self.controller.saturated
        plant.step(self._command)
        self.navigation.update(self._command)

    def outputs(self) -> tuple[float, ...]:
        return self.plant.outputs()

    def estimated_outputs(self) -> tuple[float, ...]:
        return self.navigation.outputs()

    def estimated_wind_mm_s(self) -> tuple[float, float, float] | None:
        return self.navigation.wind_estimate_mm_s()

    def inputs(self) -> tuple[float, ...]:
        return tuple(self._command)

    def reference(self) -> tuple[float, ...]:
        return self._ref
