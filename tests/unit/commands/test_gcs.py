"""`swarmctl gcs --design FILE` (swarmctl/commands/gcs.py): the design file is read as a typed
design document, and a bad one is refused with its path and field before anything starts."""

from __future__ import annotations

import json

import pytest

from swarmctl.cli import main
from tests.unit.formation.gen import zhao8


@pytest.fixture
def config(tmp_path):
    (tmp_path / "f.yaml").write_text("name: f\n")
    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: g\nformation: f.yaml\n")
    return str(cfg)


@pytest.mark.parametrize("text, words", [
    ("{not json", ["not a JSON design document", "swarmctl design FORMATION -o FILE"]),
    (None, ["cannot read the design"]),
    ("change-schema", ["schema: 'swarmctl.design/0' is not 'swarmctl.design/1'"]),
    ("drop-weights", ["stress.weights: missing"]),
])
def test_a_bad_design_file_is_refused_with_its_path(tmp_path, config, capsys, text, words):
    path = tmp_path / "design.json"
    doc = zhao8().to_json()
    if text == "change-schema":
        doc["schema"] = "swarmctl.design/0"
        path.write_text(json.dumps(doc))
    elif text == "drop-weights":
        del doc["stress"]["weights"]
        path.write_text(json.dumps(doc))
    elif text is not None:
        path.write_text(text)
    code = main(["gcs", config, "--run-dir", str(tmp_path / "run"), "--design", str(path),
                 "--mode", "form"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"swarmctl gcs: error: {path}: "), err
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "run").exists()
