"""Random generic frameworks and cached designs shared by the unit tests."""

from __future__ import annotations

from functools import cache
from itertools import combinations
from pathlib import Path

import numpy as np

from swarmctl.config.formation import load_formation, parse_formation
from swarmctl.formation.design import FormationDesign, design_formation
from swarmctl.formation.document import Design
from swarmctl.formation.framework import Framework
from swarmctl.formation.spec import FormationConfig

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


# paper8's points (agent 1 first), joined to every neighbour within 2.3 units: universally rigid,
# so the PSD route designs it in about a second
OCTAGON = [[-1, 1], [0, 1], [1, 1], [2, 0], [1, -1], [0, -1], [-1, -1], [-2, 0]]
OCTAGON_EDGES = [(i, j) for i, j in combinations(range(8), 2)
                 if np.linalg.norm(np.subtract(OCTAGON[i], OCTAGON[j])) < 2.3]


@cache
def octagon8() -> Design:
    """A small real design for the processes' unit tests: modes `spin` (kappa r = 0.5) and
    `consensus` (the preset at rate 1)."""
    cfg = config_of(np.array(OCTAGON, float), OCTAGON_EDGES, name="octagon8",
                    modes={"spin": {"kappa": {"r": 0.5}},
                           "consensus": {"preset": "consensus"}})
    return design_formation(cfg).document


def ill_conditioned_yaml(dx: float = 1e-5) -> str:
    """A formation file whose sixth agent sits dx from where the framework stops being
    universally rigid (x = 1.4): the stress margin is ~2 dx, so the recommended h is ~0.4 / dx and
    the largest stable control period ~0.5 dx s (dx = 1e-5: margin 2e-5, h 2e4, 53 us)."""
    return (f"name: ill\ndimension: 2\n"
            f"reference: [[0, 0], [2, 0], [2, 2], [0, 2], [1, 0.3], [{1.4 - dx!r}, 1.4]]\n"
            "edges: [[1, 2], [1, 3], [1, 4], [1, 5], [1, 6], [2, 4], [2, 5], [3, 5], [3, 6], "
            "[4, 5], [4, 6]]\n"
            "modes:\n  consensus: {preset: consensus, rate: 0.2}\n  hold: {preset: hold}\n")


@cache
def ill_conditioned(dx: float = 1e-5) -> Design:
    import yaml

    return design_formation(parse_formation(yaml.safe_load(ill_conditioned_yaml(dx)),
                                            "ill.yaml")).document
