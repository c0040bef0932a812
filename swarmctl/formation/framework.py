"""A framework (G, p*): reference shape p* (n x m) and undirected edges, with the linear algebra
every other module needs and the structural diagnoses of paper-notes §2.

Notation (paper-notes): ordered edge k = (head, tail) as written; incidence B (n x |Z|) with +1 at
the tail and -1 at the head; L(w) = B diag(w) B^T; P̄ = [p* 1]; the equilibrium condition
L P̄ = 0 is linear in w (E w = 0) and its solutions w = N c form the stress space; U2 is an
orthonormal basis of ker P̄^T, so every stress satisfies L = U2 (U2^T L U2) U2^T.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg

from swarmctl.formation.errors import FormationError
from swarmctl.formation.shape import formation_size

TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Framework:
    """Reference shape `reference` (n, m) as written and 0-based undirected `edges`."""

    reference: np.ndarray
    edges: tuple[tuple[int, int], ...]

    def __post_init__(self) -> None:
        ref = np.array(self.reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] not in (2, 3):
            raise FormationError(f"reference must be n x 2 or n x 3, got shape {ref.shape}")
        ref.setflags(write=False)
        object.__setattr__(self, "reference", ref)
        edges = tuple((int(i), int(j)) for i, j in self.edges)
        for i, j in edges:
            if not (0 <= i < ref.shape[0] and 0 <= j < ref.shape[0]) or i == j:
                raise FormationError(f"edge ({i + 1}, {j + 1}) is not between two agents 1..n")
        object.__setattr__(self, "edges", edges)

    # --- sizes and basic matrices -------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.reference.shape[0]

    @property
    def m(self) -> int:
        return self.reference.shape[1]

    @cached_property
    def centroid(self) -> np.ndarray:
        return self.reference.mean(axis=0)

    @cached_property
    def centred(self) -> np.ndarray:
        """p* in the body frame O_b at its centroid (the frame motions are defined in)."""
        return self.reference - self.centroid

    @cached_property
    def heads(self) -> np.ndarray:
        return np.array([i for i, _ in self.edges], dtype=int)

    @cached_property
    def tails(self) -> np.ndarray:
        return np.array([j for _, j in self.edges], dtype=int)

    @cached_property
    def incidence(self) -> np.ndarray:
        """B (n x |Z|): +1 at the tail, -1 at the head of each ordered edge."""
        B = np.zeros((self.n, len(self.edges)))
        k = np.arange(len(self.edges))
        B[self.heads, k] = -1.0
        B[self.tails, k] = 1.0
        return B

    def laplacian(self, w: np.ndarray) -> np.ndarray:
        """L = B diag(w) B^T: L_ij = -w_ij, L_ii = sum_j w_ij."""
        L = np.zeros((self.n, self.n))
        h, t = self.heads, self.tails
        np.add.at(L, (h, t), -w)
        np.add.at(L, (t, h), -w)
        np.add.at(L, (h, h), w)
        np.add.at(L, (t, t), w)
        return L

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Sorted 0-based neighbour lists (the order of `agents[].neighbours` in the JSON)."""
        nb: list[set[int]] = [set() for _ in range(self.n)]
        for i, j in self.edges:
            nb[i].add(j)
            nb[j].add(i)
        return tuple(tuple(sorted(s)) for s in nb)

    @cached_property
    def edge_index(self) -> dict[tuple[int, int], int]:
        """(i, j) and (j, i) -> position of that undirected edge in `edges`."""
        out: dict[tuple[int, int], int] = {}
        for k, (i, j) in enumerate(self.edges):
            out[(i, j)] = k
            out[(j, i)] = k
        return out

    @cached_property
    def pbar(self) -> np.ndarray:
        """P̄ = [p* 1] (n x (m+1)), with p* centred (same span as uncentred)."""
        return np.hstack([self.centred, np.ones((self.n, 1))])

    @cached_property
    def affine_rank(self) -> int:
        return int(np.linalg.matrix_rank(self.pbar, tol=TOL * max(1.0, self.size)))

    @cached_property
    def size(self) -> float:
        """RMS distance of the agents to the centroid (the formation's length scale)."""
        return float(formation_size(self.reference))

    @cached_property
    def u_perp(self) -> np.ndarray:
        """U2 (n x (n-m-1)): orthonormal basis of the complement of span[p*, 1] (off-shape)."""
        q, _ = np.linalg.qr(self.pbar, mode="complete")
        return q[:, self.m + 1 :]

    @cached_property
    def u_par(self) -> np.ndarray:
        """U1 (n x (m+1)): orthonormal basis of span[p*, 1] (the shape set S, per coordinate)."""
        q, _ = np.linalg.qr(self.pbar, mode="reduced")
        return q

    @cached_property
    def equilibrium_matrix(self) -> np.ndarray:
        """E (nm x |Z|) with E w = 0  <=>  sum_j w_ij (p_i* - p_j*) = 0 for every agent i."""
        m, p = self.m, self.centred
        E = np.zeros((self.n * m, len(self.edges)))
        for k, (i, j) in enumerate(self.edges):
            d = p[i] - p[j]
            E[i * m : (i + 1) * m, k] = d
            E[j * m : (j + 1) * m, k] = -d
        return E

    @cached_property
    def stress_basis(self) -> np.ndarray:
        """N (|Z| x d): orthonormal basis of the stress space {w : L(w) P̄ = 0}."""
        if not self.edges:
            return np.zeros((0, 0))
        E = self.equilibrium_matrix / max(self.size, TOL)
        return scipy.linalg.null_space(E, rcond=1e-10)

    def reduced(self, w: np.ndarray) -> np.ndarray:
        """U2^T L(w) U2: the non-zero part of a stress matrix ((n-m-1) square)."""
        U = self.u_perp
        return U.T @ self.laplacian(w) @ U

    @cached_property
    def reduced_basis(self) -> np.ndarray:
        """A_k = U2^T L(N_k) U2 stacked, shape (d, r, r)."""
        N = self.stress_basis
        return np.stack([self.reduced(N[:, k]) for k in range(N.shape[1])]) if N.size else \
            np.zeros((0, self.n - self.m - 1, self.n - self.m - 1))

    # --- diagnoses -----------------------------------------------------------------------------
    def components(self) -> list[list[int]]:
        seen = [False] * self.n
        comps = []
        for s in range(self.n):
            if seen[s]:
                continue
            stack, comp = [s], []
            seen[s] = True
            while stack:
                i = stack.pop()
                comp.append(i)
                for j in self.neighbours[i]:
                    if not seen[j]:
                        seen[j] = True
                        stack.append(j)
            comps.append(sorted(comp))
        return comps

    def direction_rank(self, i: int) -> int:
        """Number of linearly independent relative positions z_ij* = p_i* - p_j* of agent i."""
        nb = self.neighbours[i]
        if not nb:
            return 0
        Z = self.centred[i] - self.centred[list(nb)]
        return int(np.linalg.matrix_rank(Z, tol=TOL * max(1.0, self.size)))

    def direction_deficits(self) -> list[int]:
        """Agents with fewer than m independent neighbour directions (mu and stress both fail)."""
        return [i for i in range(self.n) if self.direction_rank(i) < self.m]

    def suggest_direction_edges(self, i: int, count: int = 3) -> list[tuple[int, int]]:
        """Nearest non-neighbours of agent i whose direction adds to i's neighbour directions."""
        p = self.centred
        nb = list(self.neighbours[i])
        base = p[i] - p[nb] if nb else np.zeros((0, self.m))
        r0 = self.direction_rank(i)
        order = np.argsort(np.linalg.norm(p - p[i], axis=1))
        out = []
        for j in order:
            j = int(j)
            if j == i or j in nb:
                continue
            Z = np.vstack([base, p[i] - p[j]])
            if np.linalg.matrix_rank(Z, tol=TOL * max(1.0, self.size)) > r0:
                out.append((min(i, j), max(i, j)))
                if len(out) >= count:
                    break
        return out

    def check_structure(self) -> None:
        """Raise FormationError for a framework no stress design can work on (notes §2)."""
        n, m = self.n, self.m
        if n < m + 2:
            raise FormationError(
                f"{n} agents cannot hold an affine formation in {m}D: it needs n >= m + 2 = "
                f"{m + 2} agents; add agents to the reference shape")
        if self.affine_rank < m + 1:
            raise FormationError(
                f"the reference shape does not span R^{m} (its points lie on a "
                f"{'line' if self.affine_rank <= 2 else 'plane'}): rank [p* 1] = "
                f"{self.affine_rank} < {m + 1}; move some agents off it")
        comps = self.components()
        if len(comps) > 1:
            parts = "; ".join("{" + ", ".join(str(i + 1) for i in c) + "}" for c in comps)
            a, b = comps[0][0], comps[1][0]
            raise FormationError(
                f"the graph is disconnected: components {parts}; add an edge between them, "
                f"e.g. [{a + 1}, {b + 1}]")
        bad = self.direction_deficits()
        if bad:
            i = bad[0]
            nb = ", ".join(str(j + 1) for j in self.neighbours[i]) or "none"
            sug = ", ".join(f"[{a + 1}, {b + 1}]" for a, b in self.suggest_direction_edges(i))
            more = f" (also agents {', '.join(str(k + 1) for k in bad[1:])})" if bad[1:] else ""
            raise FormationError(
                f"agent {i + 1} has only {self.direction_rank(i)} independent neighbour "
                f"direction(s) (neighbours: {nb}), it needs {m}{more}; add an edge such as {sug}")

    @cached_property
    def stress_rank(self) -> int:
        """Largest rank of U2^T L U2 over the stress space (a random combination attains it)."""
        N = self.stress_basis
        if N.shape[1] == 0:
            return 0
        rng = np.random.default_rng(12345)
        best = 0
        for _ in range(2):
            M = self.reduced(N @ rng.standard_normal(N.shape[1]))
            s = np.linalg.svd(M, compute_uv=False)
            best = max(best, int((s > 1e-8 * max(s.max(), TOL)).sum()))
        return best


def edges_1based(framework: Framework) -> list[list[int]]:
    return [[i + 1, j + 1] for i, j in framework.edges]
