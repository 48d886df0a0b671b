"""The air the helicopter flies in: mean wind, Dryden turbulence and discrete (1 - cos) gusts.

An addition to the source's model (which has no atmosphere). The wind is the
velocity of the air in the model frame (x North, y West, z Up, mm/s); it acts
on the airframe only through the plant's drag term on the airspeed
(:class:`model.helicopter.HelicopterModel`, ``HelicopterParams.drag_per_s``).

* **Mean wind**: a speed and the direction it blows *from* (degrees clockwise
  from North, as a weather report gives it: wind "from 270" blows towards the
  East). Changeable in flight.
* **Turbulence**: the Dryden model of MIL-HDBK-1797 (and MIL-F-8785C) at low
  altitude (h < 1000 ft). With the wind speed at 20 ft ``W20`` (light 15 kt,
  moderate 30 kt, severe 45 kt, the handbook's intensities)::

      sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
      L_w = h,             L_u = L_v = h / (0.177 + 0.000823 h)^1.2      (h, L in ft)

  or an explicit ``sigma_m_s`` and ``length_m`` for all three axes. ``u`` is
  along the mean wind (North when calm), ``v`` across it, ``w`` up. The
  spectra, with airspeed V (frozen turbulence, Taylor's hypothesis)::

      H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
      H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2   (H_w alike)

  Each is realised in discrete time with the pole discretised exactly
  (``a = exp(-T V / L)``): ``u`` as a first-order Gauss-Markov process of
  variance sigma_u^2, ``v`` and ``w`` as the partial fractions
  ``sqrt(3) p1 + (1 - sqrt(3)) p2`` of two cascaded first-order stages,
  scaled so their stationary variance is sigma^2 (:func:`_lead_lag_gain`).
  The height is clamped to 10..1000 ft (the handbook's low-altitude range)
  and the airspeed to at least :data:`MIN_AIRSPEED_M_S` (a hovering
  helicopter in calm air still meets eddies).
* **Discrete gusts**: MIL-HDBK-1797's (1 - cos) shape in time,
  ``v(t) = A/2 (1 - cos(2 pi (t - t0)/D))`` for ``t0 <= t <= t0 + D``, of
  amplitude A from a direction (and optionally vertical), added to the rest.

Every random draw comes from the generator given at construction, in blocks
of :data:`NOISE_ROWS` rows: the same seed gives the same air at any pace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["WindParams", "Gust", "WindField", "TURBULENCE_W20_KT", "turbulence_scales", "mean_wind_mm_s",
           "MIN_AIRSPEED_M_S", "KNOT_M_S", "FT_M"]

KNOT_M_S = 1852.0 / 3600.0
FT_M = 0.3048
TURBULENCE_W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
"""MIL-HDBK-1797 low-altitude intensities: the wind speed at 20 ft, in knots."""
TURBULENCE_LEVELS = ("none", *TURBULENCE_W20_KT, "custom")
MIN_AIRSPEED_M_S = 1.0
"""The smallest airspeed the Dryden filters are evaluated at (V in their time constants)."""
NOISE_ROWS = 512
"""Rows of three normal deviates drawn at a time (one row per step while turbulence is on)."""
HEIGHT_QUANTUM_M = 0.1
"""The turbulence scales are re-evaluated when the height has changed by this much."""
_SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class WindParams:
    """The ``[wind]`` section: the air at start-up (all of it changeable in flight).

    ``speed_m_s``: mean wind speed (m/s, >= 0); ``from_deg``: the direction
    it blows from, degrees clockwise from North; ``turbulence``: ``none``,
    ``light``, ``moderate``, ``severe`` (MIL-HDBK-1797 low altitude) or
    ``custom`` with ``sigma_m_s`` (m/s) and ``length_m`` (m) for every axis.
    """

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    turbulence: str = "none"
    sigma_m_s: float = 0.0
    length_m: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "turbulence" and not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
        if not 0 <= self.speed_m_s <= 100:
            raise ValueError(f"speed_m_s must be 0..100 m/s, got {self.speed_m_s!r}")
        if self.turbulence not in TURBULENCE_LEVELS:
            raise ValueError(f"turbulence must be one of {TURBULENCE_LEVELS}, got {self.turbulence!r}")
        if self.turbulence == "custom":
            if not (0 < self.sigma_m_s <= 50 and 0 < self.length_m <= 10000):
                raise ValueError("custom turbulence needs sigma_m_s in (0, 50] m/s and length_m in (0, 10000] m, "
                                 f"got {self.sigma_m_s!r} and {self.length_m!r}")
        elif self.sigma_m_s or self.length_m:
            raise ValueError(f"sigma_m_s and length_m are only for turbulence = 'custom' "
                             f"(turbulence is {self.turbulence!r})")


@dataclass(frozen=True)
class Gust:
    """A discrete (1 - cos) gust: starts at ``start_s`` (simulated s), lasts ``duration_s``.

    ``amplitude_m_s`` is the peak horizontal speed, blowing from ``from_deg``
    (clockwise from North); ``up_m_s`` the peak vertical speed (up positive).
    """

    start_s: float
    amplitude_m_s: float
    duration_s: float
    from_deg: float = 0.0
    up_m_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"gust {f.name} must be finite, got {getattr(self, f.name)!r}")
        if not self.duration_s > 0:
            raise ValueError(f"gust duration_s must be > 0, got {self.duration_s!r}")
        if abs(self.amplitude_m_s) > 50 or abs(self.up_m_s) > 50:
            raise ValueError("gust amplitudes must be within 50 m/s")


def _from_to_model(speed_mm_s: float, from_deg: float) -> tuple[float, float]:
    """Model-frame (x North, y West) velocity of air blowing from ``from_deg`` (clockwise from North)."""
    a = math.radians(from_deg)
    # it blows towards from_deg + 180: North component -cos, East component -sin, West = -East
    return -speed_mm_s * math.cos(a), speed_mm_s * math.sin(a)


def mean_wind_mm_s(params: WindParams) -> tuple[float, float, float]:
    """The mean wind of ``params`` as a model-frame air velocity (x North, y West, z Up; mm/s)."""
    return (*_from_to_model(params.speed_m_s * 1000.0, params.from_deg), 0.0)


def turbulence_scales(params: WindParams, height_m: float) -> tuple[float, float, float, float]:
    """(sigma_uv, sigma_w) in m/s and (L_uv, L_w) in m at ``height_m`` for ``params``' turbulence."""
    if params.turbulence == "none":
        return 0.0, 0.0, 1.0, 1.0
    if params.turbulence == "custom":
        return params.sigma_m_s, params.sigma_m_s, params.length_m, params.length_m
    h = min(max(height_m / FT_M, 10.0), 1000.0)
    f = 0.177 + 0.000823 * h
    sigma_w = 0.1 * TURBULENCE_W20_KT[params.turbulence] * KNOT_M_S
    return sigma_w / f ** 0.4, sigma_w, h / f ** 1.2 * FT_M, h * FT_M


def _lead_lag_gain(a: float) -> float:
    """Input gain that gives ``sqrt(3) p1 + (1 - sqrt(3)) p2`` unit stationary variance.

    ``p1[k+1] = a p1[k] + n[k]`` (n unit white), ``p2[k+1] = a p2[k] + (1 - a) p1[k]``:
    with ``b = 1 - a`` the stationary moments are ``E p1^2 = 1/(1-a^2)``,
    ``E p1 p2 = a b E p1^2 / (1 - a^2)``, ``E p2^2 = (b^2 E p1^2 + 2 a b E p1p2) / (1 - a^2)``.
    """
    b = 1.0 - a
    d = 1.0 - a * a
    s11 = 1.0 / d
    s12 = a * b * s11 / d
    s22 = (b * b * s11 + 2.0 * a * b * s12) / d
    c1, c2 = _SQRT3, 1.0 - _SQRT3
    return 1.0 / math.sqrt(c1 * c1 * s11 + 2.0 * c1 * c2 * s12 + c2 * c2 * s22)


class WindField:
    """The air around one vehicle: mean wind + Dryden turbulence + gusts, sampled once per step.

    :meth:`sample` returns the air velocity (model frame, mm/s) at the
    vehicle for the step about to be flown; ``quiet`` is true while there is
    nothing to sample (calm, no turbulence, no gust), so callers can skip it.
    """

    def __init__(self, params: WindParams, period_s: float, rng: np.random.Generator) -> None:
        self.period_s = period_s
        self._rng = rng
        self._rows: list[list[float]] = []
        self._next = 0
        self._scales_at = math.nan  # the height (in HEIGHT_QUANTUM_M) the scales were evaluated at
        self._scales = (0.0, 0.0, 1.0, 1.0)
        self._u = self._v1 = self._v2 = self._w1 = self._w2 = 0.0
        self.gusts: list[Gust] = []
        self.turbulence_mm_s = (0.0, 0.0, 0.0)
        """The last turbulence sample (model frame, mm/s), for the recording."""
        self.set(params)

    def set(self, params: WindParams) -> None:
        """Use ``params`` from now on (mean wind and turbulence; the filters keep their state)."""
        self.params = params
        self._scales_at = math.nan
        self.mean_mm_s = mx, my, _ = mean_wind_mm_s(params)
        self._turbulent = params.turbulence != "none"
        speed = math.hypot(mx, my)
        self._along = (mx / speed, my / speed) if speed > 0 else (1.0, 0.0)  # u's direction (North when calm)
        if not self._turbulent:
            self._u = self._v1 = self._v2 = self._w1 = self._w2 = 0.0
            self.turbulence_mm_s = (0.0, 0.0, 0.0)

    def add_gust(self, gust: Gust) -> None:
        """A (1 - cos) gust to blow at its start time (gusts that overlap add up)."""
        self.gusts.append(gust)

    def clear(self) -> None:
        """Calm air: no mean wind, no turbulence, no gusts."""
        self.gusts.clear()
        self.set(WindParams())

    @property
    def quiet(self) -> bool:
        return not (self.params.speed_m_s or self.params.turbulence != "none" or self.gusts)

    def _noise(self) -> list[float]:
        """Three unit normal deviates; rows are drawn in blocks."""
        if self._next >= len(self._rows):
            self._rows = self._rng.standard_normal((NOISE_ROWS, 3)).tolist()
            self._next = 0
        row = self._rows[self._next]
        self._next += 1
        return row

    def sample(self, time_s: float, z_mm: float, vx_mm_s: float, vy_mm_s: float) -> tuple[float, float, float]:
        """The air velocity (x, y, z; mm/s) at a vehicle at height ``z_mm`` moving at (vx, vy).

        Advances the turbulence filters by one period: call it once per step.
        """
        mx, my, _ = self.mean_mm_s
        wx, wy, wz = mx, my, 0.0
        if self._turbulent:
            airspeed = max(math.hypot(vx_mm_s - mx, vy_mm_s - my) / 1000.0, MIN_AIRSPEED_M_S)
            h = round(z_mm / (1000.0 * HEIGHT_QUANTUM_M)) if z_mm > 0 else 0
            if h != self._scales_at:
                self._scales = turbulence_scales(self.params, h * HEIGHT_QUANTUM_M)
                self._scales_at = h
            s_uv, s_w, l_uv, l_w = self._scales
            n0, n1, n2 = self._noise()
            T = self.period_s
            exp = math.exp
            a = exp(-T * airspeed / l_uv)
            u = self._u = a * self._u + math.sqrt(1.0 - a * a) * s_uv * n0
            v1 = self._v1
            v1_next = self._v1 = a * v1 + n1
            v2 = self._v2 = a * self._v2 + (1.0 - a) * v1
            v = s_uv * _lead_lag_gain(a) * (_SQRT3 * v1_next + (1.0 - _SQRT3) * v2)
            aw = exp(-T * airspeed / l_w)
            w1 = self._w1
            w1_next = self._w1 = aw * w1 + n2
            w2 = self._w2 = aw * self._w2 + (1.0 - aw) * w1
            w = s_w * _lead_lag_gain(aw) * (_SQRT3 * w1_next + (1.0 - _SQRT3) * w2)
            # u along the mean wind (North when calm), v to its left, in the model frame
            cu, su = self._along
            tx, ty, tz = (u * cu - v * su) * 1000.0, (u * su + v * cu) * 1000.0, w * 1000.0
            self.turbulence_mm_s = (tx, ty, tz)
            wx, wy, wz = wx + tx, wy + ty, wz + tz
        if self.gusts:
            for g in list(self.gusts):
                age = time_s - g.start_s
                if age > g.duration_s:
                    self.gusts.remove(g)
                elif age >= 0:
                    shape = 0.5 * (1.0 - math.cos(2.0 * math.pi * age / g.duration_s))
                    gx, gy = _from_to_model(g.amplitude_m_s * 1000.0 * shape, g.from_deg)
                    wx, wy, wz = wx + gx, wy + gy, wz + g.up_m_s * 1000.0 * shape
        return wx, wy, wz
