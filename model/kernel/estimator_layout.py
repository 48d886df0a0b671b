"""Slots of the compiled Kalman estimator (``estimator.c``): state ``EST_*``, constants ``ESTC_*``.

State (per vehicle): the on-board model (a whole plant state, ``EST_MODEL0`` is its
``PLANT_X``), the disturbance acceleration (x, y, z; mm/s^2), the steps since the last GPS
sample, a spread GPS correction's per-step share (x, vx, y, vy, dx, dy) and the steps it is
still applied on, the smoothed mean square of the horizontal GPS innovations and whether the
calm air gains are flown (``INNOV``, ``CALM``), and the history of predicted positions and velocities a late GPS sample is compared
with (a ring of ``HISTORY`` entries of 6; the GPS latency in steps must be below it).
Constants: the steady-state gains (model.estimator.KalmanEstimator._gains; ``KC*`` the
horizontal ones in calm air), whether the filter adapts, the GPS readings' variances, a
sample's weight in the smoothed innovations and the two thresholds, the latency,
how a GPS correction is spread (``SHARE`` and ``SPREAD`` steps: model.estimator.gps_spread),
and ``NKV`` (the number of per-phase vertical gains, one per step of a GPS cycle) whose
``3 * NKV`` values follow the ``ESTC_COUNT`` named slots. Vehicles with the same sensors,
estimator parameters, drag and period may share them. The on-board model's own constants
are a plant constants array (``plant_layout.CONST``), passed apart.
"""

from model.kernel.build import register_layout
from model.kernel.plant_layout import STATE as PLANT_STATE

HISTORY = 4
STATE = register_layout("EST", (
    *(f"MODEL{k}" for k in range(len(PLANT_STATE))), "D0", "D1", "D2", "SINCE",
    *(f"PEND{k}" for k in range(6)), "PEND_LEFT", "INNOV", "CALM", "H_HEAD", "H_LEN",
    *(f"H{k}" for k in range(6 * HISTORY)),
))
CONST = register_layout("ESTC", (
    "T", "KH00", "KH01", "KH10", "KH11", "KH20", "KH21", "KC00", "KC01", "KC10", "KC11", "KC20", "KC21",
    "ADAPTIVE", "VAR_P", "VAR_V", "INNOV_W", "CALM_BELOW", "CALM_ABOVE",
    "KVG00", "KVG01", "KVG02", "KVG10", "KVG11", "KVG12", "KVG20", "KVG21", "KVG22",
    "KVA0", "KVA1", "KVA2", "KATT", "KY00", "KY01", "KY10", "KY11", "KROT", "LATENCY", "NKV", "SHARE", "SPREAD",
))
