"""Slots of the compiled control law (``law.c``): its state ``LAW_*`` and its constants ``LAWC_*``.

State (per vehicle): the controller's model of the servos, the four error
integrals (x, y, z, yaw), whether the last command saturated, and the last
command (5 integer inputs). Constants: the design size ``N`` (11 seed, 16 lqr,
20 lqi), the servo lag, the period, the error and integral limits (with the
squares the Python compares against), the input bounds, u^h, and K(0) as the
gains ``compile_law`` keeps (above ``NEGLIGIBLE_GAIN``), term by term for the five
inputs together: term j of input i is the gain ``K{5 * j + i}`` and its column
``COL{5 * j + i}`` (as a double), row i's gains in column order, and ``TERMS``
the longest row. A shorter row is padded with gain 0 on column ``MAX_STATES``,
the law's constant-zero slot: a padded term adds 0 * 0 = +0.0, which leaves the
sum as it is (or turns a -0.0 sum into +0.0, the same rounded input), so the C
sums the five inputs' terms side by side in the generated Python's order, with
no branch per gain. Vehicles flying one design share it.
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
    "TERMS", *(f"K{k}" for k in range(5 * MAX_STATES)),
    *(f"COL{k}" for k in range(5 * MAX_STATES)),
))
