"""Config validation: defaults, overrides, and a SimError (never a crash) for every bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.config import build, load_file, to_dict
from sim.errors import SimError
from sim.geo import Origin


def test_defaults_follow_the_px4_sitl_layout():
    cfg = build({}, {"vehicles": 3})
    assert [v.sysid for v in cfg.vehicles] == [1, 2, 3]
    v2 = cfg.vehicles[1]
    assert (v2.ports.client, v2.ports.gcs, v2.ports.local, v2.ports.gcs_local) == (
        14542, 14550, 14582, 18572)
    assert v2.home == (3.0, 0.0, 0.0)
    assert cfg.flavour == "ardupilot"


def test_list_entries_homes_and_overrides():
    o = Origin()
    lat, lon, alt = o.to_global(10.0, -5.0, 2.0)
    data = {"vehicles": [{"sysid": 2, "home": {"lat": float(lat), "lon": float(lon),
                                              "alt": float(alt)}},
                         {"sysid": 1, "home": {"east": 1, "north": 2}, "faults": {"loss_in": 0.1}}],
            "faults": {"latency": 0.05}, "rates": {"LOCAL_POSITION_NED": 20}}
    cfg = build(data, {"vehicles": 4, "faults": {"jitter": 0.01}, "die": [(3, 5.0)]})
    v1, v2, v3, _ = cfg.vehicles
    assert v1.home == (1.0, 2.0, 0.0) and v1.faults.loss_in == 0.1
    assert v1.faults.latency == 0.05 and v1.faults.jitter == 0.01
    assert v2.home == pytest.approx((10.0, -5.0, 2.0), abs=1e-6)
    assert v3.faults.die_at == 5.0 and v3.rates == {"LOCAL_POSITION_NED": 20}


@pytest.mark.parametrize("data, overrides, field", [
    ({"vehicels": 2}, {}, "vehicels"),
    ({"flavour": "betaflight"}, {}, "flavour"),
    ({"vehicles": [{"faults": {"loss_in": 1.5}}]}, {}, "vehicles[0].faults.loss_in"),
    ({"vehicles": [{"faults": {"wind": [1, 2]}}]}, {}, "vehicles[0].faults.wind"),
    ({"vehicles": [{"sysid": 1}, {"sysid": 1}]}, {}, "vehicles[1].sysid"),
    ({"vehicles": [{"home": {"east": "x"}}]}, {}, "vehicles[0].home.east"),
    ({"vehicles": [{"rates": {"NOT_A_MESSAGE": 5}}]}, {}, "vehicles[0].rates.NOT_A_MESSAGE"),
    ({"vehicles": [{"ports": {"client": 70000}}]}, {}, "vehicles[0].ports.client"),
    ({"vehicles": [{"sysid": 5}]}, {"vehicles": 2}, "--vehicles"),
    ({"origin": {"lat": 95}}, {}, "origin.lat"),
])
def test_bad_configs_name_the_field(data, overrides, field):
    with pytest.raises(SimError) as err:
        build(data, overrides, source="run/sim.yaml")
    assert field in str(err.value) and "run/sim.yaml" in str(err.value)


def test_port_collisions_are_found_statically():
    with pytest.raises(SimError, match="both send to client port"):
        build({"vehicles": [{"ports": {"client": 20001}}, {"ports": {"client": 20001}}]})
    with pytest.raises(SimError, match="emulator's own"):
        build({"vehicles": [{"ports": {"client": 20001, "local": 20001}}]})
    with pytest.raises(SimError, match="also"):
        build({"vehicles": [{"ports": {"local": 20005}}, {"ports": {"local": 20005}}]})


def test_files_yaml_json_and_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("vehicles: 2\nflavour: px4\n")
    assert build(load_file(tmp_path / "a.yaml")).flavour == "px4"
    (tmp_path / "b.json").write_text(json.dumps({"vehicles": 1}))
    assert len(build(load_file(tmp_path / "b.json")).vehicles) == 1
    (tmp_path / "c.yaml").write_text("vehicles: [\n")
    with pytest.raises(SimError, match="not valid YAML"):
        load_file(tmp_path / "c.yaml")
    with pytest.raises(SimError, match="cannot read"):
        load_file(tmp_path / "missing.yaml")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(["vehicles", "faults", "home", "ports", "sysid", "east", "loss_in",
                         "wind", "origin", "lat", "rates", "flavour", "gcs_port", "x"]),
        inner, max_size=4), max_leaves=20)


@given(st.dictionaries(st.sampled_from(["vehicles", "faults", "origin", "rates", "flavour",
                                        "base_port", "gcs_port", "tick_rate", "params",
                                        "spacing"]), json_values, max_size=4))
def test_arbitrary_input_gives_a_config_or_a_sim_error(data):
    try:
        cfg = build(data)
    except SimError:
        return
    assert 1 <= len(cfg.vehicles) <= 2000


def test_a_resolved_config_reads_back_to_itself():
    data = {"vehicles": [{"sysid": 2, "home": {"east": 1, "north": 2}, "yaw": 90,
                          "faults": {"loss_in": 0.1}, "rates": {"ATTITUDE": 5}}],
            "faults": {"latency": 0.05}, "params": {"GUID_TIMEOUT": 4},
            "separation": {"warn_distance": 3, "on_collision": "crash"}}
    cfg = build(data, {"vehicles": 3, "faults": {"jitter": 0.01}, "die": [(3, 5.0)]})
    assert build(json.loads(json.dumps(to_dict(cfg)))) == cfg
    v1, v2, v3 = cfg.vehicles
    assert v2.yaw == 90.0 and v2.faults.loss_in == 0.1 and v2.faults.latency == 0.05
    assert v1.faults.jitter == v2.faults.jitter == 0.01 and v3.faults.die_at == 5.0
    assert v2.rates == {"ATTITUDE": 5.0} and cfg.separation.on_collision == "crash"


def test_signing_keys_per_vehicle_or_for_all_relative_to_the_file(tmp_path):
    data = {"signing_key": "keys/all.key",
            "vehicles": [{"sysid": 1}, {"sysid": 2, "signing_key": "/abs/two.key"}]}
    cfg = build(data, source=str(tmp_path / "sim.yaml"), base_dir=tmp_path)
    assert [v.signing_key for v in cfg.vehicles] == [
        (tmp_path / "keys/all.key").resolve(), Path("/abs/two.key")]
    assert build({"vehicles": 2}).vehicles[0].signing_key is None  # unsigned by default
    cli = build({"vehicles": [{"sysid": 1}, {"sysid": 2, "signing_key": "/abs/two.key"}]},
                {"signing_key": "/cli.key"})
    assert [str(v.signing_key) for v in cli.vehicles] == ["/cli.key", "/abs/two.key"]


@pytest.mark.parametrize("data, overrides, message", [
    ({"separation": {"collision_distance": 3}}, {},
     "separation.collision_distance: 3 m is more than warn_distance (1 m)"),
    ({"separation": {"on_collision": "bounce"}}, {}, "separation.on_collision: unknown value"),
    ({}, {"faults": {"loss_in": 2}}, "command line: faults.loss_in: must be <= 1, got 2"),
    ({"vehicles": [{"home": {"lat": 47.4}}]}, {}, "vehicles[0].home.lon: missing"),
    ({"vehicles": [{"home": {"east": 1, "lat": 47.4, "lon": 8.5}}]}, {},
     "vehicles[0].home.east: mixes metres from the origin with lat/lon"),
    ({"vehicles": 3000}, {}, "vehicles: must be in 1..2000, got 3000"),
    ({"vehicles": [{"ports": {"client": 0}}], "base_port": 0}, {},
     "vehicles[0].ports.client: the companion client port cannot be 0"),
    ({"params": {"FS_GCS_ENABLE": 1.5}}, {}, "params.FS_GCS_ENABLE: FS_GCS_ENABLE is INT8"),
    ({"vehicles": [{"sysid": 1}]}, {"vehicles": 300}, "a list holds sysids 1..255"),
])
def test_errors_name_the_file_the_field_and_the_fix(data, overrides, message):
    with pytest.raises(SimError) as err:
        build(data, overrides, source="run/sim.yaml")
    assert message in str(err.value) and "; " in str(err.value)


def test_a_binary_file_and_yaml_12_floats(tmp_path):
    (tmp_path / "bin.yaml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(SimError, match="not a text file"):
        load_file(tmp_path / "bin.yaml")
    (tmp_path / "f.yaml").write_text("faults: {latency: 5e-2}\n")
    assert build(load_file(tmp_path / "f.yaml")).vehicles[0].faults.latency == 0.05


def test_the_config_tables_in_the_docs_are_current():
    from swarmctl.schema import update_docs

    text = (Path(__file__).resolve().parents[3] / "docs/emulator.md").read_text()
    assert "<!-- schema: sim.config:SimConfig -->" in text
    assert update_docs(text) == text, "stale: python -m swarmctl.schema docs/emulator.md"
