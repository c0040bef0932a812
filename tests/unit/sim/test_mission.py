"""The mission protocol (transfers and every refusal) and AUTO execution, without sockets."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim import mission as M
from sim.autopilot import ACCEPTED, FAILED
from sim.geo import Origin
from tests.unit.sim.fakes import deliver, fly, vehicle

GCS = mav.MAVLink(None, 255, 190)
OTHER = mav.MAVLink(None, 254, 1)
ORIGIN = Origin()


def gcs(msg, enc=GCS):
    """A message as a client sent it (its header carries the client's ids)."""
    msg.pack(enc)
    return msg


def latlon(east, north):
    lat, lon, _ = ORIGIN.to_global(east, north, 0.0)
    return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))


def item(seq, command, frame=3, p1=0.0, p2=0.0, p3=0.0, p4=0.0, east=0.0, north=0.0, z=0.0,
         raw_xy=None, mtype=0):
    x, y = raw_xy if raw_xy is not None else (latlon(east, north) if east or north else (0, 0))
    return mav.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, p1, p2, p3, p4,
                                                x, y, z, mtype)


def upload(v, items, enc=GCS):
    """Run an upload as a client would; returns the final MISSION_ACK result."""
    io = v.io
    io.replies.clear()
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, len(items), 0), enc))
    while True:
        last = io.replies[-1][1]
        if last.get_type() == "MISSION_ACK":
            return last.type
        assert last.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT")
        deliver(v, gcs(items[last.seq], enc))


def download(v):
    io = v.io
    io.replies.clear()
    deliver(v, gcs(mav.MAVLink_mission_request_list_message(1, 1, 0)))
    count = io.replies[-1][1].count
    out = []
    for seq in range(count):
        deliver(v, gcs(mav.MAVLink_mission_request_int_message(1, 1, seq, 0)))
        out.append(io.replies[-1][1])
    return out


def home_item(v):
    h = v.home_item()
    return mav.MAVLink_mission_item_int_message(1, 1, 0, h.frame, h.command, 0, 1, 0, 0, 0, 0,
                                                h.x, h.y, h.z, 0)


def fields(m):
    return (m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z,
            m.autocontinue, m.mission_type)


def survey(v):
    """Home, take-off 5 m, two waypoints (hold 1 s), land."""
    return [home_item(v), item(1, M.TAKEOFF, z=5.0), item(2, M.WAYPOINT, p1=1.0, north=20, z=5),
            item(3, M.WAYPOINT, east=10, north=20, z=8), item(4, M.LAND, east=10, north=20)]


def test_upload_then_download_gives_the_same_items_ardupilot():
    v, _ = vehicle()
    items = survey(v)
    assert upload(v, items) == M.ACCEPTED
    kinds = {m.get_type() for _, m in v.io.replies}
    assert "MISSION_REQUEST" in kinds                      # ArduPilot asks without _INT
    assert (6, "Flight plan received") in v.io.texts
    got = download(v)
    assert [fields(g) for g in got] == [fields(i) for i in items]
    assert v.params["MIS_TOTAL"] == 5


def test_px4_asks_with_request_int_and_item_0_is_a_mission_item():
    v, _ = vehicle("px4")
    items = [item(0, M.TAKEOFF, z=5.0), item(1, M.WAYPOINT, north=10, z=5)]
    assert upload(v, items) == M.ACCEPTED
    assert {m.get_type() for _, m in v.io.replies} >= {"MISSION_REQUEST_INT"}
    assert [fields(g) for g in download(v)] == [fields(i) for i in items]


def test_float_items_and_float_requests_round_trip():
    v, _ = vehicle()
    lat, lon = latlon(5, 5)
    floats = [mav.MAVLink_mission_item_message(1, 1, k, 3, M.WAYPOINT, 0, 1, 0, 0, 0, 0,
                                               lat * 1e-7, lon * 1e-7, 4.0, 0) for k in range(3)]
    assert upload(v, floats) == M.ACCEPTED
    deliver(v, gcs(mav.MAVLink_mission_request_message(1, 1, 2, 0)))
    back = v.io.replies[-1][1]
    assert back.get_type() == "MISSION_ITEM"
    assert back.x == pytest.approx(lat * 1e-7) and back.y == pytest.approx(lon * 1e-7)


@pytest.mark.parametrize("bad,result", [
    (item(1, M.WAYPOINT, frame=1, east=5, z=3), M.UNSUPPORTED_FRAME),   # LOCAL_NED waypoint
    (item(1, 9999), M.UNSUPPORTED),                                   # not a MAV_CMD
    (item(1, M.WAYPOINT, raw_xy=(95 * 10**7, 0), z=3), M.INVALID_X),  # latitude 95 deg
    (item(1, M.WAYPOINT, raw_xy=(10**7, -190 * 10**7), z=3), M.INVALID_Y),
    (item(1, M.WAYPOINT, east=5, z=float("nan")), M.INVALID_Z),
    (item(1, M.DO_JUMP, p1=7, p2=1), M.ERROR),                        # a jump to nowhere
    (item(1, M.DO_JUMP, p1=0, p2=1), M.ERROR),                        # ArduPilot: not home
])
def test_each_refused_item_gets_its_mission_ack(bad, result):
    v, _ = vehicle()
    assert upload(v, [home_item(v), bad, item(2, M.WAYPOINT, north=3, z=3)]) == result
    assert v.missions.upload is None and len(download(v)) == 1   # only home: nothing stored
    assert any("rejected" in t for _, t in v.io.texts)


def test_count_limits_types_sequence_and_a_second_client():
    v, _ = vehicle()
    io = v.io
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, 701, 0)))
    assert io.replies[-1][1].type == M.NO_SPACE
    assert (4, "Only 700 items are supported") in io.texts
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, 2, M.FENCE)))
    ack = io.replies[-1][1]
    assert ack.type == M.UNSUPPORTED and ack.mission_type == M.FENCE
    deliver(v, gcs(mav.MAVLink_mission_request_list_message(1, 1, M.RALLY)))
    assert io.replies[-1][1].get_type() == "MISSION_COUNT" and io.replies[-1][1].count == 0
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, 3, 0)))
    assert io.replies[-1][1].seq == 0
    deliver(v, gcs(item(2, M.WAYPOINT, north=3, z=3)))            # not the one asked for
    assert io.replies[-1][1].type == M.INVALID_SEQUENCE and v.missions.upload is not None
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, 3, 0), OTHER))
    assert io.replies[-1][1].type == M.DENIED                      # someone else is uploading
    deliver(v, gcs(mav.MAVLink_mission_request_list_message(1, 1, 0)))
    assert io.replies[-1][1].type == M.DENIED                      # no download meanwhile
    deliver(v, gcs(home_item(v)))
    deliver(v, gcs(home_item(v)))                                  # a retransmission
    assert io.replies[-1][1].get_type() == "MISSION_REQUEST" and io.replies[-1][1].seq == 1


def test_a_stalled_upload_is_asked_again_then_cancelled():
    v, _ = vehicle()
    io = v.io
    t0 = time.monotonic()
    deliver(v, gcs(mav.MAVLink_mission_count_message(1, 1, 2, 0)))
    v.missions.tick(t0 + 1.5)
    assert io.replies[-1][1].get_type() == "MISSION_REQUEST" and io.replies[-1][1].seq == 0
    v.missions.tick(t0 + 9.0)
    assert io.replies[-1][1].type == M.CANCELLED
    assert (4, "Mission upload timeout") in io.texts and v.missions.upload is None


def test_clear_partial_write_and_partial_read():
    v, _ = vehicle()
    assert upload(v, survey(v)) == M.ACCEPTED
    io = v.io
    io.replies.clear()
    deliver(v, gcs(mav.MAVLink_mission_write_partial_list_message(1, 1, 2, 2, 0)))
    assert io.replies[-1][1].seq == 2
    deliver(v, gcs(item(2, M.LOITER_TIME, p1=3, north=30, z=6)))
    assert io.replies[-1][1].type == M.ACCEPTED
    assert v.missions.items[2].command == M.LOITER_TIME and len(v.missions.items) == 5
    deliver(v, gcs(mav.MAVLink_mission_write_partial_list_message(1, 1, 9, 9, 0)))
    assert io.replies[-1][1].type == M.ERROR
    io.replies.clear()
    deliver(v, gcs(mav.MAVLink_mission_request_partial_list_message(1, 1, 3, -1, 0)))
    assert [m.seq for _, m in io.replies] == [3, 4]
    deliver(v, gcs(mav.MAVLink_mission_clear_all_message(1, 1, 0)))
    assert io.replies[-1][1].type == M.ACCEPTED and v.missions.items == []
    deliver(v, gcs(mav.MAVLink_mission_request_int_message(1, 1, 4, 0)))
    assert io.replies[-1][1].type == M.ERROR                       # out of range
    assert [m.command for m in download(v)] == [M.WAYPOINT]        # home is always item 0


def test_auto_needs_a_mission_and_a_takeoff_when_armed_on_the_ground():
    v, _ = vehicle()
    cmd = lambda *p: v.command(p[0], tuple(p[1:]) + (0.0,) * (8 - len(p)), None)[0]  # noqa: E731
    assert cmd(176, 1, 3) == FAILED                                # no mission
    upload(v, [home_item(v), item(1, M.WAYPOINT, north=5, z=5)])
    cmd(176, 1, 4)
    cmd(400, 1)
    assert cmd(176, 1, 3) == FAILED
    assert (2, "Auto: Missing Takeoff Cmd") in v.io.texts
    upload(v, survey(v))
    assert cmd(176, 1, 3) == ACCEPTED and v.mode.name == "AUTO"


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_auto_flies_the_waypoints_and_lands(flavour):
    v, fleet = vehicle(flavour)
    items = survey(v)
    if flavour == "px4":
        items = [item(k, i.command, i.frame, i.param1, raw_xy=(i.x, i.y), z=i.z)
                 for k, i in enumerate(items[1:])]
        items[0] = item(0, M.TAKEOFF, z=5.0)
    first = 1 if flavour == "ardupilot" else 0
    jump_at = len(items)
    items.insert(jump_at - 1, item(jump_at - 1, M.DO_CHANGE_SPEED, p1=1, p2=2.0))
    items.insert(jump_at, item(jump_at, 183, p1=5, p2=1500))        # DO_SET_SERVO: skipped
    items = [item(k, i.command, i.frame, i.param1, i.param2, raw_xy=(i.x, i.y), z=i.z)
             for k, i in enumerate(items)]
    assert upload(v, items) == M.ACCEPTED
    if flavour == "ardupilot":
        assert v.command(176, (1, 4, 0, 0, 0, 0, 0), None)[0] == ACCEPTED
        assert v.command(400, (1, 0, 0, 0, 0, 0, 0), None)[0] == ACCEPTED
        assert v.command(176, (1, 3, 0, 0, 0, 0, 0), None)[0] == ACCEPTED
    else:
        assert v.command(176, (1, 4, 4, 0, 0, 0, 0), None)[0] == ACCEPTED   # AUTO.MISSION
        assert v.command(400, (1, 0, 0, 0, 0, 0, 0), None)[0] == ACCEPTED
    path = []
    t = time.monotonic()
    for _ in range(120):
        t = fly(v, fleet, 0.5, t0=t)
        path.append(fleet.pos[0].copy())
        if not v.armed:
            break
    assert not v.armed and fleet.landed[0]
    path = np.array(path)
    radius = 2.0
    for target in ((0, 20, 5), (10, 20, 8)):
        assert np.min(np.linalg.norm(path - np.array(target), axis=1)) < radius + 0.5
    assert np.allclose(fleet.pos[0, :2], (10, 20), atol=0.6)
    reached = [m.seq for m in v.io.broadcasts if m.get_type() == "MISSION_ITEM_REACHED"]
    nav = [k for k, i in enumerate(items) if i.command in M.NAV_COMMANDS and k >= first]
    assert reached == nav
    assert any("SET_SERVO is not supported, skipped" in t for _, t in v.io.texts)
    assert v.executor.state()[2] == M.STATE_COMPLETE


def test_do_jump_repeats_then_goes_on():
    v, fleet = vehicle()
    items = [home_item(v), item(1, M.TAKEOFF, z=3), item(2, M.WAYPOINT, north=6, z=3),
             item(3, M.WAYPOINT, z=3), item(4, M.DO_JUMP, p1=2, p2=2), item(5, M.LAND)]
    assert upload(v, items) == M.ACCEPTED
    v.command(176, (1, 4, 0, 0, 0, 0, 0), None)
    v.command(400, (1, 0, 0, 0, 0, 0, 0), None)
    v.command(176, (1, 3, 0, 0, 0, 0, 0), None)
    t = time.monotonic()
    for _ in range(200):
        t = fly(v, fleet, 0.5, t0=t)
        if not v.armed:
            break
    reached = [m.seq for m in v.io.broadcasts if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 2, 3, 2, 3, 2, 3, 5]


def test_set_current_and_mission_current_fields():
    v, _ = vehicle()
    upload(v, survey(v))
    deliver(v, gcs(mav.MAVLink_mission_set_current_message(1, 1, 3)))
    assert v.executor.current == 3 and v.state.mission_seq[0] == 3
    assert v.state.mission_total[0] == 4                      # ArduPilot: home not counted
    assert v.command(224, (9, 0, 0, 0, 0, 0, 0), None)[0] != ACCEPTED
    assert v.command(224, (2, 0, 0, 0, 0, 0, 0), None)[0] == ACCEPTED
    assert v.state.mission_state[0] == M.STATE_PAUSED


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(
    st.sampled_from(["count", "item", "item_float", "request", "list", "clear", "partial",
                     "read_partial", "set_current", "tick"]),
    st.integers(-3, 8), st.integers(-2, 20), st.sampled_from([0, 1, 2, 255]),
    st.sampled_from([16, 20, 21, 22, 177, 178, 183, 9999]),
    st.floats(allow_nan=True, allow_infinity=True, width=32)), max_size=25),
    st.sampled_from(["ardupilot", "px4"]))
def test_any_mission_traffic_is_answered_and_never_raises(ops, flavour):
    v, fleet = vehicle(flavour)
    t = time.monotonic()
    for op, a, b, mtype, command, value in ops:
        a16, b16 = a % 65536, max(min(b, 32767), -32768)
        if op == "count":
            msg = mav.MAVLink_mission_count_message(1, 1, max(a, 0), mtype)
        elif op in ("item", "item_float"):
            cls = mav.MAVLink_mission_item_int_message if op == "item" else \
                mav.MAVLink_mission_item_message
            x = int(value) if op == "item" and np.isfinite(value) and abs(value) < 2**31 else 0
            msg = cls(1, 1, a16, b % 12, command, 0, 1, value, value, 0, 0,
                      x if op == "item" else value, x if op == "item" else value, value, mtype)
        elif op == "request":
            msg = mav.MAVLink_mission_request_int_message(1, 1, a16, mtype)
        elif op == "list":
            msg = mav.MAVLink_mission_request_list_message(1, 1, mtype)
        elif op == "clear":
            msg = mav.MAVLink_mission_clear_all_message(1, 1, mtype)
        elif op == "partial":
            msg = mav.MAVLink_mission_write_partial_list_message(1, 1, a, b16, mtype)
        elif op == "read_partial":
            msg = mav.MAVLink_mission_request_partial_list_message(1, 1, a, b16, mtype)
        elif op == "set_current":
            msg = mav.MAVLink_mission_set_current_message(1, 1, a16)
        else:
            t += 1.1 * max(a, 0)
            v.tick(t)
            fleet.step(0.01)
            continue
        before = len(v.io.replies)
        deliver(v, gcs(msg))
        if op in ("count", "list", "clear", "partial"):
            assert len(v.io.replies) > before         # every one of these gets an answer
    assert np.all(np.isfinite(fleet.pos))
