"""What the autopilot believes: the state the controller and the guidance fly on.

Two estimators behind one small interface (:class:`Estimator`), chosen by
``[estimator] kind`` (``sitl --estimator truth|kalman``):

* ``truth`` (:class:`TruthEstimator`): the plant's exact state, no sensors --
  the behaviour before sensors existed, for control design.
* ``kalman`` (:class:`KalmanEstimator`): a Kalman filter on the model the
  controller already has, fed with the inputs and the sensors
  (:mod:`model.sensors`).

The Kalman filter. *Predict*: the on-board copy of the MARVIN model
(:class:`~model.helicopter.HelicopterModel` with the nominal parameters, calm
air, no faults) is stepped with the commanded inputs -- its own servo lag
included -- from the current estimate, plus an estimated *disturbance
acceleration* (x, y, z; mm/s^2, a random walk) that stands for everything the
model lacks: the drag of the wind above all (``wind ~= disturbance /
drag_per_s``, :meth:`KalmanEstimator.wind_estimate_mm_s`), so a steady wind
biases neither the position nor the velocity estimate. *Correct*: each
reading updates the states it measures with the steady-state Kalman gain of
the linearised model (:mod:`model.linear`) at hover, which decouples into
small blocks whose gains are computed once at start-up by iterating the
Riccati equation over one GPS cycle (a periodic filter: the GPS comes every
few steps, the AHRS, rotor-speed sensor and altimeter every step):

* horizontal, per axis: position, velocity, disturbance <- GPS position and velocity;
* vertical: height, climb rate, disturbance <- altimeter (every step), GPS height and climb rate;
* roll and pitch, each: angle <- AHRS angle;
* yaw: heading, yaw rate <- AHRS heading, yaw-rate gyro;
* rotor: speed <- rotor-speed sensor;
* on the ground (the skid switch) the vehicle is at rest where it was: no
  position, height or velocity correction, no disturbance.

In calm air the horizontal blocks fly a second set of gains, computed for a
smaller process noise, chosen by the smoothed mean square of the GPS
innovations (``EstimatorParams.adaptive``: :data:`CALM_BELOW`,
:data:`CALM_ABOVE`). A late GPS sample (``gps_latency_ms``) is compared with the estimate of the
time it was taken and the correction applied now. A failed sensor simply
stops correcting its block (the estimate then runs on the model alone: a lost
GPS drifts with the disturbance estimate; a frozen one pulls the estimate
towards its stale fix). Constant gains cost a few multiplications per step
(``bench/bench_core.py`` prints the cost); their price is a slower
re-convergence after an outage than a time-varying filter would have.
Units: the model's (mm, mm/s, steps, steps/s, rpm).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from model.helicopter import HelicopterModel
from model.params import HelicopterParams
from model.units import W360
from model.sensors import SensorFaults, SensorParams, SensorSuite

__all__ = ["EstimatorParams", "Estimator", "OnBoardModelEstimator", "TruthEstimator", "KalmanEstimator", "make_estimator",
           "periodic_kalman_gains", "kalman_gains", "horizontal_gains", "gps_variances", "innovation_weight", "rotor_decay",
           "CALM_BELOW", "CALM_ABOVE", "INNOVATION_TAU_S"]

_MIN_VARIANCE = 1.0
"""Floor on a reading's variance (its units squared): a noiseless sensor still leaves the filter a model."""
INNOVATION_TAU_S = 3.0
"""The horizontal GPS innovations' mean square (each over its reading's variance) is smoothed over this."""
CALM_BELOW = 1.5
CALM_ABOVE = 1.8
"""The filter turns to its calm air gains when the smoothed mean square falls below CALM_BELOW and back
above CALM_ABOVE. Measured on the 1 m/s figure-eight with the default sensors (smoothed, 5 to 95 %):
calm air 1.0-1.4 (the filter's own uncertainty adds a fifth to the readings' variance), light
turbulence in a 5 m/s wind 1.8-3.5, moderate 3.7-9.7."""


@dataclass(frozen=True)
class EstimatorParams:
    """The ``[estimator]`` section.

    ``kind``: ``kalman`` or ``truth``. The Kalman filter's process noise
    (standard deviations per sqrt(s), model units): ``accel_noise_mm_s2``
    (unmodelled acceleration), ``disturbance_noise_mm_s3`` (how fast the
    disturbance acceleration -- the wind's drag -- may change),
    ``attitude_noise_steps`` (roll and pitch), ``yaw_accel_noise_steps_s2``,
    ``rotor_noise_rpm``. ``spread_gps``: a GPS sample's horizontal correction
    (position, velocity and disturbance) is applied in equal shares over the
    steps until the next sample is due, as flight estimators smooth what
    their controllers read (PX4's output predictor); False applies it at once
    (the textbook filter). ``adaptive``: in calm air (the horizontal GPS
    innovations as small as the readings' noise, :data:`CALM_BELOW`) the
    horizontal filter runs on a smaller process noise, ``calm_accel_noise_mm_s2``
    and ``calm_disturbance_noise_mm_s3``, so less of the GPS noise reaches the
    controller; when the innovations grow (turbulence, a gust, a wind that
    starts, a failing GPS: :data:`CALM_ABOVE`) it is back on the defaults
    within a few seconds. False keeps the defaults always.

    Defaults (measured, README): the on-board model is the plant's, so little
    unmodelled acceleration (10 mm/s^2 per sqrt(s)) and attitude change (1 step
    per sqrt(s)) are left to the filter -- the disturbance state takes the
    wind's drag --, which keeps the estimate smooth: at 100 mm/s^2 and 5 steps
    the GPS and AHRS noise went through to the cyclic (520 units/s of total
    variation on the 1 m/s figure-eight instead of ~150 on the truth). With the
    GPS at 10 Hz on the 20 Hz loop, a correction applied at once stepped the
    estimate every other step and the cyclic flipped a unit back and forth with
    it: spreading it took the 1 m/s figure-eight's cyclic reversals from 2.4 to
    1.8 per second (README, issue 11). The calm air process noise (0.3 mm/s^2,
    1 mm/s^3) is what the whole flight could not afford: flown always, it let
    the figure-eight in moderate turbulence leave its path by 1.83 m instead of
    0.46 (README); adaptive, it takes the 1 m/s figure-eight's cyclic reversals
    from 1.8 to 1.1 per second and leaves the turbulence figure as it was.
    """

    kind: str = "kalman"
    accel_noise_mm_s2: float = 10.0
    disturbance_noise_mm_s3: float = 20.0
    attitude_noise_steps: float = 1.0
    yaw_accel_noise_steps_s2: float = 200.0
    rotor_noise_rpm: float = 10.0
    spread_gps: bool = True
    adaptive: bool = True
    calm_accel_noise_mm_s2: float = 0.3
    calm_disturbance_noise_mm_s3: float = 1.0

    KINDS = ("kalman", "truth")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {self.kind!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("kind", "spread_gps", "adaptive"):
                continue
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} must be a finite number > 0, got {value!r}")


class Estimator:
    """The interface: bound to a plant, updated after every plant step.

    :meth:`state` (11 states) and :meth:`outputs` (13 outputs) are the
    estimate; :meth:`update` takes the inputs commanded for the step just
    flown; :meth:`set_faults` the failed sensors.
    """

    name = ""

    def attach(self, plant: HelicopterModel) -> None: ...
    def state(self) -> tuple[float, ...]: ...
    def outputs(self) -> tuple[float, ...]: ...
    def update(self, command) -> None: ...
    def set_faults(self, faults: SensorFaults) -> None:
        """Fly on these failed sensors from the next step (the truth has none to lose)."""
    def set_params(self, heli: HelicopterParams) -> None:
        """The on-board model's parameters changed (a retune in flight, e.g. the servo lag)."""
    def wind_estimate_mm_s(self) -> tuple[float, float, float] | None:
        """The air velocity the estimator infers (model frame, mm/s), None if it does not."""
        return None


class TruthEstimator(Estimator):
    """The plant's exact state (no sensors): today's behaviour, for design work."""

    name = "truth"

    def attach(self, plant: HelicopterModel) -> None:
        self.plant = plant
        self.state = plant.state  # type: ignore[method-assign]
        self.outputs = plant.outputs  # type: ignore[method-assign]

    def update(self, command) -> None:
        pass


def periodic_kalman_gains(A, Q, phases, iterations: int = 4000) -> list[np.ndarray | None]:
    """Steady-state gains of a Kalman filter whose readings repeat with a period.

    ``phases`` lists, for each step of one period, ``(H, R)`` of the readings
    of that step (None: none). The Riccati recursion is iterated over whole
    periods until it settles; returns the gain of each phase (None where no
    reading comes).
    """
    A, Q = np.asarray(A, float), np.asarray(Q, float)
    n = A.shape[0]
    At, eye = A.T, np.eye(n)
    readings = [None if phase is None else
                (np.atleast_2d(np.asarray(phase[0], float)), np.atleast_2d(np.asarray(phase[1], float)))
                for phase in phases]
    readings = [None if r is None else (r[0], r[0].T, r[1]) for r in readings]
    inv, absolute, every = np.linalg.inv, np.abs, np.all
    P = np.array(Q, copy=True) + eye
    gains: list[np.ndarray | None] = []
    for _ in range(iterations):
        previous = P
        gains = []
        for reading in readings:
            P = A @ P @ At + Q
            if reading is None:
                gains.append(None)
                continue
            H, Ht, R = reading
            K = P @ Ht @ inv(H @ P @ Ht + R)
            P = (eye - K @ H) @ P
            P = 0.5 * (P + P.T)
            gains.append(K)
        if every(absolute(P - previous) <= 1e-12 + 1e-10 * absolute(previous)):  # np.allclose's test
            break
    return gains


def _var(sigma: float) -> float:
    return max(sigma * sigma, _MIN_VARIANCE)


def rotor_decay(heli: HelicopterParams) -> float:
    """The rotor speed's one-step decay in the linearised model (the rotor block's A)."""
    return 1.0 - 2.0 * heli.k2 * heli.E6 * heli.E7 / heli.E1 ** 2


def gps_spread(e: EstimatorParams, s: SensorParams, period_s: float) -> tuple[float, int]:
    """How a GPS sample's horizontal correction is applied: (the share of it applied at the sample
    and at each of the next ``steps``, steps); (1.0, 0) when it is applied at once."""
    every = s.gps_every_steps(period_s) if e.spread_gps else 1
    return 1.0 / every, every - 1


def _axis_model(c: float, T: float, accel_noise_mm_s2: float, disturbance_noise_mm_s3: float):
    """A and Q of one axis's position, velocity, disturbance: p' = p + v' T, v' = v (1 - cT) + d T."""
    qa, qd = accel_noise_mm_s2 ** 2 * T, disturbance_noise_mm_s3 ** 2 * T
    A = [[1.0, T * (1 - c * T), T * T], [0.0, 1 - c * T, T], [0.0, 0.0, 1.0]]
    Q = np.array([[T * T * qa, T * qa, 0.0], [T * qa, qa, 0.0], [0.0, 0.0, qd]])
    return A, Q


@functools.lru_cache(maxsize=256)
def horizontal_gains(c: float, T: float, accel_noise_mm_s2: float, disturbance_noise_mm_s3: float,
                     s: SensorParams) -> tuple:
    """The horizontal axes' gain at a GPS sample (3 x 2: position, velocity, disturbance by the GPS
    position and velocity innovations) for drag ``c``, period ``T`` and this process noise."""
    A, Q = _axis_model(c, T, accel_noise_mm_s2, disturbance_noise_mm_s3)
    gps = ([[1, 0, 0], [0, 1, 0]], np.diag(gps_variances(s)))
    k = periodic_kalman_gains(A, Q, [gps] + [None] * (s.gps_every_steps(T) - 1))[0].tolist()
    return tuple(tuple(row) for row in k)


def gps_variances(s: SensorParams) -> tuple[float, float]:
    """The variances the filter takes the GPS position and velocity readings (per axis) to have."""
    return _var(s.gps_position_noise_mm), _var(s.gps_velocity_noise_mm_s)


def innovation_weight(s: SensorParams, T: float) -> float:
    """The weight of one GPS sample in the smoothed innovations (its period over INNOVATION_TAU_S)."""
    return s.gps_every_steps(T) * T / INNOVATION_TAU_S


@functools.lru_cache(maxsize=256)
def kalman_gains(c: float, a_wr: float, T: float, e: EstimatorParams, s: SensorParams) -> tuple:
    """The filter's steady-state gains for drag ``c`` (1/s), rotor decay ``a_wr``, period ``T``:
    (horizontal, horizontal in calm air, vertical at a GPS step, vertical by steps since the GPS,
    vertical without GPS, attitude, yaw, rotor), as lists and floats. A pure function of frozen
    settings, so the vehicles of one configuration (a fleet, a batch) share one computation."""
    every = s.gps_every_steps(T)
    A, Q = _axis_model(c, T, e.accel_noise_mm_s2, e.disturbance_noise_mm_s3)
    k_horizontal = horizontal_gains(c, T, e.accel_noise_mm_s2, e.disturbance_noise_mm_s3, s)
    k_calm = horizontal_gains(c, T, e.calm_accel_noise_mm_s2, e.calm_disturbance_noise_mm_s3, s)
    height = ([[1, 0, 0]], [[_var(s.height_noise_mm)]])
    both = ([[1, 0, 0], [1, 0, 0], [0, 1, 0]],
            np.diag([_var(s.height_noise_mm), _var(s.gps_position_noise_mm), _var(s.gps_velocity_noise_mm_s)]))
    vertical = periodic_kalman_gains(A, Q, [both] + [height] * (every - 1))
    k_vertical = [k[:, 0].tolist() for k in vertical]  # by steps since the last GPS sample
    k_vertical_alone = periodic_kalman_gains(A, Q, [height])[0][:, 0].tolist()
    k_att = periodic_kalman_gains([[1.0]], [[e.attitude_noise_steps ** 2 * T]],
                                  [([[1.0]], [[_var(s.attitude_noise_steps)]])])[0]
    qy = e.yaw_accel_noise_steps_s2 ** 2 * T
    k_yaw = periodic_kalman_gains([[1.0, T], [0.0, 1.0]], [[T * T * qy, T * qy], [T * qy, qy]],
                                  [(np.eye(2), np.diag([_var(s.attitude_noise_steps),
                                                        _var(s.rate_noise_steps_s)]))])[0]
    k_rot = periodic_kalman_gains([[a_wr]], [[e.rotor_noise_rpm ** 2 * T]],
                                  [([[1.0]], [[_var(s.rotor_noise_rpm)]])])[0]
    def frozen(rows):  # shared by every vehicle that asks: read-only
        return tuple(tuple(row) for row in rows)

    return (k_horizontal, k_calm, frozen(vertical[0].tolist()),
            frozen(k_vertical), tuple(k_vertical_alone), float(k_att[0, 0]), frozen(k_yaw.tolist()), float(k_rot[0, 0]))


class OnBoardModelEstimator(Estimator):
    """An estimator whose estimate is an on-board copy of the model (``model``) corrected by the
    readings of its ``sensors``: what the Kalman filter and its compiled twin share."""

    def set_faults(self, faults: SensorFaults) -> None:
        self.sensors.faults = faults

    def set_params(self, heli: HelicopterParams) -> None:
        self.model.set_params(heli)

    def state(self) -> tuple[float, ...]:
        return self.model.state()

    def outputs(self) -> tuple[float, ...]:
        return self.model.outputs()

    def wind_estimate_mm_s(self) -> tuple[float, float, float] | None:
        """The disturbance acceleration read as the drag of a wind (``wind = d / drag_per_s``)."""
        c = self.heli.drag_per_s
        if c <= 0:
            return None
        dx, dy, dz = self.disturbance
        return dx / c, dy / c, dz / c


class KalmanEstimator(OnBoardModelEstimator):
    """The steady-state Kalman filter on the on-board model (see the module's docstring)."""

    name = "kalman"

    def __init__(self, heli: HelicopterParams, period_s: float, params: EstimatorParams,
                 sensors: SensorSuite) -> None:
        self.heli = heli
        self.period_s = period_s
        self.params = params
        self.sensors = sensors
        self.disturbance = [0.0, 0.0, 0.0]
        self._latency = sensors.params.gps_latency_steps(period_s)
        self._history: deque[tuple[float, ...]] = deque(maxlen=self._latency + 1)
        self._since_gps = 0
        self._share, self._spread_steps = gps_spread(params, sensors.params, period_s)
        self._pending = (0.0,) * 6  # a spread correction's share: x, vx, y, vy, dx, dy
        self._pending_left = 0      # steps it is still applied on
        s = sensors.params
        self._variances = gps_variances(s)
        self._innovation_weight = innovation_weight(s, period_s)
        self._innovation = CALM_ABOVE  # the smoothed mean square of the horizontal GPS innovations
        self._calm = False             # flying on the calm air gains (:attr:`calm`)
        self._gains(heli, period_s, params, s)

    @property
    def calm(self) -> bool:
        """Whether the horizontal filter flies its calm air gains (``EstimatorParams.adaptive``)."""
        return self._calm

    def _gains(self, heli: HelicopterParams, T: float, e: EstimatorParams, s: SensorParams) -> None:
        (self.k_horizontal, self.k_calm, self.k_vertical_gps, self.k_vertical, self.k_vertical_alone,
         self.k_attitude, self.k_yaw, self.k_rotor) = kalman_gains(heli.drag_per_s, rotor_decay(heli), T, e, s)

    def attach(self, plant: HelicopterModel) -> None:
        self.plant = plant
        model = self.model = HelicopterModel(plant.params, plant.period_s, inputs=tuple(plant.u_applied))
        model.set_state(plant.state())
        self.disturbance = [0.0, 0.0, 0.0]
        self._history.clear()
        self._pending_left = 0
        self._innovation, self._calm = CALM_ABOVE, False

    @staticmethod
    def _correct(m, d, correction) -> None:
        """Add a horizontal correction (x, vx, y, vy, dx, dy) to the model and the disturbance."""
        cx, cvx, cy, cvy, cdx, cdy = correction
        m.x += cx
        m.vx += cvx
        m.y += cy
        m.vy += cvy
        if not m.on_ground:
            d[0] += cdx
            d[1] += cdy

    def _apply_pending(self, m, d) -> None:
        """One more share of the last GPS sample's horizontal correction."""
        self._correct(m, d, self._pending)
        self._pending_left -= 1

    def update(self, command) -> None:
        """Predict with ``command`` (the inputs just commanded), then correct with this step's readings."""
        m = self.model
        sensors = self.sensors
        sensors.measure(self.plant)
        T = self.period_s
        d = self.disturbance
        m.step(command)
        if m.on_ground:
            d[0] = d[1] = d[2] = 0.0
        else:
            dx, dy, dz = d
            m.vx += dx * T
            m.vy += dy * T
            m.vz += dz * T
            m.x += dx * T * T
            m.y += dy * T * T
            m.z += dz * T * T
        if self._latency:
            self._history.append((m.x, m.y, m.z, m.vx, m.vy, m.vz))
        if sensors.on_ground:  # weight on the skids: at rest on the ground, where it was
            m.z = m.vx = m.vy = m.vz = 0.0
            d[0] = d[1] = d[2] = 0.0
            self._since_gps = len(self.k_vertical)
            self._pending_left = 0
        elif sensors.gps_new:
            while self._pending_left:  # a sample before the last one's shares were all applied: the rest now
                self._apply_pending(m, d)
            past = self._history[0] if self._latency else (m.x, m.y, m.z, m.vx, m.vy, m.vz)
            gx, gy, gz, gvx, gvy, gvz = sensors.gps
            epx, evx, epy, evy = gx - past[0], gvx - past[3], gy - past[1], gvy - past[4]
            if self.params.adaptive:  # calm air or not, by the innovations' mean square
                vp, vv = self._variances
                square = 0.25 * ((epx * epx + epy * epy) / vp + (evx * evx + evy * evy) / vv)
                self._innovation += self._innovation_weight * (square - self._innovation)
                if self._calm:
                    self._calm = self._innovation <= CALM_ABOVE
                else:
                    self._calm = self._innovation < CALM_BELOW
            (k00, k01), (k10, k11), (k20, k21) = self.k_calm if self._calm else self.k_horizontal
            correction = (k00 * epx + k01 * evx, k10 * epx + k11 * evx, k00 * epy + k01 * evy,
                          k10 * epy + k11 * evy, k20 * epx + k21 * evx, k20 * epy + k21 * evy)
            if self._spread_steps:
                share = self._share
                correction = self._pending = tuple(c * share for c in correction)
                self._pending_left = self._spread_steps
            self._correct(m, d, correction)
            eh, eg, ev = sensors.height_mm - m.z, gz - past[2], gvz - past[5]
            kv = self.k_vertical_gps
            m.z += kv[0][0] * eh + kv[0][1] * eg + kv[0][2] * ev
            m.vz += kv[1][0] * eh + kv[1][1] * eg + kv[1][2] * ev
            if not m.on_ground:
                d[2] += kv[2][0] * eh + kv[2][1] * eg + kv[2][2] * ev
            self._since_gps = 1
        else:
            if self._pending_left:
                self._apply_pending(m, d)
            since = self._since_gps
            if since < len(self.k_vertical):
                kv = self.k_vertical[since]
                self._since_gps = since + 1
            else:
                kv = self.k_vertical_alone
            eh = sensors.height_mm - m.z
            m.z += kv[0] * eh
            m.vz += kv[1] * eh
            if not m.on_ground:
                d[2] += kv[2] * eh
        if sensors.attitude_ok:
            bx, by, bz = sensors.attitude
            ka = self.k_attitude
            m.Bx += ka * (bx - m.Bx)
            m.By += ka * (by - m.By)
            ey = math.remainder(bz - m.Bz, W360)
            er = sensors.rates[2] - m.Wz
            ky = self.k_yaw
            m.Bz = math.remainder(m.Bz + ky[0][0] * ey + ky[0][1] * er, W360)
            m.Wz += ky[1][0] * ey + ky[1][1] * er
        if sensors.rotor_ok:
            m.Wr += self.k_rotor * (sensors.rotor_rpm - m.Wr)
        if m.z < 0.0:
            m.z = 0.0


def make_estimator(params: EstimatorParams, sensors: SensorParams, heli: HelicopterParams, period_s: float,
                   rng: np.random.Generator) -> Estimator:
    """The estimator ``params.kind`` names, with its sensors drawing noise from ``rng``."""
    if params.kind == "truth":
        return TruthEstimator()
    return KalmanEstimator(heli, period_s, params, SensorSuite(sensors, period_s, rng))
