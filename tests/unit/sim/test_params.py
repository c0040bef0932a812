"""Typed parameters: tables, wire encoding per flavour, checked writes, persistence."""

from __future__ import annotations

import json
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim import params as P
from sim.config import build
from sim.errors import SimError
from tests.unit.sim.fakes import deliver, vehicle

GCS = mav.MAVLink(None, 255, 190)


def gcs(msg):
    msg.pack(GCS)
    return msg


def bytewise(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


def test_tables_declare_the_real_types():
    ap, px4 = P.table("ardupilot"), P.table("px4")
    assert ap["FRAME_CLASS"].type == P.INT8 and ap["SYSID_THISMAV"].type == P.INT16
    assert ap["RTL_ALT"].type == P.INT32 and ap["WPNAV_SPEED"].type == P.REAL32
    assert px4["MAV_SYS_ID"].type == P.INT32 and px4["COM_OF_LOSS_T"].type == P.REAL32
    for t in (ap, px4):
        assert all(len(name) <= 16 for name in t)


def test_param_values_on_the_wire():
    v, _ = vehicle()
    deliver(v, gcs(mav.MAVLink_param_request_read_message(1, 1, b"FRAME_CLASS", -1)))
    pv = v.io.replies[-1][1]
    assert pv.param_type == P.INT8 and pv.param_value == 1.0 and pv.param_count == len(v.params)
    p4, _ = vehicle("px4")
    deliver(p4, gcs(mav.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1)))
    pv = p4.io.replies[-1][1]
    assert pv.param_type == P.INT32 and pv.param_value == pytest.approx(bytewise(1), abs=0)
    p4.io.replies.clear()
    deliver(p4, gcs(mav.MAVLink_param_request_list_message(1, 1)))
    assert [m.param_index for _, m in p4.io.replies] == list(range(len(p4.params)))


def test_ardupilot_set_checks_the_value_not_the_wire_type():
    v, fleet = vehicle()
    io = v.io
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 800.0, P.REAL32)))
    assert io.broadcasts[-1].param_value == 800.0 and fleet.vmax_xy[0] == 8.0
    # MAVProxy sends REAL32 for every ArduPilot parameter (C cast): accepted for an INT8
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"DISARM_DELAY", 5.0, P.REAL32)))
    assert v.params["DISARM_DELAY"] == 5.0
    for bad in (2.5, 300.0, float("nan")):
        deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"FRAME_CLASS", bad, P.REAL32)))
        assert v.params["FRAME_CLASS"] == 1.0
        assert io.replies[-1][1].param_value == 1.0           # the unchanged value comes back
    assert any("not a whole number" in t for _, t in io.texts)
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"SYSID_THISMAV", 7.0, P.REAL32)))
    assert v.params["SYSID_THISMAV"] == 1.0 and (4, "Param write denied (SYSID_THISMAV)") \
        in io.texts


def test_px4_set_needs_the_declared_type():
    v, fleet = vehicle("px4")
    io = v.io
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"COM_DISARM_PRFLT", 4.0, P.INT32)))
    assert v.params["COM_DISARM_PRFLT"] == 10.0
    assert any("param types mismatch" in t for _, t in io.texts)
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"COM_RC_IN_MODE", bytewise(4),
                                                 P.INT32)))
    assert v.params["COM_RC_IN_MODE"] == 4.0
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 3.0, P.REAL32)))
    assert fleet.vmax_xy[0] == 3.0


def test_a_set_value_survives_a_restart(tmp_path):
    path = tmp_path / "state" / "ardupilot-vehicle-1.json"
    v, _ = vehicle(state_file=path)
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 5.0, P.REAL32)))
    v.params.save()
    data = json.loads(path.read_text())
    assert data == {"flavour": "ardupilot", "params": {"GUID_TIMEOUT": 5.0}}
    again, _ = vehicle(state_file=path, params={"GUID_TIMEOUT": 2.0})   # saved beats config
    assert again.params["GUID_TIMEOUT"] == 5.0 and again.timing["setpoint_timeout"] == 5.0
    path.write_text('{"flavour": "px4", "params": {}}')
    third, _ = vehicle(state_file=path)
    assert third.params["GUID_TIMEOUT"] == 3.0 and "not a ardupilot" in third.params.load_problem
    path.write_text("{broken")
    assert "unreadable" in vehicle(state_file=path)[0].params.load_problem


def test_config_params_are_checked_against_the_table():
    assert build({"params": {"GUID_TIMEOUT": 4}}).params == {"GUID_TIMEOUT": 4.0}
    with pytest.raises(SimError, match="params.GUID_TIMOUT.*not a parameter"):
        build({"params": {"GUID_TIMOUT": 4}})
    with pytest.raises(SimError, match="params.FRAME_CLASS"):
        build({"params": {"FRAME_CLASS": 1.5}})
    with pytest.raises(SimError, match="read-only"):
        build({"params": {"SYSID_THISMAV": 3}})
    assert build({"flavour": "px4", "params": {"COM_OF_LOSS_T": 0.5}}).params


def test_ftp_gets_an_immediate_nak():
    v, _ = vehicle()
    payload = [0] * 251
    payload[0], payload[3], payload[4] = 7, 4, 5           # seq 7, OpenFileRO, size
    payload[12:17] = list(b"@PARA")
    deliver(v, gcs(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, payload)))
    reply = v.io.replies[-1][1]
    assert reply.get_type() == "FILE_TRANSFER_PROTOCOL" and reply.target_system == 255
    body = bytes(reply.payload)
    assert body[0] == 8 and body[3] == 129 and body[5] == 4 and body[12] == 7


@given(st.sampled_from(["ardupilot", "px4"]), st.integers(0, 40),
       st.floats(allow_nan=True, allow_infinity=True, width=32), st.integers(0, 12))
def test_any_param_set_keeps_values_of_the_declared_type(flavour, k, value, ptype):
    v, fleet = vehicle(flavour)
    names = v.params.names
    name = names[k % len(names)]
    deliver(v, gcs(mav.MAVLink_param_set_message(1, 1, name.encode(), value, ptype)))
    spec = v.params.specs[name]
    stored = v.params[name]
    if spec.type != P.REAL32:
        lo, hi = P.INT_RANGE[spec.type]
        assert float(stored).is_integer() and lo <= stored <= hi
    assert stored == stored  # never NaN
    assert (fleet.vmax_xy > 0).all() and (fleet.land_speed > 0).all()
