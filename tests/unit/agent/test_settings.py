"""The agent settings file: round trip, overrides, and errors that name the file and field."""

from __future__ import annotations

import copy
import json

import pytest

from swarmctl.agent.settings import AgentError, AgentSettings, load_settings, settings_from_dict
from swarmctl.bus.config import BusConfig
from swarmctl.control import AgentRow
from swarmctl.link.config import VehicleConfig
from tests.e2e.test_agent_support import SQUARE, SQUARE_EDGES, SQUARE_W, design_rows


def _settings() -> AgentSettings:
    row = AgentRow.from_dict(design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)[1], 2)
    return AgentSettings(swarm="unit", row=row, h=1.0, dimension=2, control_period=0.02,
                         vehicle=VehicleConfig(url="udpin:127.0.0.1:14542", sysid=2),
                         bus=BusConfig(mode="peer", connect=("tcp/127.0.0.1:7447",)))


def test_round_trip_through_a_file(tmp_path) -> None:
    s = _settings()
    path = s.write(tmp_path / "agent-2.json")
    assert load_settings(path) == s
    assert load_settings(path, run_dir=str(tmp_path)).run_dir == str(tmp_path)
    assert json.loads(path.read_text())["schema"] == "swarmctl.agent/1"


def test_vehicle_sysid_defaults_to_the_agent_id() -> None:
    raw = _settings().to_dict()
    del raw["vehicle"]["sysid"]
    assert settings_from_dict(raw).vehicle.sysid == 2


BAD = [
    (lambda r: r.pop("h"), r"missing field\(s\) \['h'\]"),
    (lambda r: r.update(dimension=4), "'dimension' must be 2 or 3"),
    (lambda r: r.update(control_period=0), "'control_period' must be > 0"),
    (lambda r: r.update(stale_after=0.01), "'stale_after'.*shorter than one control period"),
    (lambda r: r.update(swarm="a/b"), "field 'swarm'"),
    (lambda r: r.update(max_speed="fast"), "'max_speed' must be a finite number"),
    (lambda r: r.update(speed=3), r"unknown field\(s\) \['speed'\]"),
    (lambda r: r.update(schema="swarmctl.agent/9"), "schema"),
    (lambda r: r["row"].pop("mu"), r"field 'row'.mu is missing"),
    (lambda r: r["row"]["weights"].pop(), "weights must be a list of 3 numbers"),
    (lambda r: r["vehicle"].update(url="tcp:1.2.3.4:5"), "vehicle.url"),
    (lambda r: r["vehicle"].update(flavour="inav"), "flavour"),
    (lambda r: r["bus"].update(mode="mesh"), "bus.mode"),
    (lambda r: r.update(geofence={"min": [0, 0, 0]}), "geofence"),
    (lambda r: r.update(geofence={"min": [0, 0, 0], "max": [1, -1, 1]}), "min < max"),
    (lambda r: r.update(origin={"lat": 95}), "lat"),
    (lambda r: r.update(initial_command="go"), "initial_command"),
    (lambda r: r.update(shared_origin="yes"), "shared_origin"),
    (lambda r: r.update(nice=25), "'nice' must be an integer in 0..19"),
    (lambda r: r.update(realtime=99), "'realtime' must be an integer in 0..98"),
    (lambda r: r.update(realtime=True), "'realtime' must be an integer in 0..98"),
]


@pytest.mark.parametrize("mutate, match", BAD)
def test_errors_name_the_file_and_field(tmp_path, mutate, match) -> None:
    raw = copy.deepcopy(_settings().to_dict())
    mutate(raw)
    path = tmp_path / "agent-2.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(AgentError, match=match) as info:
        load_settings(path)
    assert str(path) in str(info.value)


def test_unreadable_and_invalid_json(tmp_path) -> None:
    with pytest.raises(AgentError, match="cannot read agent settings"):
        load_settings(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{\n  'swarm': 1\n}")
    with pytest.raises(AgentError, match=r"not valid JSON \(line 2"):
        load_settings(bad)


def test_unwritable_run_dir_is_a_clear_error(tmp_path, capsys) -> None:
    from swarmctl.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("")
    path = _settings().write(tmp_path / "agent-2.json")
    assert main(["agent", str(path), "--run-dir", str(blocker / "sub")]) == 2
    assert "cannot write its records in run_dir" in capsys.readouterr().err


def test_cli_check_and_error_exit(tmp_path, capsys) -> None:
    from swarmctl.cli import main

    path = _settings().write(tmp_path / "agent-2.json")
    assert main(["agent", str(path), "--check"]) == 0
    assert "agent 2 of swarm 'unit'" in capsys.readouterr().out
    raw = _settings().to_dict()
    raw["dimension"] = 5
    path.write_text(json.dumps(raw))
    assert main(["agent", str(path)]) == 2
    assert "'dimension' must be 2 or 3" in capsys.readouterr().err
