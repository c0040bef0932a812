"""Stress weights w (L = B diag(w) B^T, L P̄ = 0) by one of two routes (paper-notes §2).

PSD route (universally rigid frameworks, Zhao 2018 / Lin 2016). With A(w) = U2^T L(w) U2 over the
stress space, one SDP (swarmctl.formation.lmi, our primal-dual interior-point method)

    s* = max { s : s I <= A(w) <= I }

is the best scale-free ratio lambda_min / lambda_max of the non-zero spectrum of L (that ratio
sets the convergence rate reachable at the largest stable control step), and s* > 0 iff a PSD
stress of full rank n - m - 1 exists, i.e. the framework is universally rigid: deciding the route
and designing the weights is the same solve. The plain SDP of the literature (max lambda_min of a
unit stress) is kept as `sdp_lambda_min` for comparison.

Gain route (globally but not universally rigid, e.g. the paper's printed example): choose a
diagonal K = diag(k_i) with RMS 1 (mean k_i^2 = 1), and a unit stress w = N c maximising the margin
min Re lambda(KL) over the non-zero eigenvalues (those of A(c) U2^T K U2). Non-convex: global
differential evolution for small stress spaces, eigenvalue-sensitivity ascent from several starts
otherwise: d lambda / d k_i = (y^H A U2^T e_i)(e_i^T U2 x) / (y^H x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from swarmctl.formation.diagnose import describe_fix, no_stress_error, suggest_edges
from swarmctl.formation.framework import Framework
from swarmctl.formation.lmi import conditioning_sdp


@dataclass(frozen=True, eq=False)
class StressDesign:
    weights: np.ndarray  # (|E|,), unit 2-norm
    gains: np.ndarray  # (n,)
    route: str  # "psd" | "gain"
    reason: str
    margin: float  # min Re of the non-zero eigenvalues of K L
    lambda_max: float  # max |.| of the non-zero eigenvalues of K L
    sdp_lambda_min: float | None  # gain route: best lambda_min of a unit stress (< 0), if known
    iterations: int = 0

    @property
    def ratio(self) -> float:
        return self.margin / self.lambda_max if self.lambda_max > 0 else 0.0


def nonzero_spectrum(fw: Framework, weights: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Eigenvalues of K L other than its m + 1 structural zeros: eig(A U2^T K U2)."""
    U = fw.u_perp
    A = fw.reduced(weights)
    return np.linalg.eigvals(A @ (U.T @ (gains[:, None] * U)))


def sdp_lambda_min(fw: Framework) -> tuple[float, np.ndarray]:
    """The plain SDP of the literature, for comparison: t* = max lambda_min(U2^T L(N c) U2)
    over |c| <= 1 (cvxpy + Clarabel on the reduced problem), and its c.

    t* >= 0 always (c = 0); t* > 0 iff a PSD stress of full rank exists.
    """
    import cvxpy as cp  # heavy (about a second to import) and only needed for this comparison

    A = fw.reduced_basis
    d, r = A.shape[0], A.shape[1]
    c, t = cp.Variable(d), cp.Variable()
    M = cp.reshape(A.reshape(d, r * r).T @ c, (r, r), order="C")
    prob = cp.Problem(cp.Maximize(t), [(M + M.T) / 2 - t * np.eye(r) >> 0, cp.norm(c) <= 1])
    prob.solve(solver=cp.CLARABEL)
    return float(t.value), np.asarray(c.value)


def sphere_lambda_min(fw: Framework, starts: int = 8) -> float | None:
    """max lambda_min(A(c)) over unit c (the notes' -0.273 for paper8); None if d > 8.

    Unlike the ball problem this is negative when no PSD stress exists (non-convex: multi-start).
    """
    d = fw.stress_basis.shape[1]
    if d == 0 or d > 8:
        return None
    Ab = fw.reduced_basis
    f = lambda c: -np.linalg.eigvalsh(np.tensordot(c / np.linalg.norm(c), Ab, axes=1))[0]
    if d == 1:
        return float(max(-f(np.ones(1)), -f(-np.ones(1))))
    rng = np.random.default_rng(0)
    best = -np.inf
    for _ in range(starts):
        r = scipy.optimize.minimize(f, rng.standard_normal(d), method="Nelder-Mead",
                                    options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 2000})
        best = max(best, -r.fun)
    return float(best)


def _gain_objective(A: np.ndarray, KU: np.ndarray) -> float:
    return float(np.linalg.eigvals(A @ KU).real.min())


def normalise_gains(k: np.ndarray) -> np.ndarray:
    """K scaled to RMS 1 (mean k_i^2 = 1): the margin of a unit stress is then comparable."""
    return k * np.sqrt(k.size) / np.linalg.norm(k)


def gain_route(fw: Framework, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """(unit w, k with RMS 1, margin) maximising min Re eig(K L) over the non-zero spectrum."""
    N, U = fw.stress_basis, fw.u_perp
    n, d = fw.n, N.shape[1]

    if d <= 4 and n <= 12:
        Ab = fw.reduced_basis
        UU = np.einsum("ia,ib->iab", U, U)  # U2^T K U2 = sum_i k_i UU_i

        # global search: vectorised differential evolution over (k, c), both normalised inside
        def f_vec(X):  # X: (n + d, S)
            X = X.T
            k = X[:, :n] / np.maximum(np.linalg.norm(X[:, :n], axis=1, keepdims=True), 1e-12)
            c = X[:, n:] / np.maximum(np.linalg.norm(X[:, n:], axis=1, keepdims=True), 1e-12)
            A = np.einsum("sk,kab->sab", c, Ab)
            KU = np.einsum("si,iab->sab", k * np.sqrt(n), UU)
            return -np.linalg.eigvals(A @ KU).real.min(axis=1)

        res = scipy.optimize.differential_evolution(
            f_vec, [(-1.0, 1.0)] * (n + d), seed=seed, vectorized=True, maxiter=300,
            popsize=20, tol=1e-12, polish=False, updating="deferred")
        x = res.x
        # local polish (derivative-free: the objective is non-smooth at multiple eigenvalues)
        pol = scipy.optimize.minimize(lambda z: f_vec(z[:, None])[0], x, method="Nelder-Mead",
                                      options={"maxiter": 1500, "xatol": 1e-10, "fatol": 1e-13})
        if pol.fun < res.fun:
            x = pol.x
        k, c = x[:n], x[n:] / np.linalg.norm(x[n:])
    else:
        # large frameworks: fewer, shorter starts (a failure is reported with a fix, not hidden)
        k, c = _gain_ascent(fw, seed, starts=4 if n <= 40 else 2,
                            maxiter=300 if n <= 40 else 120)
    k = normalise_gains(k)
    w = N @ c
    margin = _gain_objective(fw.reduced(w), U.T @ (k[:, None] * U))
    return w, k, margin


def _gain_ascent(fw: Framework, seed: int, starts: int = 4, maxiter: int = 300
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Multi-start ascent of a soft-min of Re lambda(A(c) U2^T K U2) with eigen-sensitivities
    (k and c normalised inside, so the search is unconstrained)."""
    N, U = fw.stress_basis, fw.u_perp
    n, d = fw.n, N.shape[1]
    rng = np.random.default_rng(seed)
    # edge form of A_l = BU^T diag(N_l) BU (BU = B^T U2): no (d, r, r) stack is ever formed
    BU = fw.incidence.T @ U
    # start from the stress direction with the best lambda_min (where K = I is closest to work):
    # the gradient of tr A(c), N^T diag(BU BU^T)
    c1 = N.T @ (BU * BU).sum(axis=1)
    if np.linalg.norm(c1) < 1e-9:
        c1 = rng.standard_normal(d)

    def f_and_g(x, beta):
        kr, c = x[:n], x[n:]
        nk, nc = np.linalg.norm(kr), np.linalg.norm(c)
        k, ch = kr * np.sqrt(n) / nk, c / nc
        A = fw.reduced(N @ ch)
        KU = U.T @ (k[:, None] * U)
        lam, V = np.linalg.eig(A @ KU)
        Winv = np.linalg.inv(V)  # rows: left eigenvectors with y^H x = 1
        re = lam.real
        lo = re.min()
        e = np.exp(-beta * (re - lo))
        wts = e / e.sum()
        f = lo - np.log(e.sum()) / beta
        dk = ((Winv @ A @ U.T) * (U @ V).T).real  # d lambda_j / d k_i
        gk = wts @ dk
        gk = (gk - k * (k @ gk) / n) * np.sqrt(n) / nk
        # sum_j wts_j d lambda_j / d ch_l = sum_j wts_j Winv[j] A_l (KU V)[:, j]
        #   = N_l^T sum_j wts_j (BU Winv[j]^T) o (BU (KU V)[:, j])
        edge = ((BU @ Winv.T) * (BU @ (KU @ V))).real @ wts
        gch = N.T @ edge
        gc = (gch - ch * (ch @ gch)) / nc
        return -f, -np.concatenate([gk, gc])

    best: tuple[float, tuple[np.ndarray, np.ndarray] | None] = (-np.inf, None)
    for s in range(starts):
        c0 = c1 / np.linalg.norm(c1) + (0.5 * rng.standard_normal(d) / np.sqrt(d) if s else 0)
        k0 = rng.uniform(-1, 1, n) if s else np.ones(n)
        x = np.concatenate([k0, c0])
        for beta in (5.0, 50.0, 500.0):
            r = scipy.optimize.minimize(f_and_g, x, args=(beta,), jac=True, method="L-BFGS-B",
                                        options={"maxiter": maxiter})
            x = r.x
        k, c = normalise_gains(x[:n]), x[n:] / np.linalg.norm(x[n:])
        val = _gain_objective(fw.reduced(N @ c), U.T @ (k[:, None] * U))
        if val > best[0]:
            best = (val, (k, c))
    assert best[1] is not None
    return best[1]


def design_stress(fw: Framework, route: str = "auto", seed: int = 0) -> StressDesign:
    """Pick the route and design (w, K); raise FormationError with a diagnosis if neither works.

    route: "auto" (PSD when the framework is universally rigid, else gain), "psd" or "gain".
    """
    fw.check_structure()
    r = fw.n - fw.m - 1
    # s* > 0 certifies full stress rank, so the rank check (an SVD) is needed only without it
    sdp = conditioning_sdp(fw)
    psd = sdp.status == "optimal"
    if not psd and (fw.stress_basis.shape[1] == 0 or fw.stress_rank < r):
        raise no_stress_error(fw, "rank")
    if psd and route in ("auto", "psd"):
        w = sdp.weights / np.linalg.norm(sdp.weights)
        ev = nonzero_spectrum(fw, w, np.ones(fw.n)).real
        reason = (f"universally rigid: a positive semidefinite stress of full rank {r} exists; "
                  f"weights chosen for the best lambda_min/lambda_max of its non-zero spectrum")
        return StressDesign(w, np.ones(fw.n), "psd", reason, float(ev.min()), float(ev.max()),
                            None, sdp.iterations)
    best = None if psd else sphere_lambda_min(fw)
    if route == "psd":
        raise no_stress_error(fw, "psd", best)
    w, k, margin = gain_route(fw, seed)
    if margin <= 1e-6:
        raise no_stress_error(fw, "gain", best, margin)
    ev = nonzero_spectrum(fw, w, k)
    lam = f"best lambda_min = {best:.4g} < 0 for a unit stress" if best is not None else \
        "lambda_min <= 0 for every stress"
    why = (f"not universally rigid: no positive semidefinite stress ({lam}), but a stress of "
           f"full rank {r} exists (globally rigid): diagonal gains K make every non-zero "
           f"eigenvalue of K L positive" if not psd else "gain route requested")
    if not psd and fw.n <= 16:
        why += f"; {describe_fix(suggest_edges(fw))} for the PSD route (K = I)"
    return StressDesign(w, k, "gain", why, float(ev.real.min()), float(np.abs(ev).max()), best,
                        sdp.iterations)
