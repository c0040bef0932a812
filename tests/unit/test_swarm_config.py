"""Swarm config and mission validation: every refusal names the file, the field and the fix."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from swarmctl.config import ConfigError
from swarmctl.config.swarm import load_mission, load_swarm, parse_mission, parse_swarm

ROOT = Path(__file__).resolve().parents[2]

GOOD_MISSION = {
    "phases": [
        {"action": "takeoff"},
        {"mode": "form", "until": {"converged": 0.02}, "timeout": 30},
        {"mode": "escort", "params": {"agent": 2, "omega": 0.2}, "until": {"elapsed": 5}},
        {"action": "hold", "until": {"elapsed": 2}},
        {"action": "land"},
    ]
}


def _swarm(tmp_path: Path, **over) -> dict:
    (tmp_path / "f.yaml").write_text("name: f\n")
    data = {"name": "s1", "formation": "f.yaml"}
    data.update(over)
    return data


def _err(fn, *a) -> str:
    with pytest.raises(ConfigError) as info:
        fn(*a)
    return str(info.value)


def test_shipped_configs_validate():
    cfg = load_swarm(ROOT / "configs" / "demo8.yaml")
    assert cfg.name == "demo8" and cfg.control.rate_hz == 50
    assert cfg.mission == (ROOT / "configs" / "missions" / "demo.yaml").resolve()
    m = load_mission(cfg.mission)
    assert [p.action for p in m.phases][0] == "takeoff" and m.phases[-1].action == "land"
    assert m.on_agent_lost == "hold"
    for path in (ROOT / "configs" / "missions").glob("*.yaml"):
        load_mission(path)


def test_minimal_swarm_gets_defaults(tmp_path):
    src = str(tmp_path / "s.yaml")
    cfg = parse_swarm(_swarm(tmp_path), src)
    assert cfg.formation == (tmp_path / "f.yaml").resolve()
    assert cfg.vehicles.flavour == "ardupilot" and cfg.bus.mode == "peer"
    assert cfg.control.h is None and cfg.mission is None


@pytest.mark.parametrize(
    "over, words",
    [
        ({"name": "bad name"}, ["s.yaml", "name", "letters, digits"]),
        ({"formation": "missing.yaml"}, ["formation", "not found", "relative to"]),
        ({"scale": -1}, ["scale", "must be > 0"]),
        ({"kappa": "fast"}, ["kappa", "expected a number"]),
        ({"vehicles": {"flavour": "inav"}}, ["vehicles.flavour", "unknown value",
                                             "ardupilot, px4"]),
        ({"vehicles": {"speed_limit": 0}}, ["vehicles.speed_limit", "> 0"]),
        ({"vehicles": {"sped_limit": 2}}, ["vehicles.sped_limit", "unknown field",
                                           "did you mean `speed_limit`"]),
        ({"vehicles": {"scatter": {"radius": 500}}}, ["scatter.radius", "outside the geofence"]),
        ({"control": {"rate_hz": 50, "stale_after": 0.04}}, ["control.stale_after",
                                                             "3 control periods"]),
        ({"control": {"activation_margin": 0.01}}, ["control.activation_margin",
                                                    "5 control periods"]),
        ({"bus": {"hub": "127.0.0.1:7447"}}, ["bus.hub", "not a Zenoh endpoint",
                                              "tcp/127.0.0.1:7447"]),
        ({"bus": {"mode": "router"}}, ["bus.mode", "unknown value", "peer, client"]),
        ({"mission": "nope.yaml"}, ["mission", "not found"]),
        ({"extra": 1}, ["extra", "unknown field"]),
    ],
)
def test_swarm_errors_name_field_and_fix(tmp_path, over, words):
    msg = _err(parse_swarm, _swarm(tmp_path, **over), str(tmp_path / "s.yaml"))
    for w in words:
        assert w in msg, (w, msg)


def test_missing_file_and_bad_yaml(tmp_path):
    assert "file not found" in _err(load_swarm, tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    msg = _err(load_swarm, bad)
    assert "bad.yaml" in msg and "line" in msg and "invalid YAML" in msg
    assert "missing" in _err(parse_swarm, {"formation": "x"}, "s.yaml")


def test_good_mission_parses_to_typed_phases():
    m = parse_mission(GOOD_MISSION, "m.yaml")
    assert [p.name for p in m.phases] == ["takeoff", "form", "escort", "hold", "land"]
    assert m.phases[2].param_dict == {"agent": 2.0, "omega": 0.2}
    assert m.phases[1].until.converged == 0.02 and m.phases[1].timeout == 30
    assert m.phases[0].timeout == 60.0  # take-off always bounded


def _mission_with(phase_edit) -> dict:
    data = yaml.safe_load(yaml.safe_dump(GOOD_MISSION))
    phase_edit(data)
    return data


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda d: d["phases"].pop(0), ["phases[0]", "takeoff"]),
        (lambda d: d["phases"].pop(), ["phases[3]", "ends with `action: land`"]),
        (lambda d: d["phases"].insert(2, {"action": "land"}), ["phases[2]", "last phase"]),
        (lambda d: d["phases"].insert(1, {"action": "takeoff", "name": "t2"}),
         ["phases[1]", "second take-off"]),
        (lambda d: d["phases"][2].pop("until"), ["phases[2]", "never ends"]),
        (lambda d: d["phases"][2]["until"].update(elapsd=3), ["phases[2].until.elapsd",
                                                              "did you mean `elapsed`"]),
        (lambda d: d["phases"][2]["params"].update(omega="fast"), ["phases[2].params.omega",
                                                                   "expected a number"]),
        (lambda d: d["phases"][3].update(params={"x": 1}), ["phases[3].params",
                                                             "only apply to a mode phase"]),
        (lambda d: d["phases"][1]["until"].update(converged=2), ["until.converged", "<= 1"]),
        (lambda d: d["phases"][2].update(action="fly"), ["phases[2].action", "unknown value"]),
        (lambda d: d["phases"][3].update(name="escort"), ["phases[3].name", "duplicate"]),
        (lambda d: d["phases"][1].pop("mode"), ["phases[1]", "needs 'action'"]),
        (lambda d: d.update(on_agent_lost="panic"), ["on_agent_lost", "hold, land"]),
        (lambda d: d.update(phases=[]), ["phases", "non-empty list"]),
    ],
)
def test_mission_errors_name_field_and_fix(edit, words):
    msg = _err(parse_mission, _mission_with(edit), "m.yaml")
    assert msg.startswith("m.yaml: ")
    for w in words:
        assert w in msg, (w, msg)
