"""Infinite-horizon discrete LQR gains.

The simulator solves its Riccati equation with SciPy (``solve_discrete_are``,
the same solver python-control's ``dlqr`` uses), so that starting the
simulator never imports python-control and matplotlib. The design tools and
the tests check these gains against ``control.dlqr``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lqr_gain", "closed_loop_spectral_radius"]


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K minimising sum(x'Qx + u'Ru) for x[k+1] = A x + B u, with u = -K x.

    Raises ``numpy.linalg.LinAlgError`` (from SciPy) when no stabilising
    solution exists.
    """
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(A, B, Q, R)
    BtP = B.T @ P
    return np.linalg.solve(R + BtP @ B, BtP @ A)


def closed_loop_spectral_radius(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> float:
    """max |eig(A - B K)|: below 1 means the closed loop is stable."""
    return float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
