"""Linearisation of the helicopter step about hover (the source's lin0/lin, Ecs II.3).

The Jacobians are exact (derived from the step's order of operations, not by
finite differences), so the symmetry of K(yaw) holds to rounding error.
Linearised system, deviations from hover:

    dx[k+1] = A(psi) dx[k] + B(psi) du[k],    dy[k] = C dx[k] + D du[k]

with the states, inputs and outputs of ``model.params`` (STATE_NAMES,
INPUT_NAMES, OUTPUT_NAMES). Only the yaw psi (steps) enters A and B, through
the frame rotation of the horizontal accelerations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import DESIGN_LAWS, INPUT_NAMES, STATE_NAMES, HelicopterParams
from model.units import RAD_PER_STEP, W360

__all__ = ["LinearModel", "linearize", "controllability_ranks", "DesignLayout", "design_layout",
           "layout_of_size", "design_ab", "LAG_NAMES", "INTEGRAL_NAMES"]

X, Y, Z, VX, VY, VZ, BX, BY, BZ, WZ, WR = range(11)
SPC, SPX, SPY, SPH, STH = range(5)


@dataclass(frozen=True)
class LinearModel:
    """A, B (11x11, 11x5), C, D (13x11, 13x5) about hover at yaw ``yaw_steps``.

    ``x_hover`` (11) and ``u_hover`` (5) are the operating point; position and
    yaw are free, so x_hover has zeros there and the yaw given.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x_hover: np.ndarray
    u_hover: np.ndarray
    yaw_steps: float
    period_s: float


def linearize(params: HelicopterParams, period_s: float, yaw_steps: float = 0.0) -> LinearModel:
    """The exact Jacobians of one step at hover with heading ``yaw_steps``.

    Each row is built in the step's order, reusing the rows of the values it
    was computed from, as the step itself does.
    """
    p, T = params, period_s
    uh = np.array(p.hover_inputs)
    Wr_h, spc_h = p.E6, p.E7
    n, m = 11, 5
    # Rows: d(new value)/d(old state) and d(new value)/d(input).
    def row():
        return np.zeros(n), np.zeros(m)

    # 1. Wr' = Wr + k1 sth - k2 (Wr/E1)^2 spc
    aWr, bWr = row()
    aWr[WR] = 1.0 - 2.0 * p.k2 * Wr_h * spc_h / p.E1**2
    bWr[SPC] = -p.k2 * (Wr_h / p.E1) ** 2
    bWr[STH] = p.k1
    Wr_new = Wr_h + p.k1 * uh[STH] - p.k2 * (Wr_h / p.E1) ** 2 * spc_h
    # 2. vz' = vz + spc c Wr' - gT - drag vz T
    c_lift = p.E3 * p.gravity * T / (p.spc_max * p.E2)
    aVz, bVz = row()
    aVz[VZ] = 1.0 - p.drag_per_s * T  # the drag on the airspeed (calm air)
    aVz += spc_h * c_lift * aWr
    bVz += spc_h * c_lift * bWr
    bVz[SPC] += c_lift * Wr_new
    # 3. z' = z + vz' T
    aZ, bZ = T * aVz, T * bVz
    aZ[Z] += 1.0
    # 4. Wx = spx E4x/E5x, Wy = spy E4y/E5y
    bWx, bWy = np.zeros(m), np.zeros(m)
    bWx[SPX] = p.E4x / p.E5x
    bWy[SPY] = p.E4y / p.E5y
    # 5. Wz' = Wz + (Wr'/E6 (spc-E7)/(k3 max spc) + (sph-E8)/max sph) E9 W360 T
    c_w = p.E9 * W360 * T
    aWz, bWz = row()
    aWz[WZ] = 1.0
    aWz += c_w * (spc_h - p.E7) / (p.E6 * p.k3 * p.spc_max) * aWr
    bWz += c_w * (spc_h - p.E7) / (p.E6 * p.k3 * p.spc_max) * bWr
    bWz[SPC] += c_w * Wr_new / (p.E6 * p.k3 * p.spc_max)
    bWz[SPH] += c_w / p.sph_max
    # 7-9. roll/pitch: at hover the rotation by Wz T acts on zero angles, so
    # Bx' = Bx + Wx T and By' = By + Wy T to first order.
    aBx, bBx = row()
    aBx[BX] = 1.0
    bBx += T * bWx
    aBy, bBy = row()
    aBy[BY] = 1.0
    bBy += T * bWy
    # 8. Bz' = Bz + Wz' T
    aBz, bBz = T * aWz, T * bWz
    aBz[BZ] += 1.0
    # 10. accelerations in the helicopter frame
    g = p.gravity
    aAxh, bAxh = RAD_PER_STEP * g * aBy, RAD_PER_STEP * g * bBy
    aAyh = -RAD_PER_STEP * g * aBx
    bAyh = -RAD_PER_STEP * g * bBx
    bAyh[SPH] -= g / (p.E10 * p.k4 * p.sph_max)
    # 11. rotate by the yaw (the accelerations are zero at hover, so the
    # derivative through Bz' vanishes)
    psi = yaw_steps * RAD_PER_STEP
    c, s = math.cos(psi), math.sin(psi)
    aAx, bAx = c * aAxh - s * aAyh, c * bAxh - s * bAyh
    aAy, bAy = s * aAxh + c * aAyh, s * bAxh + c * bAyh
    # 12-13. horizontal velocity and position
    aVx, bVx = T * aAx, T * bAx
    aVx[VX] += 1.0 - p.drag_per_s * T
    aVy, bVy = T * aAy, T * bAy
    aVy[VY] += 1.0 - p.drag_per_s * T
    aX, bX = T * aVx, T * bVx
    aX[X] += 1.0
    aY, bY = T * aVy, T * bVy
    aY[Y] += 1.0

    A = np.vstack([aX, aY, aZ, aVx, aVy, aVz, aBx, aBy, aBz, aWz, aWr])
    B = np.vstack([bX, bY, bZ, bVx, bVy, bVz, bBx, bBy, bBz, bWz, bWr])
    # Outputs: the states, plus Wx and Wy (inserted before Wz), which the
    # cyclic sets directly.
    C = np.zeros((13, n))
    D = np.zeros((13, m))
    for out, st in enumerate((X, Y, Z, VX, VY, VZ, BX, BY, BZ)):
        C[out, st] = 1.0
    D[9], D[10] = bWx, bWy
    C[11, WZ] = 1.0
    C[12, WR] = 1.0
    x_hover = np.zeros(n)
    x_hover[BZ] = yaw_steps
    x_hover[WR] = Wr_h
    return LinearModel(A, B, C, D, x_hover, uh, float(yaw_steps), float(T))


def controllability_ranks(lin: LinearModel) -> dict[str, int]:
    """Ranks of the source's controllability/observability study.

    ``M`` = [B AB ... A^10 B] (state controllability), ``Ms`` = [CB CAB ...
    CA^10 B D] (output controllability) and ``N`` = [C; CA; ...; CA^10]
    (observability).
    """
    A, B, C, D = lin.A, lin.B, lin.C, lin.D
    n = A.shape[0]
    blocks, power = [], np.eye(n)
    for _ in range(n):
        blocks.append(power @ B)
        power = A @ power
    M = np.hstack(blocks)
    Ms = np.hstack([C @ blk for blk in blocks] + [D])
    obs, power = [], np.eye(n)
    for _ in range(n):
        obs.append(C @ power)
        power = A @ power
    N = np.vstack(obs)
    return {
        "M": int(np.linalg.matrix_rank(M)),
        "Ms": int(np.linalg.matrix_rank(Ms)),
        "N": int(np.linalg.matrix_rank(N)),
    }


LAG_NAMES = tuple(f"{n}_applied" for n in INPUT_NAMES)
"""The servo lag's states: the inputs the servos apply (u_applied of the plant)."""
INTEGRAL_NAMES = ("int_x", "int_y", "int_z", "int_Bz")
"""The integral states of the ``lqi`` law: running sums of the x, y, z, yaw errors times T (mm s, steps s)."""


@dataclass(frozen=True)
class DesignLayout:
    """The state vector a control law is designed on, and which pairs rotate with the yaw.

    ``seed``: the 11 plant states. ``lqr``: plus the five applied servo
    inputs (the lag). ``lqi``: plus the four integrals. ``rotating`` are the
    (x, y)-like index pairs that kappa's rotation T(psi) turns.
    """

    law: str
    names: tuple[str, ...]
    rotating: tuple[tuple[int, int], ...]

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def yaw_columns(self) -> tuple[int, ...]:
        """Columns of K that depend on the yaw (those the rotation turns)."""
        return tuple(sorted(i for pair in self.rotating for i in pair))


_LAYOUTS = {
    "seed": DesignLayout("seed", STATE_NAMES, ((0, 1), (3, 4))),
    "lqr": DesignLayout("lqr", STATE_NAMES + LAG_NAMES, ((0, 1), (3, 4))),
    "lqi": DesignLayout("lqi", STATE_NAMES + LAG_NAMES + INTEGRAL_NAMES, ((0, 1), (3, 4), (16, 17))),
}


def design_layout(law: str) -> DesignLayout:
    """The layout of ``law`` (one of DESIGN_LAWS)."""
    try:
        return _LAYOUTS[law]
    except KeyError:
        raise ValueError(f"unknown control law {law!r}; choose one of {DESIGN_LAWS}") from None


def layout_of_size(n: int) -> DesignLayout:
    """The layout whose state has ``n`` entries (11, 16 or 20): a weight matrix names its law."""
    for layout in _LAYOUTS.values():
        if layout.size == n:
            return layout
    raise ValueError(f"no control law has {n} design states (11 seed, 16 lqr, 20 lqi)")


def design_ab(params: HelicopterParams, period_s: float, yaw_steps: float, law: str):
    """(A, B) of the model a law is designed on, about hover at ``yaw_steps``.

    The plant applies its inputs through the servo lag before it integrates
    (``HelicopterModel.step``): ua' = (1 - a) ua + a u, then x' = A x + B ua',
    so with z = (x, ua): z' = [[A, (1 - a) B], [0, (1 - a) I]] z + [[a B], [a I]] u.
    The integrals follow i' = i + T (x, y, z, Bz). ``seed`` is (A, B) itself.
    """
    lin = linearize(params, period_s, yaw_steps)
    layout = design_layout(law)
    if law == "seed":
        return lin.A, lin.B
    a = params.servo_alpha
    n, m = 11, 5
    size = layout.size
    A = np.zeros((size, size))
    B = np.zeros((size, m))
    A[:n, :n] = lin.A
    A[:n, n:n + m] = (1.0 - a) * lin.B
    A[n:n + m, n:n + m] = (1.0 - a) * np.eye(m)
    B[:n] = a * lin.B
    B[n:n + m] = a * np.eye(m)
    if law == "lqi":
        for k, j in enumerate((X, Y, Z, BZ)):
            A[n + m + k, n + m + k] = 1.0
            A[n + m + k, j] = period_s
    return A, B
