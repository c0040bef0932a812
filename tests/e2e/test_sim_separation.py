"""The separation monitor on ground truth, over real MAVLink: a vehicle flown past another is a
near miss in events.csv with the pair, time and closest distance; flown into it, a collision,
and with `--on-collision crash` both stop answering and fall (truth.csv); separation.json has
the run's minimum and counts (swarmctl.runrecord.separation_summary reads it)."""

from __future__ import annotations

import csv
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sim.testing import control, emulator_command, read_ready, write_config  # noqa: E402
from swarmctl.runrecord import separation_summary  # noqa: E402
from tests.helpers import free_udp_port  # noqa: E402

pytestmark = pytest.mark.e2e


def start(processes, tmp_path, *extra):
    ports = [free_udp_port(), free_udp_port()]
    cfg = write_config(tmp_path / "sim.json", {
        "vehicles": [{"sysid": i + 1, "ports": {"client": p}} for i, p in enumerate(ports)],
        "spacing": 6.0, "local_base": 0, "gcs_port": 0,
        "separation": {"warn_distance": 2.0, "collision_distance": 0.5}})
    proc = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                            str(tmp_path / "run"), *extra), stderr=None)
    return read_ready(proc)


def take_off(url: str, sysid: int, altitude: float = 4.0):
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    assert m.wait_heartbeat(timeout=20) is not None
    for command, params in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, altitude))):
        p = list(params) + [0.0] * (7 - len(params))
        m.mav.command_long_send(sysid, 1, command, 0, *p)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == 0, (command, ack)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        pos = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
        if pos is not None and -pos.z > altitude - 0.2:
            return m
    raise AssertionError(f"vehicle {sysid} never climbed")


def go_to(m, sysid: int, north: float, east: float, altitude: float = 4.0) -> None:
    """A position target in the vehicle's LOCAL_NED frame (origin: its home); it holds there."""
    m.mav.set_position_target_local_ned_send(0, sysid, 1, 1, 3576, north, east, -altitude,
                                             0, 0, 0, 0, 0, 0, 0, 0)


def events(run_dir, kind):
    with open(run_dir / "events.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r["event"] == kind]


def wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_pass_one_metre_beside_another_vehicle_is_one_near_miss(processes, tmp_path):
    info = start(processes, tmp_path)
    run = tmp_path / "run"
    take_off(info["vehicles"][0]["url"], 1)
    m2 = take_off(info["vehicles"][1]["url"], 2)
    go_to(m2, 2, 1.0, 0.0)  # 1 m north first, then west along that line: passing 1 m away
    time.sleep(6.0)
    go_to(m2, 2, 1.0, -12.0)
    [near] = wait_for(lambda: events(run, "near_miss"), 40, "the near miss to end")
    assert near["sysid"] == "1" and near["detail"].startswith("with vehicle 2: closest 1.0")
    assert not events(run, "collision")
    summary = wait_for(lambda: (s := separation_summary(run)) and s["near_misses"] and s, 5,
                       "separation.json")
    assert summary["min_pair"] == [1, 2] and 0.95 < summary["min_distance"] < 1.1
    assert summary["collisions"] == 0


def test_flown_into_each_other_both_crash_and_fall(processes, tmp_path):
    info = start(processes, tmp_path, "--on-collision", "crash")
    run = tmp_path / "run"
    take_off(info["vehicles"][0]["url"], 1)
    m2 = take_off(info["vehicles"][1]["url"], 2)
    go_to(m2, 2, 0.0, -6.0)  # onto vehicle 1
    [hit] = wait_for(lambda: events(run, "collision"), 30, "the collision")
    assert hit["detail"].startswith("with vehicle 2: 0.")
    assert {e["sysid"] for e in events(run, "crashed")} == {"1", "2"}

    def both_down():
        status = control(info["control"], "status")["vehicles"]
        return all(v["crashed"] and not v["alive"] and v["landed"] and not v["armed"]
                   for v in status)

    wait_for(both_down, 10, "both vehicles on the ground, motors off, silent")
    summary = wait_for(lambda: (s := separation_summary(run)) and s["crashed"] and s, 5,
                       "separation.json")
    assert summary["collisions"] + summary["open_encounters"] >= 1
    assert summary["crashed"] == [1, 2] and summary["min_distance"] < 0.5
