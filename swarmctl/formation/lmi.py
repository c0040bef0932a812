"""A small barrier (interior-point) method for the stress LMIs on the reduced problem.

Variables z = (c, s): c in R^d are coordinates on the stress space (w = N c), s is a scalar.
Each LMI is X_j(z) = sigma_j A(c) + beta_j s I + gamma_j I >= 0 with A(c) = U2^T L(N c) U2 (the
non-zero block of the stress matrix, size r = n - m - 1). We minimise q s plus the barrier
-sum_j log det X_j (- log(1 - |c|^2) with the unit ball) by damped Newton steps along the central
path. Every derivative reduces to the |E| x |E| matrix G = B^T U2 X^-1 U2^T B:

    d/dc_k [-log det X] = -sigma N^T diag(G),     H_cc = N^T (G o G) N,
    H_cs = sigma beta N^T diag(B^T U2 X^-2 U2^T B),   H_ss = beta^2 tr X^-2,

so one Newton step costs O(|E|^2 d + n^2 r) instead of a dense SDP over r(r+1)/2 unknowns: this
is why it is fast where a generic modelling layer + solver is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from swarmctl.formation.framework import Framework


@dataclass(frozen=True)
class LMI:
    sigma: float
    beta: float
    gamma: float


class _Data:
    """Per-framework constants: N, U2, edge endpoints."""

    def __init__(self, fw: Framework) -> None:
        self.N = fw.stress_basis
        self.U = fw.u_perp
        self.h = fw.heads
        self.t = fw.tails
        self.A = fw.reduced_basis  # (d, r, r)
        self.r = self.U.shape[1]
        self.d = self.N.shape[1]
        self.fw = fw

    def a_of(self, c: np.ndarray) -> np.ndarray:
        """A(c) = U2^T L(N c) U2 (cheaper than summing the d stacked A_k when d > r)."""
        if self.d <= self.r:
            return np.tensordot(c, self.A, axes=1)
        X = self.fw.laplacian(self.N @ c)
        A = self.U.T @ X @ self.U
        return (A + A.T) / 2.0


def _terms(data: _Data, X: np.ndarray):
    """(diag G, G o G, diag B^T U2 X^-2 U2^T B, tr X^-1, tr X^-2), or None if X is not PD."""
    try:
        cf = scipy.linalg.cho_factor(X, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    Xinv = scipy.linalg.cho_solve(cf, np.eye(X.shape[0]), check_finite=False)
    Z = data.U @ Xinv  # n x r
    Y = Z @ data.U.T  # U2 X^-1 U2^T
    Y2 = Z @ Z.T  # U2 X^-2 U2^T
    h, t = data.h, data.t
    YB = Y[:, t] - Y[:, h]  # Y B, n x |E|
    G = YB[t] - YB[h]  # B^T Y B
    dg2 = Y2[h, h] + Y2[t, t] - 2.0 * Y2[h, t]
    # edge-space quantities; the caller projects onto the stress space once for all LMIs
    return np.diag(G).copy(), G * G, dg2, float(np.trace(Xinv)), float((Xinv * Xinv).sum())


def _barrier(data: _Data, lmis: list[LMI], ball: bool, c: np.ndarray, s: float) -> float:
    """Barrier value at (c, s), +inf outside the domain."""
    total = 0.0
    A = data.a_of(c)
    eye = np.eye(data.r)
    for L in lmis:
        X = L.sigma * A + (L.beta * s + L.gamma) * eye
        try:
            ch = np.linalg.cholesky(X)
        except np.linalg.LinAlgError:
            return np.inf
        total -= 2.0 * np.log(np.diag(ch)).sum()
    if ball:
        q = float(c @ c)
        if q >= 1.0:
            return np.inf
        total -= np.log1p(-q)
    return total


@dataclass
class BarrierResult:
    c: np.ndarray
    s: float
    gap: float  # bound on (objective - optimum)
    newton_steps: int
    stopped: str


def solve_barrier(fw: Framework, lmis: list[LMI], q: float, c0: np.ndarray, s0: float, *,
                  ball: bool, rel_tol: float = 1e-6, abs_tol: float = 1e-9,
                  t0: float = 1.0, growth: float = 10.0, max_newton: int = 600,
                  inner: int = 80,
                  stop=None) -> BarrierResult:
    """Minimise q*s subject to the LMIs (and |c| <= 1 if ball) from a strictly feasible start.

    `stop(c, s, gap)` may end the path early (e.g. once feasibility is certified).
    """
    data = _Data(fw)
    nu = len(lmis) * data.r + (1 if ball else 0)
    c, s = np.array(c0, dtype=float), float(s0)
    tb = t0
    steps = 0
    while True:
        # centring: Newton on  tb*q*s + barrier
        centred = False
        for _ in range(inner):
            g = np.zeros(data.d + 1)
            H = np.zeros((data.d + 1, data.d + 1))
            g[-1] = tb * q
            A = data.a_of(c)
            ne = data.N.shape[0]
            ge, ge2, He = np.zeros(ne), np.zeros(ne), np.zeros((ne, ne))
            for L in lmis:
                X = L.sigma * A + (L.beta * s + L.gamma) * np.eye(data.r)
                terms = _terms(data, X)
                if terms is None:
                    raise FloatingPointError("left the feasible set (numerical trouble)")
                dg, GG, dg2, tr1, tr2 = terms
                ge -= L.sigma * dg
                ge2 += L.sigma * L.beta * dg2
                He += GG
                g[-1] -= L.beta * tr1
                H[-1, -1] += L.beta**2 * tr2
            N = data.N
            g[:-1] = N.T @ ge
            H[:-1, :-1] = N.T @ (He @ N)
            H[:-1, -1] = H[-1, :-1] = N.T @ ge2
            if ball:
                qn = float(c @ c)
                g[:-1] += 2.0 * c / (1.0 - qn)
                H[:-1, :-1] += 2.0 * np.eye(data.d) / (1.0 - qn) + 4.0 * np.outer(c, c) / (
                    1.0 - qn) ** 2
            H[np.diag_indices_from(H)] += 1e-14 * max(1.0, np.abs(np.diag(H)).max())
            try:
                dz = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(H, check_finite=False), g,
                                             check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                dz = -np.linalg.lstsq(H, g, rcond=None)[0]
            dec2 = float(-g @ dz)
            steps += 1
            # approximate centring is enough on a long-step path (tight only at the end)
            if dec2 / 2.0 < 0.05:
                centred = True
                break
            # backtracking line search on the centring objective
            f0 = tb * q * s + _barrier(data, lmis, ball, c, s)
            alpha = 1.0
            while alpha > 1e-12:
                cn, sn = c + alpha * dz[:-1], s + alpha * dz[-1]
                fn = tb * q * sn + _barrier(data, lmis, ball, cn, sn)
                if fn <= f0 - 0.25 * alpha * dec2:
                    break
                alpha *= 0.5
            else:
                # no decrease along a Newton direction: the Hessian is numerically singular.
                # Continuing would trust an uncentred point's gap bound, so say so instead.
                if dec2 > 1e-3:
                    raise FloatingPointError("line search failed (ill-conditioned Newton system)")
                centred = True
                break
            c, s = cn, sn
            if steps >= max_newton:
                return BarrierResult(c, s, nu / tb, steps, "max_newton")
        if not centred:  # the gap bound nu / tb holds only on the central path
            if steps >= max_newton:
                raise FloatingPointError("barrier method did not converge")
            continue
        gap = nu / tb
        if stop is not None and stop(c, s, gap):
            return BarrierResult(c, s, gap, steps, "stop")
        if gap <= max(abs_tol, rel_tol * abs(s)):
            return BarrierResult(c, s, gap, steps, "converged")
        tb *= growth
