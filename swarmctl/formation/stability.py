"""Exact stability of a mode, Theorem 1's bound, the recommended gain h and the control period.

Closed loop (paper-notes §1, sign corrected): dP/dt = A P with A = -h K L + Lmu(T, t).
S = span[p*, 1] (per coordinate) is invariant, so with U2 an orthonormal basis of its complement
the spectrum splits into
  on-shape:   eig([[T, t], [0, 0]])        (the steady motion on S, notes §5), and
  off-shape:  eig(U2^T (-h K L + Lmu) U2)   (convergence to S).
h_critical is the exact gain above which the off-shape block is Hurwitz (largest root of its
spectral abscissa alpha(h)); Theorem 1 gives the sufficient h > ||Q (Lmu)^dagger||_2 with
Q J2 + J2^T Q = 2I, computed here in U2 coordinates. A zero-order-hold agent with period dt applies
P+ = (I + dt A) P, stable off-shape iff |1 + dt lambda| < 1 for every off-shape lambda, i.e.
dt < min_lambda -2 Re(lambda) / |lambda|^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize


@dataclass(frozen=True, eq=False)
class ModeStability:
    h_critical: float  # off-shape block Hurwitz iff h > h_critical
    theorem_bound: float  # Theorem 1's sufficient bound
    h: float  # the gain the numbers below are evaluated at
    off_shape_abscissa: float  # max Re eig of the off-shape block at h
    on_shape_eigenvalues: np.ndarray  # complex, eig([[T, t], [0, 0]])
    fixed_point: np.ndarray | None  # c = -T^-1 t, in the frame of the reference as written
    max_period: float  # largest stable ZOH control period at h (inf if no constraint)
    h_decay: float  # smallest h giving the target off-shape decay rate


def off_shape_blocks(u_perp: np.ndarray, KL: np.ndarray, Lmu: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(U2^T K L U2, U2^T Lmu U2): the off-shape block is -h * first + second."""
    return u_perp.T @ KL @ u_perp, u_perp.T @ Lmu @ u_perp


def abscissa(Ak: np.ndarray, M: np.ndarray, h: float) -> float:
    return float(np.linalg.eigvals(M - h * Ak).real.max())


def largest_root(Ak: np.ndarray, M: np.ndarray, shift: float = 0.0, rtol: float = 1e-5) -> float:
    """Largest h with alpha(h) >= -shift (0 if alpha(h) < -shift for every h >= 0)."""
    f = lambda h: abscissa(Ak, M, h) + shift
    if shift == 0.0 and np.abs(M).max() == 0.0:
        return 0.0  # no motion: -h Ak is Hurwitz for every h > 0
    # an upper bracket: grow until the block decays faster than `shift`
    hi = 1.0
    while f(hi) >= 0.0:
        hi *= 4.0
        if hi > 1e12:
            raise FloatingPointError("off-shape block not stabilised by any gain")
    # walk down to the first h where it fails (alpha is not monotone in general)
    lo, top = hi, hi
    while True:
        lo /= 2.0
        if lo < 1e-9 * top:
            return 0.0 if f(0.0) < 0.0 else scipy.optimize.brentq(f, 0.0, lo * 2.0)
        if f(lo) >= 0.0:
            break
        hi = lo
    return float(scipy.optimize.brentq(f, lo, hi, rtol=rtol, xtol=1e-14))


def theorem_bound(Ak: np.ndarray, M: np.ndarray) -> float:
    """||Q M||_2 with Q Ak + Ak^T Q = 2 I (Q = Ak^-1 when K L is symmetric)."""
    try:
        Q = scipy.linalg.solve_continuous_lyapunov(Ak.T, 2.0 * np.eye(Ak.shape[0]))
    except (np.linalg.LinAlgError, ValueError):
        return float("inf")
    return float(np.linalg.norm(Q @ M, 2))


def max_period(Ak: np.ndarray, M: np.ndarray, h: float) -> float:
    """Largest dt with spectral radius of I + dt (M - h Ak) below 1 (0 if not Hurwitz)."""
    lam = np.linalg.eigvals(M - h * Ak)
    if lam.real.max() >= 0.0:
        return 0.0
    mag2 = np.abs(lam) ** 2
    return float((-2.0 * lam.real / mag2).min())


def on_shape(T: np.ndarray, t: np.ndarray, centroid: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray | None]:
    """eig([[T, t], [0, 0]]) and the fixed point c = -T^-1 t (reference frame) if T invertible."""
    m = t.size
    Z = np.zeros((m + 1, m + 1))
    Z[:m, :m] = T
    Z[:m, m] = t
    ev = np.linalg.eigvals(Z)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    fixed = None
    if np.linalg.cond(T) < 1e10:
        fixed = centroid - np.linalg.solve(T, t)
    return ev, fixed


def motion_rate(T: np.ndarray, t: np.ndarray, size: float) -> float:
    """How fast the steady motion changes the formation: max(|eig T|, |t| / size) [1/s]."""
    rate = float(np.abs(np.linalg.eigvals(T)).max()) if T.size else 0.0
    return max(rate, float(np.linalg.norm(t)) / max(size, 1e-12))
