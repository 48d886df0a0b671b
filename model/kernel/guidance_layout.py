"""The flat float64 layouts of the compiled guidance (:mod:`model.kernel.guidance`, ``guidance.c``).

One guidance is one state array (``GD``) followed by its two ring buffers, and
reads one settings array (``GS``)::

    [ GD_COUNT scalars | piece_capacity x GDP_COUNT (pieces) | (piece_capacity + 1) x GDV_COUNT (plan) ]

``hero_guidance_size(piece_capacity)`` is that length. Integers, flags and
modes are stored as doubles; a heading or an acceptance radius that is None
in :class:`model.guidance.TwoPhaseGuidance` is NaN here.

* ``GD``: the scalar state: the mode (a ``GDM`` code), phase, arrival, the
  commanded speed, target, the reference point, the altitude and yaw axes
  (each ``GDA``-shaped: p, v, a, goal), the path progress, the attitude fed
  forward, whether the reference flown is settled, the last step's change of
  the smoothed centripetal acceleration (``DQX``, ``DQY``), the ``REFERENCE_STAGES``
  stages of its smoothing (each ``GDF``-shaped, ``SMOOTH0`` on), the outputs
  of the last :func:`reference` (``REF0..REF10``, the
  11-value x^h, and ``FF0..FF4``, the feedforward inputs), and the rings'
  capacity, head and length.
* ``GDF``: one stage of the reference's smoothing: the path's x, y, vx, vy,
  ax, ay and its centripetal acceleration qx, qy (TwoPhaseGuidance's
  ``_smooth[k]``) and the yaw and its rate (``_yaw_smooth[k]``).
* ``GDP``: one piece of the horizontal path (a line or an arc: ``_Piece``).
* ``GDV``: one upcoming vertex of the plan: its id and (x, y, z, heading).
* ``GS``: the settings: GuidanceParams, EnvelopeParams, the period, the
  helicopter's derived constants (``U_IDLE0..4``: its inputs on the ground, which the
  airframe commands while the guidance is idle), and the guidance module's constants (read
  from :mod:`model.guidance`, so each is defined once); ``SMOOTH_WEIGHT`` and
  ``CORNER_LIFT`` are derived as TwoPhaseGuidance derives them, and ``YAW_JERK`` is a quotient
  Python computes every step, computed once here from the same operands (the
  same value).
* ``GDM``: the mode codes (``GDM_IDLE`` = 0 ...), in the order of
  :data:`MODES`.
"""

from __future__ import annotations

from model.guidance import REFERENCE_STAGES
from model.kernel.build import register_layout

__all__ = ["GD", "GDP", "GDV", "GS", "GDA", "GDF", "GDM", "MODES"]

MODES = ("IDLE", "HOLD", "VERTICAL", "GOTO")
"""The modes as the C names them; code k is ``MODES[k]`` (``model.guidance``'s name in lower case)."""

GDM = register_layout("GDM", MODES)

GDA = register_layout("GDA", ("P", "V", "A", "GOAL"))

GDF = register_layout("GDF", ("X", "Y", "VX", "VY", "AX", "AY", "QX", "QY", "YAW", "YAW_V"))

GD = register_layout("GD", (
    "MODE", "PHASE", "ARRIVED", "SPEED",
    "TARGET_X", "TARGET_Y", "TARGET_Z", "TARGET_HEADING", "ACCEPTANCE",
    "RX", "RY", "RVX", "RVY",
    "Z_P", "Z_V", "Z_A", "Z_GOAL",
    "YAW_P", "YAW_V", "YAW_A", "YAW_GOAL",
    "NEXT_VID", "S", "V", "A", "WAITING", "TARGET_VID", "LEG_VID",
    "BX", "BY", "SETTLED", "DQX", "DQY",
    *(f"SMOOTH{k}" for k in range(REFERENCE_STAGES * len(GDF))),  # up to FF0: guidance.c counts the stages
    *(f"FF{k}" for k in range(5)),
    *(f"REF{k}" for k in range(11)),
    "PIECE_CAP", "PIECE_HEAD", "PIECE_LEN", "PLAN_CAP", "PLAN_HEAD", "PLAN_LEN",
))

GDP = register_layout("GDP", (
    "LENGTH", "X0", "Y0", "UX", "UY", "CX", "CY", "RADIUS", "ANG0", "TURN", "VLIM",
    "STOP_BEFORE", "VE", "VID", "Z_GOAL", "HEADING",
))

GDV = register_layout("GDV", ("VID", "X", "Y", "Z", "HEADING"))

GS = register_layout("GS", (
    # GuidanceParams
    "TOLERANCE_XY", "TOLERANCE_Z", "HEADING_TOLERANCE", "CORNER_DEVIATION", "MAX_LEAD",
    # EnvelopeParams
    "CRUISE_SPEED", "ACCEL", "LATERAL_ACCEL", "JERK", "CLIMB_RATE", "DESCENT_RATE",
    "VERTICAL_ACCEL", "YAW_RATE", "YAW_ACCEL",
    # the period and the helicopter's constants
    "PERIOD", "HOVER_RPM", *(f"U_HOVER{k}" for k in range(5)), *(f"U_IDLE{k}" for k in range(5)), "ATT_PER_ACCEL", "DRAG_PER_S",
    "CYCLIC_PER_RATE_X", "CYCLIC_PER_RATE_Y", "SMOOTH_WEIGHT", "CORNER_LIFT", "YAW_JERK",
    # model.guidance's and model.units' constants
    "STOP_TAU", "BRAKE_FRACTION", "SNAP", "ARC_LEG_FRACTION", "Z_LEAD", "YAW_LEAD",
    "W360",
))
