"""The emulator over real UDP with pymavlink: connect, arm, take off, fly, land, refusals, rates."""

from __future__ import annotations

import csv
import json
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sim.testing import control, emulator_command, read_ready, write_config  # noqa: E402
from tests.helpers import free_udp_port  # noqa: E402

pytestmark = pytest.mark.e2e

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


def start(processes, tmp_path, n=1, flavour="ardupilot", extra=(), vehicles=None, **top):
    ports = [free_udp_port() for _ in range(n)]
    data = {"vehicles": vehicles or [{"sysid": i + 1, "ports": {"client": ports[i]}}
                                     for i in range(n)],
            "local_base": 0, "gcs_port": 0, "flavour": flavour, **top}
    cfg = write_config(tmp_path / "sim.json", data)
    proc = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                            str(tmp_path / "run"), *extra), stderr=None)
    info = read_ready(proc)
    return proc, info


class Client:
    """A pymavlink client of one vehicle with bounded waits."""

    def __init__(self, url: str, sysid: int = 1) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.sysid = sysid
        hb = self.m.wait_heartbeat(timeout=10)
        assert hb is not None, "no heartbeat"
        self.m.mav.srcSystem = 255

    def wait(self, kind, timeout=5.0, cond=lambda m: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.m.recv_match(type=kind, blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == self.sysid and cond(msg):
                return msg
        return None

    def command(self, cmd, *params, target=None, timeout=5.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(target or self.sysid, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", timeout, lambda a: a.command == cmd)
        return None if ack is None else ack.result

    def heartbeat(self, cond, timeout=5.0):
        return self.wait("HEARTBEAT", timeout, cond)

    def altitude(self):
        msg = self.wait("LOCAL_POSITION_NED", 2.0)
        return -msg.z

    def fresh_position(self):
        """The newest LOCAL_POSITION_NED (drains what queued up while we were not reading)."""
        last = None
        while True:
            msg = self.m.recv_match(type="LOCAL_POSITION_NED", blocking=False)
            if msg is None:
                break
            last = msg
        return last or self.wait("LOCAL_POSITION_NED", 2.0)

    def velocity(self, vn, ve, vd, mask=3527, frame=1):
        self.m.mav.set_position_target_local_ned_send(0, self.sysid, 1, frame, mask, 0, 0, 0,
                                                      vn, ve, vd, 0, 0, 0, 0, 0)


def truth(run_dir, sysid=1):
    with open(run_dir / "truth.csv") as f:
        return [r for r in csv.DictReader(f) if int(r["sysid"]) == sysid]


def stop(proc):
    proc.terminate()
    assert proc.wait(timeout=15) == 0


def test_ready_line_and_file_match(processes, tmp_path):
    proc, info = start(processes, tmp_path, n=2)
    on_disk = json.loads((tmp_path / "run" / "sim-ready.json").read_text())
    assert on_disk == info
    assert [v["sysid"] for v in info["vehicles"]] == [1, 2]
    assert info["vehicles"][0]["url"].startswith("udpin:127.0.0.1:")
    time.sleep(0.5)
    stop(proc)
    rows = truth(tmp_path / "run", 2)
    assert rows and float(rows[0]["east"]) == pytest.approx(3.0)


def test_arm_takeoff_fly_land_and_refusals(processes, tmp_path):
    proc, info = start(processes, tmp_path, params={"LAND_SPEED": 150, "WPNAV_SPEED_UP": 400})
    c = Client(info["vehicles"][0]["url"])
    assert c.command(22, 0, 0, 0, 0, 0, 0, 3) == FAILED           # takeoff while disarmed
    assert c.command(400, 1) == ACCEPTED                          # arm in STABILIZE
    assert c.command(22, 0, 0, 0, 0, 0, 0, 3) == FAILED           # takeoff not in GUIDED
    assert c.command(176, 1, 99) == DENIED                        # unknown mode
    assert c.command(176, 1, 4) == ACCEPTED                       # GUIDED
    assert c.heartbeat(lambda h: h.custom_mode == 4 and h.base_mode & 128) is not None
    assert c.command(22, 0, 0, 0, 0, 0, 0, -1) == DENIED          # bad altitude
    assert c.command(12345) == UNSUPPORTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 3) == ACCEPTED
    assert c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -2.9) is not None
    assert c.command(400, 0) == FAILED                            # disarm while flying
    start_pos = c.fresh_position()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:                            # 1 m/s east for 3 s
        c.velocity(0.0, 1.0, 0.0)
        time.sleep(0.1)
    end = c.wait("LOCAL_POSITION_NED", 5, lambda m: abs(m.vy) < 0.02 and m.y > start_pos.y + 1)
    assert end is not None, "vehicle never stopped after the setpoint timeout"
    # 3 s commanded + 3 s GUID_TIMEOUT at 1 m/s (minus the lag): 4..7 m east, no north motion
    assert 4.0 < end.y - start_pos.y < 7.0
    assert abs(end.x - start_pos.x) < 0.2
    assert c.command(21) == ACCEPTED
    disarmed = c.heartbeat(lambda h: not h.base_mode & 128, timeout=20)
    assert disarmed is not None and disarmed.custom_mode == 9
    ext = c.wait("EXTENDED_SYS_STATE", 3)
    assert ext.landed_state == 1
    stop(proc)
    rows = truth(tmp_path / "run")
    assert max(float(r["up"]) for r in rows) == pytest.approx(3.0, abs=0.2)
    assert float(rows[-1]["up"]) == pytest.approx(0.0, abs=0.01)
    assert rows[-1]["armed"] == "0"
    with open(tmp_path / "run" / "setpoints.csv") as f:
        sps = list(csv.DictReader(f))
    assert sps and all(s["applied"] == "1" for s in sps)


def test_setpoint_masks_frames_and_ignored(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    assert c.command(176, 1, 4) == ACCEPTED
    assert c.command(400, 1) == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2) == ACCEPTED
    assert c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -1.9) is not None
    c.velocity(1, 0, 0, mask=0x0E3F)            # a force setpoint (FORCE + acceleration)
    c.velocity(1, 0, 0, mask=3527, frame=6)     # GLOBAL_RELATIVE_ALT_INT frame: unsupported
    c.velocity(1, 0, 0, mask=3527 & ~1)         # x position used, y/z not: partial axes
    # position-only, LOCAL_NED: 2 m north of home at 2 m altitude, with a yaw of 90 deg
    c.m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x09F8, 2, 0, -2, 0, 0, 0, 0, 0, 0,
                                               1.5708, 0)
    pos = c.wait("LOCAL_POSITION_NED", 10, lambda m: abs(m.x - 2) < 0.05)
    assert pos is not None and abs(pos.y) < 0.05
    att = c.wait("ATTITUDE", 10, lambda a: abs(a.yaw - 1.5708) < 0.05)
    assert att is not None
    # body-frame velocity: forward is now east
    for _ in range(10):
        c.velocity(1, 0, 0, mask=3527, frame=8)
        time.sleep(0.1)
    moved = c.wait("LOCAL_POSITION_NED", 5, lambda m: m.vy > 0.5)
    assert moved is not None and abs(moved.vx) < 0.1
    echo = c.wait("POSITION_TARGET_LOCAL_NED", 3, lambda m: m.type_mask == 3527)
    assert echo is not None and echo.vy == pytest.approx(1.0, abs=1e-3)
    status = control(info["control"], "status")["vehicles"][0]
    assert status["setpoints_ignored"] == 3
    stop(proc)
    with open(tmp_path / "run" / "setpoints.csv") as f:
        ignored = [s["detail"] for s in csv.DictReader(f) if s["applied"] == "0"]
    assert len(ignored) == 3 and any("force" in d for d in ignored)


def test_rates_follow_set_message_interval(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    assert c.command(511, 32, 40_000) == ACCEPTED     # LOCAL_POSITION_NED at 25 Hz
    assert c.command(511, 30, 100_000) == ACCEPTED    # ATTITUDE at 10 Hz
    assert c.command(511, 65432, 100_000) == UNSUPPORTED
    time.sleep(0.5)
    counts = {"LOCAL_POSITION_NED": [], "ATTITUDE": []}
    deadline = time.monotonic() + 4.5
    while time.monotonic() < deadline:
        msg = c.m.recv_match(type=list(counts), blocking=True, timeout=0.2)
        if msg is not None:
            counts[msg.get_type()].append(msg.time_boot_ms)
    # count by the vehicle's own clock, so a slow client on a busy machine does not matter
    for name, hz in (("LOCAL_POSITION_NED", 25), ("ATTITUDE", 10)):
        stamps = counts[name]
        t0 = stamps[0] + 200
        window = [t for t in stamps if t0 <= t < t0 + 3000]
        assert abs(len(window) / 3.0 - hz) <= 0.1 * hz, (name, len(window))
    stop(proc)


def test_messages_for_other_sysids_are_ignored(processes, tmp_path):
    proc, info = start(processes, tmp_path, n=2)
    c = Client(info["vehicles"][0]["url"], sysid=1)
    assert c.command(400, 1, target=2, timeout=1.5) is None     # vehicle 1 must not answer
    assert c.heartbeat(lambda h: True).base_mode & 128 == 0
    assert control(info["control"], "status")["vehicles"][0]["foreign_ignored"] >= 1
    assert c.command(400, 1) == ACCEPTED                           # broadcast-free, own sysid
    stop(proc)


def test_mavlink1_commands_are_accepted(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    msg = c.m.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    c.m.write(msg.pack(c.m.mav, force_mavlink1=True))
    assert c.wait("COMMAND_ACK", 5, lambda a: a.command == 400).result == ACCEPTED
    stop(proc)


def test_garbage_never_crashes_it(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    port = info["vehicles"][0]["vehicle_port"]
    good = c.m.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.m.mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    junk = [os.urandom(n) for n in (1, 7, 64, 280, 1500)] + [good[:5], good[:-1], bad_crc,
                                                                b"\xfd" * 300, b"\xfe\xff" * 100]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(20):
            for j in junk:
                s.sendto(j, ("127.0.0.1", port))
    time.sleep(0.5)
    assert proc.poll() is None
    assert c.heartbeat(lambda h: h.base_mode & 128 == 0) is not None  # bad CRC arm not applied
    assert c.command(400, 1) == ACCEPTED
    stop(proc)


def test_px4_flavour_offboard_and_loss_failsafe(processes, tmp_path):
    proc, info = start(processes, tmp_path, flavour="px4")
    c = Client(info["vehicles"][0]["url"])
    hb = c.heartbeat(lambda h: True)
    assert hb.autopilot == 12 and hb.custom_mode == (4 << 16 | 3 << 24)
    assert c.command(400, 1) == ACCEPTED
    assert c.command(22, *[float("nan")] * 7) == ACCEPTED          # MIS_TAKEOFF_ALT 2.5 m
    assert c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -2.4) is not None
    assert c.heartbeat(lambda h: h.custom_mode == (4 << 16 | 3 << 24), 5) is not None
    assert c.command(176, 1, 6, 0) == TEMP_REJECTED                # OFFBOARD without a stream
    for _ in range(5):
        c.velocity(0, 0, 0)
        time.sleep(0.1)
    assert c.command(176, 1, 6, 0) == ACCEPTED
    seen_offboard = False
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not seen_offboard:
        c.velocity(0, 0, 0)
        hb = c.heartbeat(lambda h: True, 0.1)
        seen_offboard = hb is not None and hb.custom_mode == 6 << 16
    assert seen_offboard
    t_stop = time.monotonic()                                     # stream stops: 1 s failsafe
    back = c.heartbeat(lambda h: h.custom_mode == (4 << 16 | 3 << 24), 5)
    assert back is not None and time.monotonic() - t_stop < 3.0
    stop(proc)


def test_kill_on_request_and_die_at(processes, tmp_path):
    proc, info = start(processes, tmp_path, n=2, extra=("--die", "2@1.0"))
    c = Client(info["vehicles"][0]["url"])
    assert control(info["control"], "kill 1") == {"ok": True, "sysid": 1, "alive": False}
    time.sleep(0.3)
    while c.m.recv_match(blocking=False) is not None:
        pass
    assert c.wait("HEARTBEAT", 2.5) is None
    assert control(info["control"], "revive 1")["alive"] is True
    assert c.wait("HEARTBEAT", 3) is not None
    time.sleep(1.0)
    assert control(info["control"], "status")["vehicles"][1]["alive"] is False
    stop(proc)


def test_port_collision_and_bad_config_exit_nonzero(processes, tmp_path):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as pymavlink udpin does
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    cfg = write_config(tmp_path / "c.json", {"vehicles": [{"ports": {"client": free_udp_port(),
                                                                     "local": port}}],
                                             "gcs_port": 0})
    proc = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                            str(tmp_path / "r")))
    out, _ = proc.communicate(timeout=30)
    taken.close()
    assert proc.returncode == 2 and "SIM READY" not in out
    assert f"127.0.0.1:{port} is already in use" in out
    cfg = write_config(tmp_path / "bad.json", {"vehicles": [{"faults": {"loss_in": 2}}]})
    proc = processes.start(emulator_command("--config", str(cfg)))
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "vehicles[0].faults.loss_in" in out and "Traceback" not in out


def test_one_vehicle_per_process(processes, tmp_path):
    proc, info = start(processes, tmp_path, n=2, extra=("--process-per-vehicle",))
    assert len(info["processes"]) == 2 and [v["sysid"] for v in info["vehicles"]] == [1, 2]
    c = Client(info["vehicles"][1]["url"], sysid=2)
    assert c.command(400, 1) == ACCEPTED
    assert control(info["control"], "kill 2")["alive"] is False
    status = control(info["control"], "status")["vehicles"]
    assert [s["alive"] for s in status] == [True, False] and status[1]["armed"]
    time.sleep(0.5)
    stop(proc)
    assert truth(tmp_path / "run", 1) and truth(tmp_path / "run", 2)[-1]["alive"] == "0"


def test_gcs_link_sees_every_vehicle_and_each_command_runs_once(processes, tmp_path):
    gcs_port = free_udp_port()
    proc, info = start(processes, tmp_path, n=3, gcs_port=gcs_port, gcs_local_base=0)
    assert info["vehicles"][2]["gcs_url"] == f"udpin:127.0.0.1:{gcs_port}"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    seen: set[int] = set()
    deadline = time.monotonic() + 10
    while seen != {1, 2, 3} and time.monotonic() < deadline:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None:
            seen.add(hb.get_srcSystem())
    assert seen == {1, 2, 3}

    def acks(timeout):
        out, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if msg is not None and msg.command == 400:
                out.append(msg.get_srcSystem())
        return out

    # a command for vehicle 3 that reaches vehicle 1's socket is not vehicle 1's: dropped
    cmd = gcs.mav.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
    gcs.port.sendto(cmd, ("127.0.0.1", info["vehicles"][0]["gcs_vehicle_port"]))
    assert acks(1.5) == []
    # a GCS that sends every message to every vehicle it heard (MAVSDK, QGC): runs once
    for v in info["vehicles"]:
        gcs.port.sendto(cmd, ("127.0.0.1", v["gcs_vehicle_port"]))
    assert acks(3.0) == [3]
    status = control(info["control"], "status")["vehicles"]
    assert [s["armed"] for s in status] == [False, False, True]
    assert status[0]["foreign_ignored"] >= 2 and status[1]["foreign_ignored"] >= 1
    stop(proc)


def param(c: Client, name: str, timeout: float = 5.0):
    c.m.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)
    return c.wait("PARAM_VALUE", timeout, lambda p: p.param_id == name)


def test_a_parameter_set_before_a_restart_is_there_after_it(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    assert param(c, "GUID_TIMEOUT").param_value == 3.0
    c.m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 5.0, 9)
    assert c.wait("PARAM_VALUE", 5, lambda p: p.param_id == "GUID_TIMEOUT").param_value == 5.0
    c.m.close()
    stop(proc)
    saved = tmp_path / "run" / "sim-state" / "ardupilot-vehicle-1.json"
    assert json.loads(saved.read_text())["params"] == {"GUID_TIMEOUT": 5.0}
    proc, info = start(processes, tmp_path)                         # same run directory
    c = Client(info["vehicles"][0]["url"])
    assert param(c, "GUID_TIMEOUT").param_value == 5.0
    frame = param(c, "FRAME_CLASS")
    assert frame.param_type == 2 and frame.param_value == 1.0        # INT8, as Copter declares
    c.m.close()
    stop(proc)
    other = tmp_path / "elsewhere"                                   # --state-dir moves it
    proc, info = start(processes, tmp_path, extra=("--state-dir", str(other)))
    c = Client(info["vehicles"][0]["url"])
    assert param(c, "GUID_TIMEOUT").param_value == 3.0
    stop(proc)


def test_replies_go_to_the_client_that_asked_in_its_mavlink_version(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    a = Client(info["vehicles"][0]["url"])                           # listens on the client port
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)            # a second client, udpout
    b.bind(("127.0.0.1", 0))
    b.settimeout(0.2)
    vehicle = ("127.0.0.1", info["vehicles"][0]["vehicle_port"])
    enc = mavutil.mavlink.MAVLink(None, 250, 1)
    parser = mavutil.mavlink.MAVLink(None)
    parser.robust_parsing = True
    takeoff = enc.command_long_encode(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 3)  # refused: disarmed
    b.sendto(takeoff.pack(enc, force_mavlink1=True), vehicle)
    got, deadline = [], time.monotonic() + 5
    while time.monotonic() < deadline and not any(m.get_type() == "COMMAND_ACK" for _, m in got):
        try:
            data = b.recv(65535)
        except TimeoutError:
            continue
        got += [(data[0], m) for m in parser.parse_buffer(data) or []]
    acks = [(stx, m) for stx, m in got if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0][0] == 0xFE and acks[0][1].result == FAILED   # MAVLink 1, to b
    assert a.wait("STATUSTEXT", 3, lambda t: "Takeoff" in t.text) is not None  # all hear why
    assert a.wait("COMMAND_ACK", 1.5) is None                        # a did not ask
    b.close()
    stop(proc)


def test_sys_status_ftp_and_statustext_are_truthful(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    s = c.wait("SYS_STATUS", 3)
    geofence, gps, prearm, position_control = 0x100000, 0x20, 0x10000000, 0x4000
    assert not s.onboard_control_sensors_present & geofence
    assert s.onboard_control_sensors_present & gps and s.onboard_control_sensors_health & prearm
    assert not s.onboard_control_sensors_enabled & position_control   # disarmed
    assert c.command(176, 1, 4) == ACCEPTED and c.command(400, 1) == ACCEPTED
    assert c.m.messages["STATUSTEXT"].text.startswith("Arming motors")  # sent before the ACK
    s = c.wait("SYS_STATUS", 3, lambda m: m.onboard_control_sensors_enabled & position_control)
    assert s is not None
    payload = [0] * 251
    payload[3], payload[4] = 4, 12                                   # OpenFileRO
    payload[12:24] = list(b"@PARAM/param")
    t0 = time.monotonic()
    c.m.mav.file_transfer_protocol_send(0, 1, 1, payload)
    nak = c.wait("FILE_TRANSFER_PROTOCOL", 3)
    assert nak is not None and nak.payload[3] == 129 and time.monotonic() - t0 < 1.0
    assert c.command(207, 1) == UNSUPPORTED                          # no fence to enable
    stop(proc)


def test_global_int_and_acceleration_setpoints_fly(processes, tmp_path):
    proc, info = start(processes, tmp_path)
    c = Client(info["vehicles"][0]["url"])
    assert c.command(176, 1, 4) == ACCEPTED and c.command(400, 1) == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 3) == ACCEPTED
    assert c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -2.9) is not None
    home = info["vehicles"][0]["home"]
    from sim.geo import Origin

    o = info["origin"]
    lat, lon, _ = Origin(o["lat"], o["lon"], o["alt"]).to_global(home["east"] + 6.0,
                                                                  home["north"] + 4.0, 0.0)
    c.m.mav.set_position_target_global_int_send(0, 1, 1, 6, 0x0DF8, int(round(lat * 1e7)),
                                                int(round(lon * 1e7)), 5.0, 0, 0, 0, 0, 0, 0,
                                                0, 0)
    there = c.wait("LOCAL_POSITION_NED", 20, lambda m: abs(m.x - 4) < 0.1 and abs(m.y - 6) < 0.1
                   and abs(m.z + 5) < 0.1)
    assert there is not None
    for _ in range(10):                                              # 1 m/s^2 east for 1 s
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0,
                                                   0, 1.0, 0, 0, 0)
        time.sleep(0.1)
    moving = c.wait("LOCAL_POSITION_NED", 3, lambda m: m.vy > 0.5)
    assert moving is not None
    stop(proc)
    with open(tmp_path / "run" / "setpoints.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["applied"] == "1" and rows[0]["detail"] == "position"
    assert {r["detail"] for r in rows[1:]} == {"acceleration"}
