"""The design the e2e swarm flies: E1's design of configs/paper8.yaml when it exists, otherwise a
stand-in built from the formation layers (framework, stress, mu) for the same 8 points with the
neighbours within 2.3 units (universally rigid, PSD route). Same document schema either way."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PAPER8 = ROOT / "configs" / "paper8.yaml"


def e1_available() -> bool:
    try:
        import swarmctl.formation.design  # noqa: F401
    except ImportError:
        return False
    return PAPER8.is_file()


def stand_in_design() -> dict:
    from swarmctl.formation.framework import Framework
    from swarmctl.formation.motion import basis_names, design_basis_mu, preset_field
    from swarmctl.formation.stress import design_stress

    ref = np.array([[-1, 1], [0, 1], [1, 1], [2, 0], [1, -1], [0, -1], [-1, -1], [-2, 0]], float)
    n = len(ref)
    edges = [(i, j) for i in range(n) for j in range(i + 1, n)
             if np.linalg.norm(ref[i] - ref[j]) < 2.3]
    fw = Framework(ref, tuple(edges))
    sd = design_stress(fw)
    mu = design_basis_mu(fw)
    names = basis_names(2)
    agents = []
    for i in range(n):
        nb = list(fw.neighbours[i])
        idx = [k for k, (a, _) in enumerate(mu.directed) if a == i]
        agents.append({
            "id": i + 1, "k": float(sd.gains[i]), "neighbours": [j + 1 for j in nb],
            "weights": [float(sd.weights[fw.edge_index[(min(i, j), max(i, j))]]) for j in nb],
            "mu": {nm: [float(mu.values[c, k]) for k in idx] for c, nm in enumerate(names)},
            "mu_residual": float(mu.residual[i])})
    c = ref - ref.mean(0)
    modes = {}
    for name, params in {"consensus": {}, "escort": {"agent": 2}, "coverage": {}}.items():
        f = preset_field(name, c, **params)
        modes[name] = {"T": f.T.tolist(), "t": f.t.tolist(), "kind": "preset"}
    return {"schema": "swarmctl.design/1", "formation": "standin8", "dimension": 2, "n": n,
            "reference": ref.tolist(), "centroid": ref.mean(0).tolist(),
            "edges": [[i + 1, j + 1] for i, j in edges],
            "stress": {"route": sd.route, "weights": sd.weights.tolist(),
                       "gains": sd.gains.tolist(), "margin": sd.margin,
                       "lambda_max": sd.lambda_max},
            "basis": names, "modes": modes, "gain": {"h": 2.0, "per_mode": {}},
            "agents": agents}
