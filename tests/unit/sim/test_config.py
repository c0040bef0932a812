"""Config validation: defaults, overrides, and a SimError (never a crash) for every bad input."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.config import build, load_file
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
