"""Slots of the compiled control law (``law.c``): its state ``LAW_*`` and its constants ``LAWC_*``.

State (per vehicle): the controller's model of the servos, the four error
integrals (x, y, z, yaw), whether the last command saturated, and the last
command (5 integer inputs; the cyclic's hold compares with it). Constants: the
design size ``N`` (11 seed, 16 lqr, 20 lqi), the servo lag, the period, the
error and integral limits (with the squares the Python compares against), the
input bounds, u^h, the cyclic's hold (``HOLD``, units; 0: none), and the gains of
K(0) that ``compile_law`` keeps (above ``NEGLIGIBLE_GAIN``), in two parts: the
input ``SOLO`` whose kept columns the other four share least, its gains
``SK{t}`` on columns ``SCOL{t}``; and the four others (inputs ``GROUP0..3``,
ascending; ``GLO{q}`` / ``GHI{q}`` their bounds in that order) over the columns ``GCOL{t}`` any of them keeps, their four gains of
column t in ``GK{4 * t + q}``, a left-out gain an exact zero, and beside each
gain its mask ``GM{4 * t + q}``: a double slot holding the bit pattern of a
64-bit mask, all ones (:data:`KEPT`, a NaN) for a kept gain, all zeros (+0.0)
for a left-out one. Each part's terms fill the last slots of its arrays, from
``SFIRST`` / ``GFIRST`` (``MAX_STATES`` minus the number of terms) on, so that
the C runs them as one straight line entered at the first. Columns ascend (as
doubles). The C adds each input's terms in column order, as the generated
Python does, the four side by side, the term of a left-out gain masked to +0.0
(which leaves a sum as it is, or turns a -0.0 sum into +0.0: the same rounded
input, whatever the state). Vehicles flying one design share it.
"""

import struct

from model.kernel.build import register_layout

MAX_STATES = 20
KEPT = struct.unpack("<d", b"\xff" * 8)[0]
"""A kept gain's mask ``GM``: the double whose bits are all ones (a NaN; copied as it is, never computed with)."""
STATE = register_layout("LAW", (
    "SERVO0", "SERVO1", "SERVO2", "SERVO3", "SERVO4", "INT_X", "INT_Y", "INT_Z", "INT_YAW", "SATURATED",
    "CMD0", "CMD1", "CMD2", "CMD3", "CMD4",
))
CONST = register_layout("LAWC", (
    "N", "ALPHA", "T", "MAX_POS", "MAX_POS2", "MAX_VEL", "MAX_VEL2", "MAX_INT", "MAX_INT2", "MAX_INT_YAW", "HOLD",
    *(f"LO{i}" for i in range(5)), *(f"HI{i}" for i in range(5)), *(f"UH{i}" for i in range(5)),
    "SOLO", "SFIRST", *(f"SK{t}" for t in range(MAX_STATES)), *(f"SCOL{t}" for t in range(MAX_STATES)),
    "GROUP0", "GROUP1", "GROUP2", "GROUP3", "GLO0", "GLO1", "GLO2", "GLO3", "GHI0", "GHI1", "GHI2", "GHI3",
    "GFIRST", *(f"GK{k}" for k in range(4 * MAX_STATES)),
    *(f"GM{k}" for k in range(4 * MAX_STATES)), *(f"GCOL{t}" for t in range(MAX_STATES)),
))
