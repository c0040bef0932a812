"""The best-conditioned stress: one SDP, solved by a primal-dual interior-point method.

    s* = max s   subject to   s I <= A(w) <= I,   w in the stress space,

with A(w) = U2^T L(w) U2 the non-zero block of the stress matrix (r = n - m - 1). By scaling,
s* = max lambda_min / lambda_max of the non-zero spectrum of L, and s* > 0 iff a positive
semidefinite stress of full rank exists (the framework is universally rigid), so this one problem
decides the route and designs the weights. c = 0, s = -1 and X = I / r are a strictly feasible,
perfectly centred start for the dual and primal.

Stress coordinates: a pivoted QR of the equilibrium matrix picks b independent "basis" edges; the
weights c of the d free edges are the coordinates, w = [T c; c] with T = -R11^-1 R12. Every
quantity is in edge form (B the incidence matrix, Yhat = U2 Y U2^T):

    <A_k, Y> = N_k^T ediag(B^T Yhat B),   tr(A_k X A_l S^-1) = N_k^T (G_X o G_S) N_l,

with G_X = B^T U2 X U2^T B, G_S = B^T U2 S^-1 U2^T B (|E| x |E|). The Schur complement
N^T H N then costs b^2 d + b d^2 with the [T; I] form, against |E|^2 d for a dense orthonormal
basis, and Mehrotra's predictor-corrector (HKM direction) needs 10-30 of them where a barrier
method takes ~150 Newton steps: that is why it is fast where a generic modelling layer + solver
is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from swarmctl.formation.framework import Framework


@dataclass(frozen=True)
class Block:
    """One LMI block of the dual: S(c, s) = sigma A(c) + (beta s + gamma) I >= 0."""

    sigma: float
    beta: float
    gamma: float


# s I <= A(c) <= I  as the two blocks  A - s I >= 0  and  I - A >= 0
CONDITIONING = (Block(1.0, -1.0, 0.0), Block(-1.0, 0.0, 1.0))


class StressCoordinates:
    """w = N c over the stress space, N = P [T; I] (P puts basis edges first, free edges last)."""

    def __init__(self, fw: Framework, rcond: float = 1e-10) -> None:
        E = fw.equilibrium_matrix / max(fw.size, 1e-12)
        _, R, piv = scipy.linalg.qr(E, mode="economic", pivoting=True)
        diag = np.abs(np.diag(R))
        b = int((diag > rcond * max(diag[0], 1e-300)).sum()) if diag.size else 0
        self.order = piv  # edges: basis first, then free
        self.b, self.d = b, len(fw.edges) - b
        self.T = -scipy.linalg.solve_triangular(R[:b, :b], R[:b, b:], check_finite=False) \
            if b else np.zeros((0, self.d))
        self.heads = fw.heads[piv]
        self.tails = fw.tails[piv]
        self.U = fw.u_perp
        self.n, self.r = fw.n, self.U.shape[1]
        self.fw = fw

    def weights(self, c: np.ndarray) -> np.ndarray:
        """Edge weights in the framework's own edge order."""
        w = np.empty(self.b + self.d)
        w[self.order] = np.concatenate([self.T @ c, c])
        return w

    def adjoint(self, v: np.ndarray) -> np.ndarray:
        """N^T v for v in (basis, free) order."""
        return self.T.T @ v[: self.b] + v[self.b :]

    def project(self, H: np.ndarray) -> np.ndarray:
        """N^T H N for symmetric H in (basis, free) order: T^T Y + (T^T Y)^T + H_ff,
        Y = H_bb T / 2 + H_bf."""
        b, T = self.b, self.T
        Y = H[:b, :b] @ T * 0.5 + H[:b, b:]
        W = T.T @ Y
        return W + W.T + H[b:, b:]

    def reduced(self, c: np.ndarray) -> np.ndarray:
        """A(c) = U2^T L(N c) U2."""
        w = np.concatenate([self.T @ c, c])
        h, t = self.heads, self.tails
        L = np.zeros((self.n, self.n))
        np.add.at(L, (h, t), -w)
        np.add.at(L, (t, h), -w)
        np.add.at(L, (h, h), w)
        np.add.at(L, (t, t), w)
        A = self.U.T @ L @ self.U
        return (A + A.T) * 0.5

    def lift(self, Y: np.ndarray) -> np.ndarray:
        """Yhat = U2 Y U2^T."""
        return self.U @ Y @ self.U.T

    def ediag(self, Yhat: np.ndarray) -> np.ndarray:
        """diag(B^T Yhat B): b_e^T Yhat b_e per edge (symmetric part of Yhat)."""
        h, t = self.heads, self.tails
        return Yhat[h, h] + Yhat[t, t] - Yhat[h, t] - Yhat[t, h]

    def gram(self, Yhat: np.ndarray) -> np.ndarray:
        """B^T Yhat B (|E| x |E|) by gathers (each column of B has two entries)."""
        h, t = self.heads, self.tails
        YB = Yhat[:, t] - Yhat[:, h]
        return YB[t] - YB[h]


@dataclass(frozen=True)
class SDPResult:
    weights: np.ndarray  # w = N c (not normalised), framework edge order
    lower: float  # s of the final dual point: sI <= A(w) <= I holds
    upper: float  # primal objective: s* <= upper (weak duality, up to the primal residual)
    iterations: int
    status: str  # "optimal" | "no_psd"


def _sym(Y: np.ndarray) -> np.ndarray:
    return (Y + Y.T) * 0.5


def _max_step(X_chol: np.ndarray, dX: np.ndarray) -> float:
    """Largest alpha with X + alpha dX >= 0 (X = L L^T), inf if dX >= 0 along L."""
    Z = scipy.linalg.solve_triangular(X_chol, dX, lower=True, check_finite=False)
    Z = scipy.linalg.solve_triangular(X_chol, Z.T, lower=True, check_finite=False)
    lam = scipy.linalg.eigh(_sym(Z), eigvals_only=True, subset_by_index=[0, 0],
                            check_finite=False)[0]
    return np.inf if lam >= 0 else -1.0 / lam


class _Iterate:
    """Primal X_j and dual (c, s, S_j) with their factorisations, for one iteration."""

    def __init__(self, sc: StressCoordinates, blocks: tuple[Block, ...], X: list[np.ndarray],
                 c: np.ndarray, s: float) -> None:
        self.sc, self.blocks, self.X, self.c, self.s = sc, blocks, X, c, s
        A = sc.reduced(c)
        eye = np.eye(sc.r)
        self.S = [B.sigma * A + (B.beta * s + B.gamma) * eye for B in blocks]
        self.S_chol = [np.linalg.cholesky(Sj) for Sj in self.S]  # LinAlgError: left the cone
        self.X_chol = [np.linalg.cholesky(Xj) for Xj in X]
        self.S_inv = [scipy.linalg.cho_solve((Lc, True), eye, check_finite=False)
                      for Lc in self.S_chol]

    def apply_a(self, Ys: list[np.ndarray]) -> np.ndarray:
        """script-A(Y) = (<F_jk, Y_j>)_k = (-sum sigma_j N^T ediag(Yhat_j), -sum beta_j tr Y_j)."""
        sc = self.sc
        acc = np.zeros(sc.b + sc.d)
        last = 0.0
        for B, Y in zip(self.blocks, Ys, strict=True):
            if B.sigma:
                acc -= B.sigma * sc.ediag(sc.lift(_sym(Y)))
            last -= B.beta * float(np.trace(Y))
        return np.append(sc.adjoint(acc), last)

    def schur(self) -> tuple:
        """Cholesky factor of M_kl = sum_j tr(F_jk X_j F_jl S_j^-1) (HKM), in edge form."""
        sc, d = self.sc, self.sc.d
        H = np.zeros((sc.b + d, sc.b + d))
        mcs = np.zeros(sc.b + d)
        M = np.zeros((d + 1, d + 1))
        for B, Xj, Si in zip(self.blocks, self.X, self.S_inv, strict=True):
            XS = Xj @ Si
            if B.sigma:
                H += B.sigma**2 * (sc.gram(sc.lift(Xj)) * sc.gram(sc.lift(Si)))
                if B.beta:
                    mcs += B.sigma * B.beta * sc.ediag(sc.lift(_sym(XS)))
            M[-1, -1] += B.beta**2 * float(np.trace(XS))
        M[:-1, :-1] = sc.project(H)
        M[:-1, -1] = M[-1, :-1] = sc.adjoint(mcs)
        M[np.diag_indices_from(M)] += 1e-13 * max(1.0, float(np.abs(np.diag(M)).max()))
        try:
            return scipy.linalg.cho_factor(M, check_finite=False)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise FloatingPointError("Schur complement not positive definite") from exc

    def direction(self, M_chol, rhs: np.ndarray, target: float,
                  second: list[np.ndarray] | None):
        """dy = M^-1 rhs, dS = -script-A*(dy), dX = target S^-1 - X - sym(X dS S^-1) - second."""
        dy = scipy.linalg.cho_solve(M_chol, rhs, check_finite=False)
        dA = self.sc.reduced(dy[:-1])
        eye = np.eye(self.sc.r)
        dS = [B.sigma * dA + B.beta * dy[-1] * eye for B in self.blocks]
        dX = []
        for j, (Xj, Si) in enumerate(zip(self.X, self.S_inv, strict=True)):
            D = target * Si - Xj - _sym(Xj @ dS[j] @ Si)
            dX.append(D if second is None else D - second[j])
        return dy, dS, dX

    def steps(self, dS: list[np.ndarray], dX: list[np.ndarray]) -> tuple[float, float]:
        ap = min(_max_step(Lc, D) for Lc, D in zip(self.X_chol, dX, strict=True))
        ad = min(_max_step(Lc, D) for Lc, D in zip(self.S_chol, dS, strict=True))
        return min(1.0, 0.98 * ap), min(1.0, 0.98 * ad)


def solve_conditioning(fw: Framework, *, rel_tol: float = 1e-3, psd_tol: float = 1e-7,
                       max_iter: int = 80, blocks: tuple[Block, ...] = CONDITIONING
                       ) -> SDPResult:
    """max s subject to the blocks (default: s I <= A(w) <= I), from c = 0, s = -1, X = I / r.

    Stops when s > 0 and the duality gap <X, S> is below rel_tol * s ("optimal"), or when
    s + <X, S> <= psd_tol, i.e. s* <= psd_tol ("no_psd": no positive semidefinite stress of
    full rank). The dual point is exactly feasible (S is computed from c, s), so the returned
    weights satisfy s I <= A(w) <= I; the primal drifts by ~1e-7 relative, which only blurs the
    upper bound. Raises FloatingPointError on numerical trouble (callers fall back to cvxpy).
    """
    sc = StressCoordinates(fw)
    d, r = sc.d, sc.r
    if d == 0 or r == 0:
        return SDPResult(np.zeros(len(fw.edges)), 0.0, 0.0, 0, "no_psd")
    nu = len(blocks) * r
    b_vec = np.zeros(d + 1)
    b_vec[-1] = 1.0
    X, c, s = [np.eye(r) / r for _ in blocks], np.zeros(d), -1.0
    best: SDPResult | None = None
    for it in range(max_iter + 1):
        try:
            pt = _Iterate(sc, blocks, X, c, s)
        except np.linalg.LinAlgError as exc:
            if best is not None:  # late ill-conditioning: the last dual point is still exact
                return best
            raise FloatingPointError("an iterate left the cone (numerical trouble)") from exc
        gap = sum(float((Xj * Sj).sum()) for Xj, Sj in zip(X, pt.S, strict=True))
        resid = float(np.linalg.norm(b_vec - pt.apply_a(X)))
        if resid <= 1e-6:
            if s > psd_tol:
                best = SDPResult(sc.weights(c), s, s + gap, it, "optimal")
                if gap <= rel_tol * s:
                    return best
            elif s + gap <= psd_tol:
                return SDPResult(sc.weights(c), s, s + gap, it, "no_psd")
        if it == max_iter:
            break
        mu = gap / nu
        M_chol = pt.schur()
        # predictor (affine scaling), then Mehrotra's centring + second-order corrector
        _, dS_a, dX_a = pt.direction(M_chol, b_vec, 0.0, None)
        ap, ad = pt.steps(dS_a, dX_a)
        mu_aff = sum(float(((Xj + ap * Dx) * (Sj + ad * Ds)).sum())
                     for Xj, Sj, Dx, Ds in zip(X, pt.S, dX_a, dS_a, strict=True)) / nu
        sigma = min(1.0, (mu_aff / mu) ** 3)
        second = [_sym(Dx @ Ds @ Si) for Dx, Ds, Si in zip(dX_a, dS_a, pt.S_inv, strict=True)]
        rhs = b_vec - sigma * mu * pt.apply_a(pt.S_inv) + pt.apply_a(second)
        dy, dS, dX = pt.direction(M_chol, rhs, sigma * mu, second)
        ap, ad = pt.steps(dS, dX)
        X = [_sym(Xj + ap * Dx) for Xj, Dx in zip(X, dX, strict=True)]
        c, s = c + ad * dy[:-1], s + ad * dy[-1]
    if best is not None:
        return best
    raise FloatingPointError(f"interior-point method did not converge in {max_iter} iterations")


# A stress whose lambda_min(A) is below this (relative to lambda_max) is not "strictly" PSD.
PSD_TOL = 1e-7


def conditioning_sdp(fw: Framework) -> SDPResult:
    """s* = max lambda_min / lambda_max over stresses (PSD route): solve_conditioning, or the same
    SDP in cvxpy + Clarabel if our method runs into numerical trouble."""
    try:
        return solve_conditioning(fw, psd_tol=PSD_TOL)
    except FloatingPointError:
        return _conditioning_cvxpy(fw)


def _conditioning_cvxpy(fw: Framework) -> SDPResult:
    """Fallback for numerical trouble in our solver: the same reduced SDP in cvxpy + Clarabel."""
    import cvxpy as cp  # heavy (about a second to import) and needed only when ours gives up

    A = fw.reduced_basis
    d, r = A.shape[0], A.shape[1]
    c, s = cp.Variable(d), cp.Variable()
    M = cp.reshape(A.reshape(d, r * r).T @ c, (r, r), order="C")
    M = (M + M.T) / 2
    prob = cp.Problem(cp.Maximize(s), [M - s * np.eye(r) >> 0, np.eye(r) - M >> 0])
    prob.solve(solver=cp.CLARABEL)
    w = fw.stress_basis @ np.asarray(c.value)
    ev = np.linalg.eigvalsh(fw.reduced(w))
    lower = float(ev[0] / ev[-1]) if ev[-1] > 0 else 0.0
    status = "optimal" if lower > PSD_TOL else "no_psd"
    return SDPResult(w, lower, float(prob.value), -1, status)
