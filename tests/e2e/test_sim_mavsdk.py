"""Unmodified MAVSDK (4.x native binding) flies the emulator: arm, take off, offboard, missions,
go-to, typed parameters, and four vehicles behind one GCS port."""

from __future__ import annotations

import csv
import math
import sys
import textwrap

import pytest

from sim.testing import control, emulator_command, read_ready, read_truth, write_config
from tests.helpers import free_udp_port

pytestmark = pytest.mark.e2e
pytest.importorskip("mavsdk")

# Runs in its own process so that the native library can be killed with it.
FLIGHT = textwrap.dedent("""
    import csv, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw

    url, truth = sys.argv[1], sys.argv[2]

    def wait_truth(cond, timeout=30.0):
        # the emulator's truth.csv (flushed every second): wait on the vehicle, not the clock
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with open(truth) as f:
                if any(cond(r) for r in csv.DictReader(f)):
                    return
            time.sleep(0.3)
        raise SystemExit("truth never met the condition")

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    print("connect", sdk.add_any_connection(url), flush=True)
    system = sdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "no autopilot"
    print("system", flush=True)
    action = Action(system)
    action.set_takeoff_altitude(3.0)
    for attempt in range(20):
        try:
            action.arm()
            break
        except Exception as exc:
            print("arm retry", exc, flush=True)
            time.sleep(0.5)
    print("armed", flush=True)
    action.takeoff()
    print("takeoff", flush=True)
    wait_truth(lambda r: float(r.get("up") or 0) > 2.8)
    offboard = Offboard(system)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    print("offboard", flush=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        time.sleep(0.05)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    time.sleep(1.5)
    offboard.stop()
    print("landing", flush=True)
    action.land()
    print("done", flush=True)
""")


def test_mavsdk_arms_takes_off_and_flies(processes, tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                           str(tmp_path / "run")), stderr=None)
    info = read_ready(sim)
    script = tmp_path / "flight.py"
    script.write_text(FLIGHT)
    client = processes.start([sys.executable, str(script), info["vehicles"][0]["mavsdk_url"],
                              str(tmp_path / "run" / "truth.csv")])
    out, _ = client.communicate(timeout=120)
    assert client.returncode == 0 and "done" in out, out
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    rows = read_truth(tmp_path / "run")
    top = max(float(r["up"]) for r in rows)
    assert 2.7 < top < 3.3, top
    north = max(float(r["north"]) for r in rows)
    assert 2.0 < north < 4.5, north          # ~1 m/s for 3 s, then stopped
    assert {"GUIDED", "LAND"} <= {r["mode"] for r in rows}


MISSION_AND_GOTO = textwrap.dedent("""
    import csv, math, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw, MissionItem
    from mavsdk.plugins.param.param import Param

    url, truth, origin_alt = sys.argv[1], sys.argv[2], float(sys.argv[3])

    def rows():
        with open(truth) as f:
            return list(csv.DictReader(f))

    def wait_truth(cond, timeout=60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(cond(r) for r in rows()):
                return
            time.sleep(0.3)
        raise SystemExit("truth never met the condition")

    def latlon(home, east, north):
        # flat earth around home, as the emulator does
        lat = home.x * 1e-7 + math.degrees(north / 6378137.0)
        lon = home.y * 1e-7 + math.degrees(
            east / (6378137.0 * math.cos(math.radians(home.x * 1e-7))))
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(url)
    system = sdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "no autopilot"
    param = Param(system)
    print("FRAME_CLASS", param.get_param_int("FRAME_CLASS"), flush=True)
    print("SYSID_THISMAV", param.get_param_int("SYSID_THISMAV"), flush=True)
    print("WPNAV_SPEED", param.get_param_float("WPNAV_SPEED"), flush=True)

    mission = MissionRaw(system)
    home = mission.download_mission()[0]              # ArduPilot: item 0 is home
    plan = [(22, 0, 0, 5.0, 0.0), (16, 0, 15, 5.0, 1.0), (16, 10, 15, 8.0, 0.0),
            (21, 10, 15, 0.0, 0.0)]
    items = [MissionItem(0, home.frame, 16, 1, 1, 0, 0, 0, 0, home.x, home.y, home.z, 0)]
    for seq, (command, east, north, alt, hold) in enumerate(plan, start=1):
        x, y = latlon(home, east, north) if command != 22 else (0, 0)
        items.append(MissionItem(seq, 3, command, 0, 1, hold, 0, 0, 0, x, y, alt, 0))
    mission.upload_mission(items)
    back = mission.download_mission()
    key = lambda m: (m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3,
                     m.param4, m.x, m.y, m.z, m.mission_type)
    assert [key(m) for m in back] == [key(m) for m in items], (back, items)
    print("mission equal", len(back), flush=True)

    action = Action(system)
    for attempt in range(20):
        try:
            action.arm()
            break
        except Exception as exc:
            print("arm retry", exc, flush=True)
            time.sleep(0.5)
    action.set_takeoff_altitude(5.0)
    action.takeoff()
    wait_truth(lambda r: float(r["up"]) > 4.8)
    gx, gy = latlon(home, -10.0, 5.0)
    action.goto_location(gx * 1e-7, gy * 1e-7, origin_alt + 6.0, 0.0)
    print("goto sent", flush=True)
    wait_truth(lambda r: math.dist((float(r["east"]), float(r["north"]), float(r["up"])),
                                   (-10.0, 5.0, 6.0)) < 0.5)
    print("goto reached", flush=True)
    t_start = time.time()
    print("mission start", t_start, flush=True)
    mission.start_mission()
    wait_truth(lambda r: float(r["time_unix"]) > t_start and r["armed"] == "0", timeout=90)
    print("done", flush=True)
""")


def test_mavsdk_mission_raw_goto_and_typed_params(processes, tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                           str(tmp_path / "run")), stderr=None)
    info = read_ready(sim)
    script = tmp_path / "mission.py"
    script.write_text(MISSION_AND_GOTO)
    client = processes.start([sys.executable, str(script), info["vehicles"][0]["mavsdk_url"],
                              str(tmp_path / "run" / "truth.csv"), str(info["origin"]["alt"])])
    out, _ = client.communicate(timeout=240)
    assert client.returncode == 0 and "done" in out, out
    assert "FRAME_CLASS 1" in out and "SYSID_THISMAV 1" in out and "WPNAV_SPEED 500.0" in out
    assert "mission equal 5" in out
    rx = control(info["control"], "status")["vehicles"][0]["rx"]
    print("rx", rx)
    assert rx["over_budget"] == 0 and rx["malformed"] == 0, rx    # MAVSDK is never throttled
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    rows = read_truth(tmp_path / "run")
    t_start = float(out.split("mission start ")[1].split()[0])
    flown = [r for r in rows if float(r["time_unix"]) > t_start]
    path = [(float(r["east"]), float(r["north"]), float(r["up"])) for r in flown]
    for waypoint in ((0.0, 15.0, 5.0), (10.0, 15.0, 8.0)):     # WPNAV_RADIUS 2 m
        assert min(math.dist(p, waypoint) for p in path) < 2.0, waypoint
    end = path[-1]
    assert math.dist(end[:2], (10.0, 15.0)) < 0.6 and abs(end[2]) < 0.01
    modes = [r["mode"] for r in flown]
    assert flown[-1]["armed"] == "0" and set(modes[modes.index("AUTO"):]) == {"AUTO"}


FOUR_ON_THE_GCS_PORT = textwrap.dedent("""
    import sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw

    url = sys.argv[1]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(url)
    deadline = time.monotonic() + 30
    systems = {}
    while len(systems) < 4 and time.monotonic() < deadline:
        systems = {s.get_system_id(): s for s in sdk.get_systems() if s.has_autopilot()}
        time.sleep(0.2)
    assert sorted(systems) == [1, 2, 3, 4], sorted(systems)
    print("systems", sorted(systems), flush=True)
    system = systems[2]
    action = Action(system)
    for attempt in range(20):
        try:
            action.arm()
            break
        except Exception as exc:
            print("arm retry", exc, flush=True)
            time.sleep(0.5)
    action.set_takeoff_altitude(3.0)
    action.takeoff()
    time.sleep(4.0)
    offboard = Offboard(system)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        time.sleep(0.05)
    offboard.stop()
    action.land()
    print("done", flush=True)
""")


def test_four_vehicles_on_one_gcs_port_apply_each_setpoint_once(processes, tmp_path):
    from pymavlink import mavutil

    gcs_port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {
        "vehicles": [{"ports": {"client": free_udp_port()}} for _ in range(4)],
        "local_base": 0, "gcs_local_base": 0, "gcs_port": gcs_port, "tlog": True})
    run = tmp_path / "run"
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir", str(run)),
                          stderr=None)
    read_ready(sim)
    script = tmp_path / "four.py"
    script.write_text(FOUR_ON_THE_GCS_PORT)
    client = processes.start([sys.executable, str(script), f"udpin://127.0.0.1:{gcs_port}"])
    out, _ = client.communicate(timeout=180)
    assert client.returncode == 0 and "done" in out, out
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    # every copy MAVSDK sent, as each vehicle's socket received it (the tlogs)
    copies = {}
    for sysid in (1, 2, 3, 4):
        log = mavutil.mavlink_connection(str(run / f"vehicle-{sysid}.tlog"))
        n = 0
        while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
            n += m.target_system == 2
        copies[sysid] = n
    with open(run / "setpoints.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and {r["sysid"] for r in rows} == {"2"}
    # one copy reached each vehicle's socket; only vehicle 2's own copy was acted on
    assert copies[1] == copies[2] == copies[3] == copies[4] == len(rows), (copies, len(rows))
    assert sum(r["applied"] == "1" for r in rows) >= 40
    with open(run / "events.csv") as f:
        events = [r for r in csv.DictReader(f) if r["event"] in ("mode", "armed", "takeoff")]
    assert {r["sysid"] for r in events} == {"2"}             # the others never moved
    # each mode change happened once (with four copies acted on, LAND came three times)
    modes = [r["detail"].split(" (")[0] for r in events if r["event"] == "mode"]
    assert modes and len(modes) == len(set(modes)), modes
