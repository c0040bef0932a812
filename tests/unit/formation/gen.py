"""Random generic frameworks and cached designs shared by the formation tests."""

from __future__ import annotations

from functools import cache
from itertools import combinations
from pathlib import Path

import numpy as np

from swarmctl.config.formation import FormationConfig, load_formation, parse_formation
from swarmctl.formation.design import FormationDesign, design_formation
from swarmctl.formation.framework import Framework

ROOT = Path(__file__).resolve().parents[3]
CONFIGS = ROOT / "configs"


def random_points(seed: int, n: int, m: int) -> np.ndarray:
    """Generic points: Gaussian, so no three collinear / four coplanar almost surely."""
    return np.random.default_rng(seed).standard_normal((n, m)) * 2.0


def complete_edges(n: int) -> list[tuple[int, int]]:
    return list(combinations(range(n), 2))


def random_framework(seed: int, n: int, m: int) -> Framework:
    """Complete graph on generic points: always universally rigid (U2 U2^T is a PSD stress)."""
    return Framework(random_points(seed, n, m), complete_edges(n))


def config_of(points: np.ndarray, edges, modes: dict | None = None,
              name: str = "random") -> FormationConfig:
    m = points.shape[1]
    data = {
        "name": name,
        "dimension": m,
        "reference": points.tolist(),
        "edges": [[i + 1, j + 1] for i, j in edges],
        "modes": modes or {"consensus": {"preset": "consensus", "rate": 0.3},
                           "spin": {"kappa": {"r" if m == 2 else "rz": 0.5, "t1": 0.2}},
                           "hold": {"preset": "hold"}},
    }
    return parse_formation(data, f"<{name}>")


@cache
def paper8() -> FormationDesign:
    return design_formation(load_formation(CONFIGS / "paper8.yaml"))


@cache
def zhao8() -> FormationDesign:
    return design_formation(load_formation(CONFIGS / "zhao8.yaml"))


@cache
def cage3d() -> FormationDesign:
    return design_formation(load_formation(CONFIGS / "cage3d.yaml"))
