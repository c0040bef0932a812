"""The emulator process's own rules, in-process without sockets: the separation monitor at the
end of the physics tick (events, separation.json, crashes), signed telemetry and replies, the
refusal counters, key-file errors, and the wait for the landings when the launcher is gone."""

from __future__ import annotations

import csv
import json
import os
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.config import build
from sim.errors import SimError
from sim.server import ORPHAN_LANDING, Emulator
from sim.signing import key_from_passphrase, signing_timestamp
from sim.telemetry import BY_ID

PASS = "a-passphrase-for-vehicle-2"


def emulator(tmp_path, n=3, **data) -> Emulator:
    cfg = build({"vehicles": n, "gcs_port": 0, "local_base": 0, "base_port": 31000, **data})
    e = Emulator(cfg, tmp_path / "run")
    now = time.monotonic()
    e.dt, e.last_step, e.next_tick = 0.01, now, now
    return e


def airborne(e: Emulator, positions) -> None:
    f = e.fleet
    f.pos[:] = positions
    f.landed[:] = False
    f.armed[:] = True
    for i in range(e.n):  # position control where they are
        f.hold_here(i)


def events(e: Emulator) -> list[dict]:
    e.records.flush()
    with open(e.run_dir / "events.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_near_miss_is_one_event_with_the_pair_time_and_closest_distance(tmp_path):
    e = emulator(tmp_path, separation={"warn_distance": 2.0, "collision_distance": 0.5})
    airborne(e, [(0, 0, 5), (1.5, 0, 5), (50, 0, 5)])
    e.physics_tick(time.monotonic())
    e._truth()  # the series sample goes with the truth rows
    e.fleet.pos[1] = (20, 0, 5)  # apart again: the pass ends
    e.physics_tick(time.monotonic())
    e._truth()
    e.records.flush()
    with open(e.run_dir / "separation.csv", newline="") as f:
        series = list(csv.DictReader(f))
    assert [(r["min_distance"], r["sysid_a"], r["sysid_b"], r["near"]) for r in series] == [
        ("1.500", "1", "2", "1"), ("20.000", "1", "2", "0")]
    [row] = [r for r in events(e) if r["event"] == "near_miss"]
    assert row["sysid"] == "1" and "with vehicle 2: closest 1.500 m" in row["detail"]
    e._write_separation()
    summary = json.loads((e.run_dir / "separation.json").read_text())
    assert summary["min_pair"] == [1, 2] and summary["near_misses"] == 1
    assert summary["min_distance"] == pytest.approx(1.5) and summary["collisions"] == 0
    e.close()


def test_a_collision_is_recorded_at_once_and_crash_mode_drops_both(tmp_path):
    e = emulator(tmp_path, separation={"warn_distance": 2.0, "collision_distance": 0.5,
                                       "on_collision": "crash"})
    airborne(e, [(0, 0, 5), (0.3, 0, 5), (50, 0, 5)])
    e.physics_tick(time.monotonic())
    rows = events(e)
    assert [r["sysid"] for r in rows if r["event"] == "collision"] == ["1"]
    assert {r["sysid"] for r in rows if r["event"] == "crashed"} == {"1", "2"}
    assert e.crashed.tolist() == [True, True, False] and not e.alive[:2].any()
    assert not e.fleet.armed[:2].any() and e.fleet.armed[2]
    for _ in range(300):  # they fall (motors off) and lie on the ground
        e.last_step -= 0.01
        e.physics_tick(time.monotonic())
    assert e.fleet.landed[:2].all() and not e.fleet.landed[2]
    assert e.control_command("revive 1")["ok"] is False
    e.close()
    summary = json.loads((e.run_dir / "separation.json").read_text())
    assert summary["collisions"] == 1 and summary["crashed"] == [1, 2]


def test_signed_telemetry_and_replies_verify_with_the_vehicles_key_only(tmp_path):
    key_file = tmp_path / "v2.key"
    key_file.write_text(PASS + "\n")
    os.chmod(key_file, 0o600)
    e = emulator(tmp_path, vehicles=[{"sysid": 1}, {"sysid": 2, "signing_key": str(key_file)}])
    frames = e._pack_stream(0, BY_ID[0], np.array([0, 1]), 0)  # heartbeats
    reply = e._pack(1, 0, mav.MAVLink_command_ack_message(176, 0, 0, 0, 255, 190))
    key = key_from_passphrase(PASS)
    receiver = mav.MAVLink(None)
    receiver.signing.secret_key = key
    receiver.signing.timestamp = signing_timestamp(time.time()) - 100

    def parse(m, frame):
        try:
            return m.parse_buffer(frame)
        except mav.MAVError:
            return None

    assert parse(receiver, frames[0]) is None  # vehicle 1: unsigned, refused
    [hb] = parse(receiver, frames[1])
    [ack] = parse(receiver, reply)
    assert hb._signed and ack._signed and ack.get_srcSystem() == 2
    assert receiver.signing.badsig_count == 0
    stranger = mav.MAVLink(None)
    stranger.signing.secret_key = key_from_passphrase("not-the-vehicles-key")
    stranger.signing.timestamp = 1
    assert parse(stranger, frames[1]) is None
    e.close()


def test_refusals_are_counted_by_reason_and_noted_once_a_second(tmp_path):
    key_file = tmp_path / "k.key"
    key_file.write_text(PASS + "\n")
    os.chmod(key_file, 0o600)
    e = emulator(tmp_path, n=1, signing_key=str(key_file))
    src = SimpleNamespace(ep=SimpleNamespace(row=0, link_index=0, add_peer=lambda a: None),
                          addr=("127.0.0.1", 5555), v1=False)
    m = mav.MAVLink(None, srcSystem=255)
    for _ in range(3):
        raw = bytes(m.command_long_encode(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(m))
        e._dispatch(mav.MAVLink(None).parse_buffer(raw)[0], src)
    assert e.vehicles[0].mode.name == "STABILIZE"
    assert e.control_command("status 1")["vehicles"][0]["refused"] == {"unsigned": 3}
    assert e.control_command("stats")["refused"] == {"unsigned": 3}
    e._every_second()
    [row] = [r for r in events(e) if r["event"] == "refused"]
    assert row["detail"] == "3 unsigned (first: COMMAND_LONG from 127.0.0.1:5555)"
    e.close()


def test_a_bad_key_file_is_a_sim_error_naming_vehicle_file_and_fix(tmp_path):
    key_file = tmp_path / "open.key"
    key_file.write_text(PASS + "\n")
    os.chmod(key_file, 0o644)
    cfg = build({"vehicles": [{"sysid": 4, "signing_key": str(key_file)}], "gcs_port": 0},
                source="sim.json")
    with pytest.raises(SimError, match=r"^sim.json: vehicle 4: signing key .*open.key has mode "
                                       r"0644: readable by other users; run chmod 600"):
        Emulator(cfg, tmp_path / "run")


def test_without_its_launcher_it_waits_for_the_landings_then_stops(tmp_path):
    e = emulator(tmp_path, n=2)
    airborne(e, [(0, 0, 5), (10, 0, 5)])
    e._start_drain("SIGHUP: the launcher died or hung up")
    assert e.draining and not e.stopping
    e.fleet.landed[:] = True
    e.fleet.armed[0] = False
    e._drain_check(time.monotonic())
    assert not e.stopping  # vehicle 2 is still armed
    e.fleet.armed[1] = False
    e._drain_check(time.monotonic())
    assert e.stopping
    details = [r["detail"] for r in events(e) if r["event"] == "orphaned"]
    assert details[0].startswith("SIGHUP: the launcher died or hung up: simulating until every "
                                 "vehicle is disarmed on the ground")
    assert "2 armed or airborne" in details[0] and "every vehicle disarmed" in details[-1]
    e.close()


def test_the_wait_is_bounded_and_says_what_was_left(tmp_path):
    e = emulator(tmp_path, n=1)
    airborne(e, [(0, 0, 5)])
    e._start_drain("SIGTERM after the launcher died")
    e._drain_check(e.drain_started + ORPHAN_LANDING + 1)
    assert e.stopping
    last = [r["detail"] for r in events(e) if r["event"] == "orphaned"][-1]
    assert last.startswith("1 vehicle(s) still armed or airborne after 181 s, stopping anyway: "
                           "1: STABILIZE, armed 1, 5.0 m up")
    e.close()
