"""`swarmctl run --fault K=V,...`: parsed into the emulator's fault fields, validated as the swarm
config validates vehicles.faults, layered on them and written into the run's emulator config."""

from __future__ import annotations

import json

import pytest

from swarmctl.commands.run import parse_faults, with_faults
from swarmctl.config import ConfigError
from swarmctl.launch import prepare
from tests.unit.formation.gen import octagon8


def test_fault_flags_name_the_emulators_fields():
    assert parse_faults("loss=0.2, latency=0.05,jitter=0.02") == {
        "loss_in": 0.2, "loss_out": 0.2, "latency": 0.05, "jitter": 0.02}
    assert parse_faults("loss_out=0.1,noise=0.5,wind=1:0:-0.5,die_at=30") == {
        "loss_out": 0.1, "position_noise": 0.5, "wind": [1.0, 0.0, -0.5], "die_at": 30.0}
    with pytest.raises(ConfigError, match="--fault: los: not a fault; did you mean `loss`"):
        parse_faults("los=0.2")
    with pytest.raises(ConfigError, match="--fault: latency: 'fast' is not a number"):
        parse_faults("latency=fast")


def test_fault_flags_layer_on_the_config_and_reach_the_emulator_config(tmp_path):
    (tmp_path / "f.yaml").write_text("name: f\n")
    (tmp_path / "m.yaml").write_text("phases:\n  - action: takeoff\n"
                                     "  - {mode: spin, until: {elapsed: 3}}\n  - action: land\n")
    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: faults\nformation: f.yaml\nmission: m.yaml\nscale: 4\n"
                   "vehicles: {faults: {latency: 0.05, wind: [1, 0, 0]}}\ncontrol: {h: 1.0}\n")
    plan = prepare(str(cfg), design=octagon8(), run_dir=tmp_path / "run")
    sim = json.loads(plan.layout.sim_config.read_text())
    assert sim["faults"]["latency"] == 0.05 and sim["faults"]["wind"] == [1.0, 0.0, 0.0]
    assert sim["params"] == {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 10.0, "FS_OPTIONS": 0}
    plan = with_faults(plan, parse_faults("loss=0.2"))
    sim = json.loads(plan.layout.sim_config.read_text())
    assert (sim["faults"]["loss_in"], sim["faults"]["loss_out"], sim["faults"]["latency"]) == (
        0.2, 0.2, 0.05)
    assert json.loads(plan.layout.run_json.read_text())["faults"]["loss_in"] == 0.2
    with pytest.raises(ConfigError, match=r"--fault: loss_in: must be <= 1, got 2"):
        with_faults(plan, parse_faults("loss=2"))
    from sim.config import build

    assert build(sim).vehicles[0].faults.loss_in == 0.2  # the emulator reads it


def test_a_bad_fault_in_the_swarm_config_names_the_file_and_field(tmp_path):
    from swarmctl.config.swarm import parse_swarm

    (tmp_path / "f.yaml").write_text("name: f\n")
    with pytest.raises(ConfigError, match=r"s.yaml: vehicles.faults.loss_in: must be <= 1"):
        parse_swarm({"name": "x", "formation": "f.yaml",
                     "vehicles": {"faults": {"loss_in": 1.5}}}, str(tmp_path / "s.yaml"))
