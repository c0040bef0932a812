"""One agent's row of the design and the names of the basis its mu are written on.

Pure Python (no numpy): an agent process imports this and the control law only, and starts
quickly however many agents share the host.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarmctl.formation.errors import DesignError


def basis_names(m: int) -> list[str]:
    """Complete affine basis of R^m: translations t1..tm, then E11, E12, ..., Emm (row-major):
    ['t1', 't2', 'E11', 'E12', 'E21', 'E22'] for m = 2."""
    return [f"t{a + 1}" for a in range(m)] + [
        f"E{a + 1}{b + 1}" for a in range(m) for b in range(m)]


@dataclass(frozen=True)
class AgentRow:
    """Agent i's row of the design: id, gain k_i, neighbours j, w_ij and mu^c_ij (basis order)."""

    id: int
    k: float
    neighbours: tuple[int, ...]
    weights: tuple[float, ...]
    mu: tuple[tuple[float, ...], ...]  # mu[c][j]: basis motion c (basis_names order), neighbour j

    @property
    def dimension(self) -> int:
        m = 1
        while len(basis_names(m)) < len(self.mu):
            m += 1
        return m

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], dimension: int, where: str = "row") -> AgentRow:
        """Validate one entry of the design's ``agents`` list (docs/design-json.md)."""
        if not isinstance(raw, Mapping):
            raise DesignError(f"{where} must be an object (an entry of the design's 'agents')")
        for name in ("id", "k", "neighbours", "weights", "mu"):
            if name not in raw:
                raise DesignError(f"{where}.{name} is missing; copy the row from `swarmctl design "
                                  "--json` (its 'agents' list)")
        aid = raw["id"]
        if not isinstance(aid, int) or isinstance(aid, bool) or not 1 <= aid <= 65535:
            raise DesignError(f"{where}.id {aid!r} must be an integer in 1..65535")
        where = f"{where} (agent {aid})"
        k = _finite(raw["k"], f"{where}.k")
        if k == 0.0:
            raise DesignError(f"{where}.k is 0: a zero gain removes the agent from the formation")
        neigh = raw["neighbours"]
        if not isinstance(neigh, list) or not neigh or not all(
            isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= 65535 for j in neigh
        ):
            raise DesignError(f"{where}.neighbours must be a non-empty list of agent ids")
        if len(set(neigh)) != len(neigh) or aid in neigh:
            raise DesignError(f"{where}.neighbours {neigh} repeats an id or contains the agent")
        n = len(neigh)
        weights = _vector(raw["weights"], n, f"{where}.weights")
        mu_raw = raw["mu"]
        names = basis_names(dimension)
        if not isinstance(mu_raw, Mapping):
            raise DesignError(f"{where}.mu must map basis motions {', '.join(names)} to lists")
        missing = [c for c in names if c not in mu_raw]
        extra = [c for c in mu_raw if c not in names]
        if missing or extra:
            raise DesignError(
                f"{where}.mu: missing {missing} / unexpected {extra}; a {dimension}D row needs "
                f"exactly {', '.join(names)}"
            )
        mu = tuple(_vector(mu_raw[c], n, f"{where}.mu.{c}") for c in names)
        return cls(aid, k, tuple(neigh), weights, mu)

    def to_dict(self) -> dict[str, Any]:
        names = basis_names(self.dimension)
        return {
            "id": self.id,
            "k": self.k,
            "neighbours": list(self.neighbours),
            "weights": list(self.weights),
            "mu": {c: list(v) for c, v in zip(names, self.mu, strict=True)},
        }


def _finite(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DesignError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _vector(value: object, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise DesignError(f"{where} must be a list of {n} numbers (one per neighbour)")
    return tuple(_finite(v, f"{where}[{j}]") for j, v in enumerate(value))
