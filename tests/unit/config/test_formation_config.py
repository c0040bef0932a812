"""Formation YAML validation: specific messages, also through the CLI (the `swarmctl design` command
itself: tests/unit/commands/test_design.py)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from swarmctl.cli import main
from swarmctl.config import ConfigError
from swarmctl.config.formation import load_formation

ROOT = Path(__file__).resolve().parents[3]
GOOD = """\
dimension: 2
reference: [[0, 0], [1, 0], [0, 1], [1, 1.2], [0.4, 2]]
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [2, 4], [2, 5], [3, 4], [3, 5], [4, 5]]
modes:
  spin: {kappa: {r: 0.5}}
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "f.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def _msg(tmp_path: Path, text: str) -> str:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_formation(path)
    msg = str(info.value)
    assert msg.startswith(str(path))
    return msg


def test_shipped_configs_load() -> None:
    for name in ("paper8", "zhao8", "cage3d", "swarm30"):
        cfg = load_formation(ROOT / "configs" / f"{name}.yaml")
        assert cfg.name == name and cfg.reference.shape[1] == cfg.dimension
    p8 = load_formation(ROOT / "configs" / "paper8.yaml")
    assert len(p8.edges) == 15 and p8.edges[0] == (0, 1) and p8.edges[-1] == (4, 7)
    assert {"aff1", "aff2", "aff3", "aff4", "escort", "coverage", "consensus"} <= set(p8.modes)
    assert p8.modes["aff1"].kind == "kappa" and dict(p8.modes["aff1"].params) == {"s": -1,
                                                                                  "r": -1}
    big = load_formation(ROOT / "configs" / "swarm30.yaml")
    assert big.n >= 20
    c3 = load_formation(ROOT / "configs" / "cage3d.yaml")
    assert c3.n >= 6 and {"rx", "ry", "rz"} <= {k for m in c3.modes.values()
                                                for k in m.params}


@pytest.mark.parametrize("change, expected", [
    (("dimension: 2", "dimension: 4"), "dimension: must be 2 or 3, got 4"),
    (("dimension: 2", "dimension: two"), "dimension: expected a whole number, got the text 'two'"),
    (("[1, 1.2]", "[1, 1.2, 3]"), "reference[3] (agent 4): has 3 coordinates but dimension is 2"),
    (("[0.4, 2]", "[0.4, x]"), "reference[4] (agent 5)[1]: expected a number, got the text 'x'"),
    (("[4, 5]]", "[4, 5], [5, 4]]"), "edges[10]: duplicate edge [5, 4] (same as edges[9])"),
    (("[4, 5]]", "[4, 4]]"), "edges[9]: self edge [4, 4]"),
    (("[4, 5]]", "[4, 6]]"), "edges[9]: agent 6 is out of range; agents are numbered 1..5"),
    (("[4, 5]]", "[4, 5, 1]]"), "edges[9]: an edge joins 2 agents, got 3 numbers"),
    (("{r: 0.5}", "{rot: 0.5}"), "modes.spin.kappa.rot: unknown motion in 2D"),
    (("{r: 0.5}", "{r: fast}"), "modes.spin.kappa.r: expected a number"),
    (("{kappa: {r: 0.5}}", "{preset: orbit}"), "modes.spin.preset: unknown value 'orbit'"),
    (("{kappa: {r: 0.5}}", "{preset: escort}"), "modes.spin.agent: missing; add `agent: k`"),
    (("{kappa: {r: 0.5}}", "{preset: escort, agent: 7}"), "modes.spin.agent: 7 is out of range"),
    (("{kappa: {r: 0.5}}", "{preset: travel, speed: 1, heading: 3}"),
     "modes.spin.heading: unknown field"),
    (("{kappa: {r: 0.5}}", "{preset: travel, direction: [0, 0]}"),
     "modes.spin.direction: is the zero vector"),
    (("{kappa: {r: 0.5}}", "{kappa: {r: 1}, preset: hold}"),
     "modes.spin: a mode needs exactly one of kappa, field, preset (got kappa and preset)"),
    (("{kappa: {r: 0.5}}", "{field: {T: [[0, 1]], t: [0, 0]}}"),
     "modes.spin.field.T: expected 2 entries, got 1"),
    (("modes:", "mode:"), "mode: unknown field; did you mean `modes`?"),
])
def test_bad_files_give_specific_messages(tmp_path, change, expected) -> None:
    old, new = change
    assert old in GOOD
    assert expected in _msg(tmp_path, GOOD.replace(old, new, 1))


def test_disconnected_graph(tmp_path) -> None:
    text = GOOD.replace("edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [2, 4], [2, 5], [3, 4], "
                        "[3, 5], [4, 5]]", "edges: [[1, 2], [1, 3], [2, 3], [4, 5]]")
    msg = _msg(tmp_path, text)
    assert "edges: the graph is disconnected: components {1, 2, 3}; {4, 5}" in msg
    assert "add an edge joining them" in msg


def test_missing_file_empty_file_and_bad_yaml(tmp_path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_formation(tmp_path / "nope.yaml")
    assert "the file is empty" in _msg(tmp_path, "")
    assert "invalid YAML" in _msg(tmp_path, "dimension: [2\nreference: 1\n")
    assert "modes: missing; add `modes:`" in _msg(tmp_path, GOOD.split("modes:")[0])


def test_field_and_scale(tmp_path) -> None:
    cfg = load_formation(_write(tmp_path, GOOD.replace(
        "{kappa: {r: 0.5}}", "{field: {T: [[0, 1], [0, 0]], t: [1, 0]}, scale: 0.5}")))
    spec = cfg.modes["spin"]
    assert spec.kind == "field" and spec.scale == 0.5 and spec.params["T"] == ((0, 1), (0, 0))


def test_cli_prints_config_errors_without_traceback(tmp_path, capsys) -> None:
    path = _write(tmp_path, GOOD.replace("[4, 5]]", "[4, 4]]"))
    assert main(["design", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"swarmctl design: error: {path}: edges[9]: self edge [4, 4]" in err
    assert "Traceback" not in err


def test_design_on_a_swarm_config_names_its_formation_file(capsys) -> None:
    assert main(["design", str(ROOT / "configs" / "demo8.yaml")]) == 2
    err = capsys.readouterr().err
    assert "this is a swarm config, not a formation file" in err
    assert str(ROOT / "configs" / "paper8.yaml") in err and "Traceback" not in err


def test_cli_prints_formation_errors_without_traceback(tmp_path, capsys) -> None:
    path = _write(tmp_path, GOOD.replace("[[0, 0], [1, 0], [0, 1], [1, 1.2], [0.4, 2]]",
                                         "[[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]"))
    assert main(["design", str(path)]) == 2
    err = capsys.readouterr().err
    assert "does not span R^2" in err and "Traceback" not in err
