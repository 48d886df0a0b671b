"""Slots of the compiled control law (``law.c``): its state ``LAW_*`` and its constants ``LAWC_*``.

State (per vehicle): the controller's model of the servos, the four error
integrals (x, y, z, yaw), whether the last command saturated, and the last
command (5 integer inputs). Constants: the design size ``N`` (11 seed, 16 lqr,
20 lqi), the servo lag, the period, the error and integral limits (with the
squares the Python compares against), the input bounds, u^h, and K(0) column by
column (``K{5 * j + i}`` is the gain of input i on state j) with the gains
``compile_law`` leaves out (``NEGLIGIBLE_GAIN``) exact zeros: the C adds each
input's terms in column order, as the generated Python does, the four first
inputs side by side, a left-out gain's term masked to +0.0 (which leaves a sum
as it is, or turns a -0.0 sum into +0.0: the same rounded input, whatever the
state). Vehicles flying one design share it.
"""

from model.kernel.build import register_layout

MAX_STATES = 20
STATE = register_layout("LAW", (
    "SERVO0", "SERVO1", "SERVO2", "SERVO3", "SERVO4", "INT_X", "INT_Y", "INT_Z", "INT_YAW", "SATURATED",
    "CMD0", "CMD1", "CMD2", "CMD3", "CMD4",
))
CONST = register_layout("LAWC", (
    "N", "ALPHA", "T", "MAX_POS", "MAX_POS2", "MAX_VEL", "MAX_VEL2", "MAX_INT", "MAX_INT2", "MAX_INT_YAW",
    *(f"LO{i}" for i in range(5)), *(f"HI{i}" for i in range(5)), *(f"UH{i}" for i in range(5)),
    *(f"K{k}" for k in range(5 * MAX_STATES)),
))
