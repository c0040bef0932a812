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
    (lambda r: r.pop("h"), r": h: missing; add `h`"),
    (lambda r: r.update(dimension=4), r": dimension: unknown value 4; use one of: 2, 3"),
    (lambda r: r.update(control_period=0), r": control_period: must be > 0, got 0; give a number "
                                           r"in \(0, 10\] s"),
    (lambda r: r.update(stale_after=0.01), ": stale_after: .*shorter than one control period"),
    (lambda r: r.update(swarm="a/b"), ": swarm: swarm name 'a/b' is not a valid key chunk; use"),
    (lambda r: r.update(max_speed="fast"), ": max_speed: expected a number, got the text 'fast'"),
    (lambda r: r.update(speed=3), ": speed: unknown field; did you mean `max_speed`"),
    (lambda r: r.update(schema="swarmctl.agent/9"), ": schema: .*regenerate"),
    (lambda r: r["row"].pop("mu"), r": row: row.mu is missing; copy the row"),
    (lambda r: r["row"]["weights"].pop(), "weights must be a list of 3 numbers"),
    (lambda r: r["vehicle"].update(url="tcp:1.2.3.4:5"), ": vehicle.url: .*write udpin:"),
    (lambda r: r["vehicle"].update(flavour="inav"), ": vehicle.flavour: unknown value 'inav'"),
    (lambda r: r["vehicle"].update(sysid=0), r": vehicle.sysid: must be >= 1, got 0"),
    (lambda r: r["bus"].update(mode="mesh"), ": bus.mode: unknown value 'mesh'; use one of"),
    (lambda r: r["bus"].update(connect=["127.0.0.1:1"]), r": bus.connect\[0\]: .*tcp/"),
    (lambda r: r.update(geofence={"min": [0, 0, 0]}), ": geofence: needs both min and max"),
    (lambda r: r.update(geofence={"min": [0, 0, 0], "max": [1, -1, 1]}), "min < max"),
    (lambda r: r.update(geofence={"min": [0, 0], "max": [1, 1, 1]}),
     r": geofence.min: expected 3 entries, got 2"),
    (lambda r: r.update(geofence={"min": [0, 0, True], "max": [1, 1, 1]}),
     r": geofence.min\[2\]: expected a number, got a boolean"),
    (lambda r: r.update(origin={"lat": 95}), r": origin.lat: must be <= 90, got 95"),
    (lambda r: r.update(altitude=float("inf")), ": altitude: expected a finite number"),
    (lambda r: r.update(initial_command="go"), ": initial_command: unknown value 'go'"),
    (lambda r: r.update(shared_origin="yes"), ": shared_origin: expected true or false"),
    (lambda r: r.update(nice=25), r": nice: must be <= 19, got 25; give a whole number in "
                                  r"\[0, 19\]"),
    (lambda r: r.update(realtime=99), r": realtime: must be <= 98, got 99; .*SCHED_RR"),
    (lambda r: r.update(realtime=True), ": realtime: expected a whole number, got a boolean"),
    (lambda r: r.update(run_dir=""), ": run_dir: is empty; write a value"),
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
    assert "dimension: unknown value 5; use one of: 2, 3" in capsys.readouterr().err
