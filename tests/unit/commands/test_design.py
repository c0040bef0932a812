"""`swarmctl design` (swarmctl/commands/design.py): the report, the JSON document, and the warning
for a design whose largest stable control period is shorter than the control period."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarmctl.cli import main
from tests.unit.formation.gen import ill_conditioned_yaml

ROOT = Path(__file__).resolve().parents[3]


def test_cli_design_report(capsys) -> None:
    assert main(["design", str(ROOT / "configs" / "zhao8.yaml")]) == 0
    out = capsys.readouterr().out
    assert "stress route: psd" in out and "universally rigid" in out
    assert "recommended h =" in out and "coverage" in out and "(-0.5, 0.5)" in out


def test_cli_design_json_matches_the_documented_schema(capsys) -> None:
    assert main(["design", str(ROOT / "configs" / "zhao8.yaml"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "swarmctl.design/1" and doc["n"] == 8 and doc["dimension"] == 2
    for key in ("formation", "source", "reference", "centroid", "edges", "stress", "basis",
                "motions", "modes", "gain", "control_period_max", "agents"):
        assert key in doc
    assert doc["basis"] == ["t1", "t2", "E11", "E12", "E21", "E22"]
    assert doc["stress"]["route"] == "psd" and len(doc["stress"]["weights"]) == 15
    assert doc["edges"][0] == [1, 2]
    for mode in doc["modes"].values():
        assert set(mode) >= {"T", "t", "kind", "description"}
    pm = doc["gain"]["per_mode"]["coverage"]
    assert pm["fixed_point"] == pytest.approx([-0.5, 0.5])
    assert set(pm) >= {"h_critical", "theorem_bound", "off_shape_abscissa",
                       "on_shape_eigenvalues", "max_period"}
    # an agent's row is enough to rebuild its control law: check u = A p row by row
    P = np.array(doc["reference"], float) * 1.3 + 0.2
    T = np.array(doc["modes"]["escort"]["T"])
    t = np.array(doc["modes"]["escort"]["t"])
    coords = np.concatenate([t, T.reshape(-1)])
    h = doc["gain"]["h"]
    u = np.zeros_like(P)
    for row in doc["agents"]:
        i = row["id"] - 1
        for q, j1 in enumerate(row["neighbours"]):
            z = P[i] - P[j1 - 1]
            mu = sum(c * row["mu"][b][q] for c, b in zip(coords, doc["basis"], strict=True))
            u[i] += -h * row["k"] * row["weights"][q] * z + mu * z
        assert row["mu_residual"] < 1e-12
    # P is an affine image of p*, so u is the escort field mapped by the same A (Lemma 1)
    ref = np.array(doc["reference"], float) - np.array(doc["centroid"])
    assert np.allclose(u, 1.3 * (ref @ T.T + t), atol=1e-9)


def test_cli_paper8_json_takes_the_gain_route(capsys) -> None:
    assert main(["design", str(ROOT / "configs" / "paper8.yaml"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["stress"]["route"] == "gain"
    assert any(k < 0 for k in doc["stress"]["gains"])
    assert doc["stress"]["margin"] == pytest.approx(0.35, abs=0.03)


def _ill(tmp_path: Path, dx: float) -> str:
    path = tmp_path / "ill.yaml"
    path.write_text(ill_conditioned_yaml(dx))
    return str(path)


def test_a_microsecond_period_limit_is_warned_about_with_the_numbers_and_the_fix(tmp_path,
                                                                                 capsys):
    """margin ~2e-5, h ~2e4, largest stable period ~53 us: only a better stress fixes it."""
    path = _ill(tmp_path, 1e-5)
    assert main(["design", path, "--json"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)  # stdout stays the document; the warning is on stderr
    assert doc["control_period_max"] < 1e-4 and doc["stress"]["margin"] < 1e-4
    assert err.startswith(f"swarmctl design: warning: {path}: at a control rate of 50 Hz, the "
                          "largest stable control period is ")
    assert f"{doc['control_period_max'] * 1e6:.3g} µs" in err
    assert f"at h = {doc['gain']['h']:.3g}" in err
    assert "shorter than the control period 20 ms" in err
    assert "a faster control rate is no fix" in err and "slower modes are no fix" in err
    assert "a lower h is no fix" in err
    assert f"more edges or a better-conditioned reference shape: the stress margin is " \
           f"{doc['stress']['margin']:.3g}" in err
    assert main(["design", path]) == 0  # the report gets the same warning
    assert "warning: " in capsys.readouterr().err


def test_a_millisecond_period_limit_names_the_rate_that_flies_it(tmp_path, capsys):
    path = _ill(tmp_path, 1e-3)  # limit ~5 ms
    assert main(["design", path]) == 0
    err = capsys.readouterr().err
    need = int(err.split("raise control.rate_hz to at least ")[1].split(" Hz")[0])
    assert 150 < need < 400
    assert main(["design", path, "--rate", str(need)]) == 0
    assert capsys.readouterr().err == ""  # at that rate: no warning


def test_a_design_that_flies_at_the_rate_gets_no_warning(capsys):
    assert main(["design", str(ROOT / "configs" / "zhao8.yaml"), "--rate", "50"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["design", str(ROOT / "configs" / "zhao8.yaml"), "--rate", "0"]) == 2
    assert "--rate 0 must be > 0 Hz" in capsys.readouterr().err
