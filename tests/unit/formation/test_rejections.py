"""Frameworks no design can use are rejected with their specific diagnosis (message content)."""

from __future__ import annotations

import pytest

from swarmctl.config.formation import parse_formation
from swarmctl.formation import FormationError
from swarmctl.formation.design import design_formation
from tests.unit.formation.gen import CONFIGS


def _cfg(ref, edges):
    return parse_formation({"dimension": len(ref[0]), "reference": ref, "edges": edges,
                            "modes": {"hold": {"preset": "hold"}}}, "bad.yaml")


def _error(cfg, **kw) -> str:
    with pytest.raises(FormationError) as info:
        design_formation(cfg, **kw)
    msg = str(info.value)
    assert msg.startswith("bad.yaml: ") or msg.startswith(str(cfg.source))
    return msg


def test_too_few_agents() -> None:
    msg = _error(_cfg([[0, 0], [1, 0], [0, 1]], [[1, 2], [2, 3], [1, 3]]))
    assert "3 agents cannot hold an affine formation in 2D" in msg and "n >= m + 2 = 4" in msg


def test_shape_not_spanning() -> None:
    msg = _error(_cfg([[0, 0], [1, 0], [2, 0], [3, 0]],
                      [[1, 2], [2, 3], [3, 4], [1, 3], [2, 4], [1, 4]]))
    assert "does not span R^2" in msg and "line" in msg and "move some agents off it" in msg


def test_planar_shape_in_3d() -> None:
    ref = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1.3, 0], [0.4, 2, 0]]
    edges = [[i, j] for i in range(1, 6) for j in range(i + 1, 6)]
    assert "does not span R^3 (its points lie on a plane)" in _error(_cfg(ref, edges))


def test_agent_with_one_neighbour_direction() -> None:
    msg = _error(_cfg([[0, 0], [1, 0], [0, 1], [1, 1.2], [3, 0.3]],
                      [[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4], [4, 5]]))
    assert "agent 5 has only 1 independent neighbour direction(s) (neighbours: 4)" in msg
    assert "add an edge such as [2, 5]" in msg


def test_stress_rank_too_low_with_verified_fix() -> None:
    # two K4 bodies hinged at agent 4: every agent has 2 directions, but the stress rank is 2 < 4
    ref = [[0, 0], [1, 0.1], [0.2, 1], [1.3, 1.1], [2.1, 0.3], [2.4, 1.7], [1.6, 2.2]]
    edges = [[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4],
             [4, 5], [4, 6], [4, 7], [5, 6], [5, 7], [6, 7]]
    msg = _error(_cfg(ref, edges))
    assert "stress rank too low: the best stress has rank 2 < n - m - 1 = 4" in msg
    assert "make it universally rigid" in msg
    # the suggested edges really fix it
    import re

    added = [[int(a), int(b)] for a, b in re.findall(r"\[(\d+), (\d+)\]", msg.split("add ")[-1])]
    d = design_formation(_cfg(ref, edges + added))
    assert d.route == "psd"


def test_paper8_forced_psd_names_fixing_edges() -> None:
    from swarmctl.config.formation import load_formation

    cfg = load_formation(CONFIGS / "paper8.yaml")
    with pytest.raises(FormationError) as info:
        design_formation(cfg, route="psd")
    msg = str(info.value)
    assert "not universally rigid" in msg and "-0.273" in msg
    assert "add the edges [2, 3], [1, 8]" in msg


def test_layers_n20_is_routed_not_returned_with_extra_zeros() -> None:
    """A non-universally-rigid benchmark framework goes to the gain route (never a bad L)."""
    import numpy as np

    from swarmctl.config.formation import load_formation

    d = design_formation(load_formation(CONFIGS / "bench" / "layers_n20.yaml"))
    assert d.route == "gain" and d.stress.margin > 0
    ev = np.linalg.eigvals(d.KL)
    assert (np.abs(ev) < 1e-9 * np.abs(ev).max()).sum() == 3  # exactly m + 1 zeros
