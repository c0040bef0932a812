"""Diagnoses for frameworks without a usable stress, and edges that would fix them.

A suggestion is verified, never guessed: an edge set is offered only if the augmented framework
has a positive definite reduced stress (the PSD route's SDP: universally rigid).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import scipy.spatial

from swarmctl.formation.errors import FormationError
from swarmctl.formation.framework import Framework
from swarmctl.formation.lmi import conditioning_sdp


def _universally_rigid(fw: Framework) -> bool:
    fw.check_structure()
    return conditioning_sdp(fw).status == "optimal"  # s* > 0 implies full stress rank


def missing_edges_by_length(fw: Framework) -> list[tuple[int, int]]:
    p = fw.centred
    have = set(fw.edge_index)
    cand = [(i, j) for i in range(fw.n) for j in range(i + 1, fw.n) if (i, j) not in have]
    cand.sort(key=lambda e: float(np.linalg.norm(p[e[0]] - p[e[1]])))
    return cand


def _delaunay_knn(fw: Framework, k: int) -> list[tuple[int, int]]:
    """Missing edges of the Delaunay triangulation of p* plus its k nearest neighbours."""
    p = fw.centred
    out: set[tuple[int, int]] = set()
    try:
        for s in scipy.spatial.Delaunay(p).simplices:
            for a in range(len(s)):
                for b in range(a + 1, len(s)):
                    out.add((int(min(s[a], s[b])), int(max(s[a], s[b]))))
    except (scipy.spatial.QhullError, ValueError):
        pass
    if k:
        _, idx = scipy.spatial.cKDTree(p).query(p, min(k + 1, fw.n))
        for i in range(fw.n):
            for j in idx[i, 1:]:
                out.add((min(i, int(j)), max(i, int(j))))
    have = set(fw.edge_index)
    return sorted(e for e in out if e not in have)


def suggest_edges(fw: Framework, max_single: int = 40) -> list[list[tuple[int, int]]]:
    """Edge sets whose addition makes the framework universally rigid (verified), best first.

    Small frameworks (n <= 30): single edges (shortest first), then pairs (n <= 16). Otherwise,
    or if none works: the missing edges of Delaunay(p*), then Delaunay + k nearest neighbours.
    """
    cand = missing_edges_by_length(fw)
    if fw.n <= 30:
        singles: list[list[tuple[int, int]]] = []
        for e in cand[:max_single]:
            try:
                if _universally_rigid(Framework(fw.reference, fw.edges + (e,))):
                    singles.append([e])
            except FormationError:
                continue
            if len(singles) >= 5:
                break
        if singles:
            return singles
    if fw.n <= 16:  # small frameworks: the first working pair among the shortest candidates
        for pair in combinations(cand[:12], 2):
            try:
                if _universally_rigid(Framework(fw.reference, fw.edges + pair)):
                    return [list(pair)]
            except FormationError:
                continue
    for k in (0, 2 * fw.m, 4 * fw.m):
        added = _delaunay_knn(fw, k)
        if not added:
            continue
        try:
            if _universally_rigid(Framework(fw.reference, fw.edges + tuple(added))):
                return [added]
        except FormationError:
            continue
    return []


def _fmt(edges: list[tuple[int, int]]) -> str:
    return ", ".join(f"[{i + 1}, {j + 1}]" for i, j in edges)


def no_stress_error(fw: Framework, kind: str, t1: float | None = None,
                    margin: float | None = None) -> FormationError:
    """The FormationError for: 'rank' (stress rank too low), 'psd' (PSD route requested but not
    universally rigid) or 'gain' (gain route found no positive margin)."""
    r = fw.n - fw.m - 1
    if kind == "rank":
        what = (f"stress rank too low: the best stress has rank {fw.stress_rank} < n - m - 1 = {r}"
                f" (stress space of dimension {fw.stress_basis.shape[1]}), so the graph does not "
                f"fix the shape up to an affine map (not globally rigid; a Laplacian would have "
                f"extra zero eigenvalues)")
    elif kind == "psd":
        lam = f" (best lambda_min = {t1:.4g} < 0 for a unit stress)" if t1 is not None else ""
        what = (f"not universally rigid: no positive semidefinite stress exists{lam}; use "
                f"route 'auto' to try diagonal gains")
    else:
        what = (f"not universally rigid, and no diagonal gains found that make K L stable "
                f"(best margin {margin:.3g} <= 0)")
    try:
        sets = suggest_edges(fw) if fw.n <= 120 else []
    except FormationError:
        sets = []
    return FormationError(f"{what}; {describe_fix(sets)}")


def describe_fix(sets: list[list[tuple[int, int]]]) -> str:
    """Text for the result of suggest_edges (1-based edges)."""
    if sets and len(sets[0]) == 1:
        return ("add one of the edges " + ", ".join(_fmt(s) for s in sets) +
                " (each makes it universally rigid)")
    if sets and len(sets[0]) > 12:
        return (f"add the {len(sets[0])} missing edges of a Delaunay triangulation (+ nearest "
                f"neighbours) of p*, e.g. {_fmt(sets[0][:8])}, ... (together they make it "
                f"universally rigid)")
    if sets:
        return f"add the edges {_fmt(sets[0])} (together they make it universally rigid)"
    return "add edges (e.g. a Delaunay triangulation of p* plus nearest neighbours)"
