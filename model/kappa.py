"""kappa(yaw): the LQR gain K (5 x n) as a function of the yaw, three ways.

K acts on the state the control law is designed on (:func:`model.linear.design_layout`):
the 11 plant states (``seed``), plus the five applied servo inputs of the lag
(``lqr``), plus four integrals (``lqi``); the size of Q names the law.

* :class:`ExactKappa` -- the closed form K(psi) = K(0) T(psi), where T(psi)
  rotates the (x, y) and (vx, vy) error pairs (and the integrals of x and y)
  from the model frame into the helicopter's heading. Exact whenever Q is invariant under that rotation
  (equal x/y and vx/vy weights, no cross terms); it refuses any other Q.
* :class:`TableKappa` -- the source's ``gnrKij``/``kappa``: a Riccati solve for
  every tabulated yaw in 0..W360/2, constants averaged, each yaw-dependent
  gain extended to negative yaws by the parity *detected* in the solutions
  (even or odd, element by element). A Q for which some gain is neither is
  reported (:class:`SymmetryError`) instead of producing a wrong table.
* :class:`LinKappa` -- the source's ``lin``: linearise and solve at every call.

All take the yaw in steps; tables are indexed by the integer yaw x9 in
(-W360/2, W360/2], as the DSP does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.linear import design_ab, design_layout, layout_of_size
from model.lqr import lqr_gain, lqr_gains
from model.params import INPUT_NAMES, ControlParams, HelicopterParams
from model.units import RAD_PER_STEP, W360, normalize_steps

__all__ = [
    "Kappa", "ExactKappa", "TableKappa", "LinKappa", "SymmetryError",
    "GainTable", "build_gain_table", "weights", "make_kappa", "YAW_COLUMNS", "rotation",
    "TABLE_METHODS", "PARITY_PROBES",
]

_HALF = W360 // 2
YAW_COLUMNS = (0, 1, 3, 4)
"""Columns of K that depend on the yaw in every law: x, y, vx, vy (``lqi`` adds int_x, int_y)."""

Solver = Callable[..., np.ndarray]
"""``solver(A, B, Q, R[, N]) -> K``: :func:`model.lqr.lqr_gain` or ``control.dlqr``'s first output."""


class SymmetryError(ValueError):
    """The weights break the symmetry the table (or the closed form) relies on."""


def weights(control: ControlParams) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Q (n x n, n the size of ``control.law``'s design state), R (5x5) and the cross weight N (n x 5).

    The cost is sum(z'Qz + u'Ru + 2 z'Nu). Q and R are diagonal: ``control.q``
    on the plant's states, ``control.qi`` on the integrals, ``control.r`` on the
    inputs. The servo rate (``control.rate``, laws with the lag's states): the
    servos move by alpha (u - ua) a step, so (u - ua)' S (u - ua) with
    S = diag(rate) adds S to R and to the lag states' block of Q, and N = -S
    on the lag states' rows (None when no rate is weighted, and for ``seed``,
    which has no lag states).
    """
    q = list(control.q)
    rate = np.zeros(len(INPUT_NAMES))
    if control.law in ("lqr", "lqi"):
        rate = np.asarray(control.rate, float)
        q += rate.tolist()
    if control.law == "lqi":
        q += list(control.qi)
    Q = np.diag(np.asarray(q, float))
    R = np.diag(np.asarray(control.r, float) + rate)
    if not rate.any():
        return Q, R, None
    N = np.zeros((Q.shape[0], len(INPUT_NAMES)))
    N[11:16] = -np.diag(rate)
    return Q, R, N


def rotation(yaw_steps: float, n: int = 11) -> np.ndarray:
    """T(psi): the n x n map from model-frame errors to heading-frame errors (n: the design size)."""
    psi = yaw_steps * RAD_PER_STEP
    c, s = math.cos(psi), math.sin(psi)
    T = np.eye(n)
    for i, j in layout_of_size(n).rotating:
        T[i, i], T[i, j], T[j, i], T[j, j] = c, s, -s, c
    return T


def _solve(solver: Solver, ab, Q: np.ndarray, R: np.ndarray, N: np.ndarray | None) -> np.ndarray:
    """``solver(A, B, Q, R)``, with the cross weight ``N`` as a fifth argument when there is one."""
    return solver(*ab, Q, R) if N is None else solver(*ab, Q, R, N)


class Kappa:
    """Interface: ``gain(yaw_steps) -> K`` (5 x n ndarray) on the design state ``layout``."""

    method = ""
    layout = design_layout("seed")

    def gain(self, yaw_steps: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


def _check_rotation_invariant(Q: np.ndarray) -> None:
    problems = []
    layout = layout_of_size(Q.shape[0])
    for i, j in layout.rotating:
        name = f"{layout.names[i]}/{layout.names[j]}"
        if not math.isclose(Q[i, i], Q[j, j], rel_tol=1e-12, abs_tol=0.0):
            problems.append(f"{name} weights differ ({Q[i, i]:g} vs {Q[j, j]:g})")
    off = Q - np.diag(np.diag(Q))
    if np.any(off):
        problems.append("Q has cross terms")
    if problems:
        raise SymmetryError("the closed form K(psi) = K(0) T(psi) needs a rotation-invariant Q: "
                            + "; ".join(problems))


class ExactKappa(Kappa):
    """K(psi) = K(0) T(psi): one Riccati solve, exact for a rotation-invariant Q."""

    method = "exact"

    def __init__(self, params: HelicopterParams, period_s: float, Q: np.ndarray, R: np.ndarray,
                 solver: Solver = lqr_gain, N: np.ndarray | None = None) -> None:
        _check_rotation_invariant(Q)
        self.layout = layout_of_size(Q.shape[0])
        self.K0 = _solve(solver, design_ab(params, period_s, 0.0, self.layout.law), Q, R, N)

    def gain(self, yaw_steps: float) -> np.ndarray:
        return self.K0 @ rotation(yaw_steps, self.layout.size)

    def gains(self, yaws) -> np.ndarray:
        """K at every yaw of ``yaws`` (steps), as an (N, 5, n) array: the closed form, vectorised."""
        psi = np.asarray(yaws, float).reshape(-1) * RAD_PER_STEP
        c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
        K0 = self.K0
        out = np.repeat(K0[None], len(psi), axis=0)
        for i, j in self.layout.rotating:  # (x, y), (vx, vy), (int_x, int_y): columns of K0 T(psi)
            out[:, :, i] = c * K0[:, i] - s * K0[:, j]
            out[:, :, j] = s * K0[:, i] + c * K0[:, j]
        return out


@dataclass(frozen=True)
class GainTable:
    """The tabulated kappa: what ``sitl-tools gains`` writes and ``--kappa-file`` loads.

    ``yaws`` are the tabulated integer yaws (0..W360/2 in steps of ``step``,
    always ending at W360/2); ``values[k]`` is K at ``yaws[k]`` (5 x n, n the
    design size of the law, :func:`model.linear.layout_of_size`);
    ``constant`` marks the gains that do not depend on the yaw (their value in
    ``values`` is the average over the table); ``parity`` is +1 (even),
    -1 (odd) or 0 (constant) per element.
    """

    yaws: np.ndarray
    values: np.ndarray
    constant: np.ndarray
    parity: np.ndarray

    def lookup(self, yaw: int) -> np.ndarray:
        """K at integer yaw x9 (normalised into (-W360/2, W360/2] first)."""
        x9 = int(normalize_steps(yaw))
        idx = -x9 if x9 < 0 else x9
        yaws = self.yaws
        k = int(np.searchsorted(yaws, idx))
        if yaws[k] == idx:
            K = self.values[k]
        else:  # linear interpolation between coarse samples
            y0, y1 = yaws[k - 1], yaws[k]
            w = (idx - y0) / (y1 - y0)
            K = (1.0 - w) * self.values[k - 1] + w * self.values[k]
        if x9 < 0:
            K = np.where(self.parity < 0, -K, K)
        return K


def _sample_yaws(step: int) -> np.ndarray:
    if isinstance(step, bool) or not (isinstance(step, (int, np.integer)) and 1 <= step <= _HALF):
        raise ValueError(f"table step must be an integer in 1..{_HALF}, got {step!r}")
    yaws = np.arange(0, _HALF + 1, step)
    if yaws[-1] != _HALF:
        yaws = np.append(yaws, _HALF)
    return yaws


TABLE_METHODS = ("table", "exact")
"""How :func:`build_gain_table` fills the table: one Riccati solve per yaw, or the closed form."""

PARITY_PROBES = np.unique(np.linspace(1, _HALF - 1, 16).round().astype(int))
"""The yaws at which K(-psi) is compared with K(psi) to detect each gain's parity."""

_CHUNK = 256  # systems per batched Riccati solve: amortises numpy's overhead, bounds memory


def build_gain_table(params: HelicopterParams, period_s: float, Q: np.ndarray, R: np.ndarray,
                     N: np.ndarray | None = None, step: int = 1, solver: Solver | None = None,
                     rel_tol: float = 1e-9, progress: Callable[[int, int], None] | None = None,
                     method: str = "table") -> GainTable:
    """The source's gnrKij: K at every tabulated yaw, constants averaged, parity detected.

    ``method="table"`` solves the LQR independently at every tabulated yaw
    (and at the negative parity probes): by default all at once with the
    vectorised doubling solver :func:`model.lqr.lqr_gains`; with ``solver``
    given (e.g. :func:`model.lqr.lqr_gain`), one call per yaw.
    ``method="exact"`` fills the table from the closed form K(0) T(psi)
    (one solve; needs a rotation-invariant Q, else :class:`SymmetryError`).

    ``N`` is the cross weight of :func:`weights` (None: none).

    Both then analyse the table the same way. A gain counts as constant when
    it varies by less than ``rel_tol`` times the largest gain in its row over
    the table; its table value becomes the average. Every other gain is
    compared at the :data:`PARITY_PROBES` yaws with its value at the negative
    yaw: even if K(-psi) = K(psi), odd if K(-psi) = -K(psi), both to
    ``rel_tol``. A gain that is neither raises :class:`SymmetryError` naming
    it. ``progress(done, total)`` is called as the solves advance.
    """
    if method not in TABLE_METHODS:
        raise ValueError(f"method must be one of {TABLE_METHODS}, got {method!r}")
    yaws = _sample_yaws(step)
    probes = PARITY_PROBES
    if method == "exact":
        exact = ExactKappa(params, period_s, Q, R, solver=solver or lqr_gain, N=N)
        values, pos, neg = exact.gains(yaws), exact.gains(probes), exact.gains(-probes)
        if progress is not None:
            progress(len(yaws), len(yaws))
    elif solver is None:
        values, pos, neg = _solve_batched(params, period_s, Q, R, N, yaws, probes, progress)
    else:
        total = len(yaws) + 2 * len(probes)
        values = np.empty((len(yaws), 5, Q.shape[0]))
        for k, yaw in enumerate(yaws):
            values[k] = _solve(solver, _ab(params, period_s, float(yaw), Q), Q, R, N)
            if progress is not None:
                progress(k + 1, total)
        pos = np.array([_solve(solver, _ab(params, period_s, float(y), Q), Q, R, N) for y in probes])
        neg = np.array([_solve(solver, _ab(params, period_s, float(-y), Q), Q, R, N) for y in probes])
        if progress is not None:
            progress(total, total)
    return _analyse(yaws, values, pos, neg, rel_tol)


def _solve_batched(params, period_s, Q, R, N, yaws, probes, progress):
    """K at ``yaws``, ``probes`` and ``-probes``: independent solves, in vectorised chunks."""
    tabulated = {int(y): k for k, y in enumerate(yaws)}
    extra = [int(y) for y in probes if int(y) not in tabulated]
    todo = np.concatenate([yaws, -probes, np.array(extra, dtype=yaws.dtype)])
    law = layout_of_size(Q.shape[0]).law
    K = np.empty((len(todo), 5, Q.shape[0]))
    for start in range(0, len(todo), _CHUNK):
        chunk = todo[start:start + _CHUNK]
        systems = [design_ab(params, period_s, float(y), law) for y in chunk]
        K[start:start + len(chunk)] = lqr_gains(np.stack([a for a, _ in systems]),
                                                np.stack([b for _, b in systems]), Q, R, N)
        if progress is not None:
            progress(start + len(chunk), len(todo))
    n = len(yaws)
    values, neg, more = K[:n], K[n:n + len(probes)], K[n + len(probes):]
    extra_at = {y: i for i, y in enumerate(extra)}
    pos = np.array([values[tabulated[int(y)]] if int(y) in tabulated else more[extra_at[int(y)]]
                    for y in probes])
    return values, pos, neg


def _analyse(yaws: np.ndarray, values: np.ndarray, pos: np.ndarray, neg: np.ndarray,
             rel_tol: float) -> GainTable:
    values = np.array(values, dtype=float)
    scale = np.max(np.abs(values), axis=(0, 2))[:, None]  # per input row
    scale = np.where(scale > 0, scale, 1.0)
    constant = np.ptp(values, axis=0) <= rel_tol * scale
    values[:, constant] = values[:, constant].mean(axis=0)
    tol = rel_tol * scale
    even = np.all(np.abs(neg - pos) <= tol, axis=0)
    odd = np.all(np.abs(neg + pos) <= tol, axis=0)
    parity = np.zeros(values.shape[1:], int)
    varying = ~constant
    parity[varying & even] = 1
    parity[varying & odd & ~even] = -1
    broken = varying & ~even & ~odd
    if broken.any():
        states = layout_of_size(values.shape[2]).names
        names = [f"K[{INPUT_NAMES[i]},{states[j]}]" for i, j in zip(*np.nonzero(broken))]
        raise SymmetryError("these gains are neither even nor odd in the yaw, so no table over "
                            f"0..W360/2 can represent them (check Q for x/y asymmetry or cross "
                            f"terms): {', '.join(names)}")
    return GainTable(yaws=np.asarray(yaws), values=values, constant=constant, parity=parity)


def _ab(params: HelicopterParams, period_s: float, yaw: float, Q: np.ndarray):
    return design_ab(params, period_s, yaw, layout_of_size(Q.shape[0]).law)


class TableKappa(Kappa):
    """kappa by table lookup at the integer yaw, as the DSP's kappa.h does."""

    method = "table"

    def __init__(self, table: GainTable) -> None:
        self.table = table
        self.layout = layout_of_size(table.values.shape[2])

    def gain(self, yaw_steps: float) -> np.ndarray:
        return self.table.lookup(int(math.floor(yaw_steps + 0.5)))


class LinKappa(Kappa):
    """kappa recomputed at every call: linearise at the yaw, then solve."""

    method = "lin"

    def __init__(self, params: HelicopterParams, period_s: float, Q: np.ndarray, R: np.ndarray,
                 solver: Solver = lqr_gain, N: np.ndarray | None = None) -> None:
        self.params, self.period_s, self.Q, self.R, self.N, self.solver = params, period_s, Q, R, N, solver
        self.layout = layout_of_size(Q.shape[0])

    def gain(self, yaw_steps: float) -> np.ndarray:
        return _solve(self.solver, design_ab(self.params, self.period_s, yaw_steps, self.layout.law),
                      self.Q, self.R, self.N)


def make_kappa(params: HelicopterParams, period_s: float, control: ControlParams,
               table: GainTable | None = None) -> Kappa:
    """The kappa that ``control.kappa`` names (a given table is used for ``table``)."""
    Q, R, N = weights(control)
    if control.kappa == "exact":
        return ExactKappa(params, period_s, Q, R, N=N)
    if control.kappa == "table":
        return TableKappa(table if table is not None else build_gain_table(params, period_s, Q, R, N))
    return LinKappa(params, period_s, Q, R, N=N)
