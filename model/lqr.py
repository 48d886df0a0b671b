"""Infinite-horizon discrete LQR gains.

The simulator solves its Riccati equation with SciPy (``solve_discrete_are``,
the same solver python-control's ``dlqr`` uses), so that starting the
simulator never imports python-control and matplotlib. The design tools and
the tests check these gains against ``control.dlqr``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lqr_gain", "lqr_gains", "closed_loop_spectral_radius"]


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
             N: np.ndarray | None = None) -> np.ndarray:
    """K minimising sum(x'Qx + u'Ru + 2 x'Nu) for x[k+1] = A x + B u, with u = -K x.

    ``N`` (n x m, default none) is the cross weight, as in ``control.dlqr``.
    Raises ``numpy.linalg.LinAlgError`` (from SciPy) when no stabilising
    solution exists.
    """
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(A, B, Q, R, s=N)
    BtP = B.T @ P
    return np.linalg.solve(R + BtP @ B, BtP @ A if N is None else BtP @ A + np.asarray(N).T)


def lqr_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, N: np.ndarray | None = None, *,
              rtol: float = 1e-14, max_iter: int = 64) -> np.ndarray:
    """:func:`lqr_gain` for a stack of systems at once: ``A`` (k, n, n), ``B`` (k, n, m) -> K (k, m, n).

    A cross weight ``N`` (n x m) is removed first by the usual change of input
    u = v - R^-1 N' x (A - B R^-1 N', Q - N R^-1 N'), and added back to K.

    One independent Riccati solve per system, by the structure-preserving
    doubling algorithm (Chu, Fan & Lin, 2005), vectorised over the stack:
    with G = B R^-1 B' and H = Q, each step

        W = I + G H,   A <- A W^-1 A,   G <- G + A W^-1 G A',   H <- H + A' H W^-1 A

    squares the closed loop (A_k ~ (A - B K)^(2^k)), so H converges
    quadratically to the stabilising solution P of the DARE. Stops when every
    H changes by at most ``rtol`` relative; agrees with ``solve_discrete_are``
    (and ``control.dlqr``) to ~1e-12 for the helicopter. Raises
    ``numpy.linalg.LinAlgError`` when some system has no stabilising solution
    (no convergence, or a closed loop with a pole on or outside the unit circle).
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if A.ndim != 3 or B.ndim != 3 or A.shape[1] != A.shape[2] or B.shape[:2] != A.shape[:2]:
        raise ValueError(f"need A (k, n, n) and B (k, n, m), got {A.shape} and {B.shape}")
    if N is not None:
        RinvNt = np.linalg.solve(R, np.asarray(N, float).T)
        K = lqr_gains(A - B @ RinvNt, B, Q - N @ RinvNt, R, rtol=rtol, max_iter=max_iter)
        return K + RinvNt
    count, n, _ = A.shape
    Bt = B.transpose(0, 2, 1)
    G = B @ np.linalg.solve(R, Bt)
    H = np.broadcast_to(np.asarray(Q, float), (count, n, n)).copy()
    Ak = A.copy()
    eye = np.eye(n)
    for _ in range(max_iter):
        S = np.linalg.solve(eye + G @ H, np.concatenate([Ak, G], axis=2))
        WA, WG = S[:, :, :n], S[:, :, n:]
        Akt = Ak.transpose(0, 2, 1)
        H_next = H + Akt @ H @ WA
        H_next = 0.5 * (H_next + H_next.transpose(0, 2, 1))
        G = G + Ak @ WG @ Akt
        Ak = Ak @ WA
        change = np.max(np.abs(H_next - H), axis=(1, 2))
        size = np.max(np.abs(H_next), axis=(1, 2))
        H = H_next
        if not np.all(np.isfinite(size)):
            raise np.linalg.LinAlgError("Riccati doubling diverged: some system is not stabilisable")
        if np.all(change <= rtol * size):
            break
    else:
        raise np.linalg.LinAlgError(f"Riccati doubling did not converge in {max_iter} steps")
    BtP = Bt @ H
    K = np.linalg.solve(R + BtP @ B, BtP @ A)
    radius = np.max(np.abs(np.linalg.eigvals(A - B @ K)), axis=1)
    if np.any(radius >= 1.0):
        bad = int(np.argmax(radius))
        raise np.linalg.LinAlgError(f"no stabilising LQR solution for system {bad} "
                                    f"(closed-loop spectral radius {radius[bad]:.6g})")
    return K


def closed_loop_spectral_radius(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> float:
    """max |eig(A - B K)|: below 1 means the closed loop is stable."""
    return float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
