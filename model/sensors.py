"""The helicopter's sensors: GPS, attitude and rate sensor (AHRS), rotor-speed sensor, height.

Each control period :meth:`SensorSuite.measure` reads the plant's true state
and leaves this step's readings in the suite's attributes, in the model's
units and frame (mm, mm/s, steps, steps/s, rpm; x North, y West, z Up):

* **GPS** at ``gps_rate_hz`` (a sample every ``round(1 / (rate T))`` steps,
  the first at step 0) with a latency of ``gps_latency_ms`` (rounded to whole
  periods): position and velocity with white noise, plus a slow drift of
  the position (a random walk of ``gps_drift_mm_s`` mm per sqrt(s), the
  error of an uncorrected receiver). ``gps_new`` is true on the steps a
  sample arrives; ``gps`` holds it (x, y, z, vx, vy, vz).
* **AHRS**: roll, pitch, yaw (``attitude``) with white noise and a constant
  roll/pitch bias, body rates (``rates``: Wx, Wy, Wz) with white noise and a
  constant bias; every step.
* **Rotor speed** (``rotor_rpm``) and **height** above ground (``height_mm``,
  a laser or sonar altimeter), white noise, every step.
* **Skid switch** (``on_ground``): weight on the skids, exact.

Failed sensors (:class:`SensorFaults`, set by the vehicle core): a lost GPS
sends nothing (``gps_new`` stays false), a frozen one repeats its last
sample, a noisy one multiplies its noise by ``gps_noisy_factor``; a failed
AHRS or rotor-speed sensor sets ``attitude_ok`` / ``rotor_ok`` false.

Noise comes from the generator given at construction, drawn in blocks of
rows (one row per step, one per GPS sample, whatever is read): the same seed
gives the same readings at any pace.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["SensorParams", "SensorFaults", "GpsFault", "SensorSuite", "NO_SENSOR_FAULTS"]

_BLOCK_ROWS = 256


class GpsFault(str, enum.Enum):
    """How the GPS has failed."""

    NONE = "none"
    LOST = "lost"
    FROZEN = "frozen"
    NOISY = "noisy"


@dataclass(frozen=True)
class SensorFaults:
    """Failed sensors: the GPS's failure mode, the AHRS, the rotor-speed sensor."""

    gps: GpsFault = GpsFault.NONE
    attitude: bool = False
    rotor_speed: bool = False


NO_SENSOR_FAULTS = SensorFaults()


@dataclass(frozen=True)
class SensorParams:
    """The ``[sensors]`` section (noise values are standard deviations; 0 disables each).

    ``gps_rate_hz`` (> 0, at most the control rate), ``gps_latency_ms``
    (>= 0), ``gps_position_noise_mm``, ``gps_velocity_noise_mm_s``,
    ``gps_drift_mm_s`` (random walk of the position error, mm per sqrt(s)),
    ``gps_noisy_factor`` (noise multiplier of the ``noisy`` GPS fault),
    ``attitude_noise_steps``, ``attitude_bias_steps`` (roll and pitch),
    ``rate_noise_steps_s``, ``rate_bias_steps_s``, ``rotor_noise_rpm``,
    ``height_noise_mm``.

    Defaults: a MARVIN-class research helicopter's navigation set -- an RTK
    GPS at 10 Hz (1 cm, 2 cm/s), a tactical-grade AHRS (0.5 step = 0.04 deg,
    1 step/s = 0.09 deg/s), a 2 rpm rotor tachometer and a 1 cm laser
    altimeter. Chosen by measurement (README, "Wind, sensors and the
    estimator"): with coarser sensors the estimate's noise reaches the cyclic.
    """

    gps_rate_hz: float = 10.0
    gps_latency_ms: float = 0.0
    gps_position_noise_mm: float = 10.0
    gps_velocity_noise_mm_s: float = 20.0
    gps_drift_mm_s: float = 0.0
    gps_noisy_factor: float = 20.0
    attitude_noise_steps: float = 0.5
    attitude_bias_steps: float = 0.0
    rate_noise_steps_s: float = 1.0
    rate_bias_steps_s: float = 0.0
    rotor_noise_rpm: float = 2.0
    height_noise_mm: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
            if f.name not in ("attitude_bias_steps", "rate_bias_steps_s") and value < 0:
                raise ValueError(f"{f.name} must be >= 0, got {value!r}")
        if not 0 < self.gps_rate_hz <= 1000:
            raise ValueError(f"gps_rate_hz must be in (0, 1000], got {self.gps_rate_hz!r}")
        if self.gps_noisy_factor < 1:
            raise ValueError(f"gps_noisy_factor must be >= 1, got {self.gps_noisy_factor!r}")

    def gps_every_steps(self, period_s: float) -> int:
        """Steps between two GPS samples (at least 1)."""
        return max(1, round(1.0 / (self.gps_rate_hz * period_s)))

    def gps_latency_steps(self, period_s: float) -> int:
        """The GPS latency in whole control periods."""
        return round(self.gps_latency_ms / 1000.0 / period_s)


class SensorSuite:
    """The sensors of one helicopter; :meth:`measure` once per step after the plant has moved."""

    def __init__(self, params: SensorParams, period_s: float, rng: np.random.Generator) -> None:
        self.params = params
        self.period_s = period_s
        self.faults = NO_SENSOR_FAULTS
        self._rng = rng
        self._rows: list[list[float]] = []
        self._row = 0
        self.gps_every = params.gps_every_steps(period_s)
        self._latency = params.gps_latency_steps(period_s)
        self._in_flight: deque[tuple[float, ...]] = deque()
        self._drift = [0.0, 0.0, 0.0]
        self._drift_step = params.gps_drift_mm_s * math.sqrt(period_s * self.gps_every)
        self._steps = 0
        self._attitude_noise = (params.attitude_noise_steps, params.rate_noise_steps_s, params.attitude_bias_steps,
                                params.rate_bias_steps_s)
        self._rotor_noise, self._height_noise = params.rotor_noise_rpm, params.height_noise_mm
        self.gps_new = False
        self.gps: tuple[float, ...] = (0.0,) * 6
        self.attitude_ok = True
        self.attitude = (0.0, 0.0, 0.0)
        self.rates = (0.0, 0.0, 0.0)
        self.rotor_ok = True
        self.rotor_rpm = 0.0
        self.height_mm = 0.0
        self.on_ground = True

    def _noise(self) -> list[float]:
        """Twelve unit normal deviates (one row); rows are drawn in blocks."""
        if self._row >= len(self._rows):
            self._rows = self._rng.standard_normal((_BLOCK_ROWS, 12)).tolist()
            self._row = 0
        row = self._rows[self._row]
        self._row += 1
        return row

    def measure(self, plant) -> None:
        """This step's readings of ``plant`` (a :class:`~model.helicopter.HelicopterModel`)."""
        f = self.faults
        if self._row >= len(self._rows):
            self._rows = self._rng.standard_normal((_BLOCK_ROWS, 12)).tolist()
            self._row = 0
        n0, n1, n2, n3, n4, n5, n6, n7 = self._rows[self._row][:8]
        self._row += 1
        sa, sr, ba, br = self._attitude_noise
        self.attitude_ok = not f.attitude
        self.attitude = (plant.Bx + ba + sa * n0, plant.By + ba + sa * n1, plant.Bz + sa * n2)
        self.rates = (plant.Wx + br + sr * n3, plant.Wy + br + sr * n4, plant.Wz + br + sr * n5)
        self.rotor_ok = not f.rotor_speed
        self.rotor_rpm = plant.Wr + self._rotor_noise * n6
        self.height_mm = plant.z + self._height_noise * n7
        self.on_ground = plant.on_ground
        if self._steps % self.gps_every == 0 or self._in_flight:
            self._gps(plant)
        else:
            self.gps_new = False
        self._steps += 1

    def _gps(self, plant) -> None:
        p, f = self.params, self.faults
        if self._steps % self.gps_every == 0:
            g = self._noise()
            scale = p.gps_noisy_factor if f.gps is GpsFault.NOISY else 1.0
            sp, sv = p.gps_position_noise_mm * scale, p.gps_velocity_noise_mm_s * scale
            d = self._drift
            if self._drift_step:
                d[0] += self._drift_step * g[6]
                d[1] += self._drift_step * g[7]
                d[2] += self._drift_step * g[8]
            sample = (plant.x + d[0] + sp * g[0], plant.y + d[1] + sp * g[1], plant.z + d[2] + sp * g[2],
                      plant.vx + sv * g[3], plant.vy + sv * g[4], plant.vz + sv * g[5])
            self._in_flight.append(sample)
        self.gps_new = False
        k = self._steps - self._latency
        if k >= 0 and k % self.gps_every == 0 and self._in_flight:
            sample = self._in_flight.popleft()
            if f.gps is GpsFault.LOST:
                return
            if f.gps is not GpsFault.FROZEN:
                self.gps = sample
            self.gps_new = True
