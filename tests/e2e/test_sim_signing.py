"""MAVLink 2 signing on an emulated vehicle, real processes over UDP: only frames signed with the
vehicle's key act; another local process's unsigned and wrongly signed LAND / force-disarm /
setpoints and a replayed signed setpoint change nothing on truth.csv and each is counted;
pymavlink and MAVProxy with the key fly it (`signing key`, `signing setup`), without it not."""

from __future__ import annotations

import csv
import hashlib
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sim.testing import control, emulator_command, read_ready, write_config  # noqa: E402
from tests.helpers import free_udp_port  # noqa: E402

pytestmark = pytest.mark.e2e
PY = sys.executable
PASS = "vehicle-1-passphrase-for-the-test"
KEY = hashlib.sha256(PASS.encode()).digest()
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def start(processes, tmp_path, signed: bool = True):
    key_file = tmp_path / "vehicle-1.key"
    key_file.write_text(PASS + "\n")
    os.chmod(key_file, 0o600)
    vehicle = {"ports": {"client": free_udp_port()}}
    if signed:
        vehicle["signing_key"] = str(key_file)
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [vehicle], "local_base": 0,
                                               "gcs_port": 0})
    proc = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                            str(tmp_path / "run")), stderr=None)
    return read_ready(proc)


def wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def truth(run: Path) -> dict:
    """The newest truth.csv row (rows reach the file every second)."""
    def last():
        try:
            with open(run / "truth.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        except FileNotFoundError:
            return None
        return rows[-1] if rows else None

    return wait_for(last, 10, "a truth.csv row")


def signed_client(url: str):
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    m.setup_signing(KEY, sign_outgoing=True)
    assert m.wait_heartbeat(timeout=20) is not None
    return m


def command(m, cmd, *params):
    while m.recv_match(blocking=False) is not None:  # what queued up (a full socket buffer
        pass                                          # would drop the ACK)
    m.mav.command_long_send(1, 1, cmd, 0, *params, *([0.0] * (7 - len(params))))
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    return None if ack is None else ack.result


# another local process: PORT REPLAY_HEX [SYSID] -> unsigned and wrongly signed LAND, force-disarm
# and a 3 m/s east setpoint (vz 0) to vehicle SYSID (default 1), and the replayed frame, 5 times
ATTACKER = """
import hashlib, socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as mav
port, replay = int(sys.argv[1]), bytes.fromhex(sys.argv[2])
v = int(sys.argv[3]) if len(sys.argv) > 3 else 1
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
def frames(m):
    return [m.command_long_encode(v, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(m),          # LAND
            m.command_long_encode(v, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(m),     # disarm
            m.set_position_target_local_ned_encode(0, v, 1, 1, 3527, 0, 0, 0, 3.0, 0, 0,
                                                   0, 0, 0, 0, 0).pack(m)]           # 3 m/s
unsigned = mav.MAVLink(None, srcSystem=255, srcComponent=190)
wrong = mav.MAVLink(None, srcSystem=255, srcComponent=190)
wrong.signing.secret_key = hashlib.sha256(b"a guessed passphrase").digest()
wrong.signing.sign_outgoing, wrong.signing.timestamp = True, int((time.time() - 1420070400) * 1e5)
for _ in range(5):
    for frame in frames(unsigned) + frames(wrong) + [replay]:
        s.sendto(bytes(frame), ("127.0.0.1", port))
        time.sleep(0.02)
"""


def test_another_process_cannot_command_a_signed_vehicle(processes, tmp_path):
    info = start(processes, tmp_path)
    run, veh = tmp_path / "run", info["vehicles"][0]
    m = signed_client(veh["url"])
    assert command(m, 176, 1, 4) == 0 and command(m, 400, 1) == 0  # the key holder flies it
    assert command(m, 22, 0, 0, 0, 0, 0, 0, 4) == 0
    wait_for(lambda: float(truth(run)["up"]) > 3.8, 30, "the climb")
    # one signed setpoint (zero velocity) the attacker "recorded", sent once by its owner
    sp = m.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 3527, 0, 0, 0, 0, 0, 0, 0, 0,
                                                    0, 0, 0)
    recorded = bytes(sp.pack(m.mav))
    m.write(recorded)
    time.sleep(0.5)
    before = control(info["control"], "status 1")["vehicles"][0]
    attacker = processes.start([PY, "-c", ATTACKER, str(veh["vehicle_port"]), recorded.hex()])
    assert attacker.wait(30) == 0, attacker.stdout.read()
    time.sleep(1.5)  # a 3 m/s setpoint, had it been applied, would show by now
    after = control(info["control"], "status 1")["vehicles"][0]
    row = truth(run)
    assert row["armed"] == "1" and row["mode"] == "GUIDED" and float(row["up"]) > 3.8
    assert abs(float(row["v_east"])) + abs(float(row["v_north"])) < 0.05
    assert after["setpoints_applied"] == before["setpoints_applied"]
    refused = after["refused"]
    assert refused.get("unsigned", 0) >= 15 and refused.get("bad signature", 0) >= 15
    assert refused.get("replay", 0) >= 5
    with open(run / "events.csv", newline="") as f:
        notes = [r for r in csv.DictReader(f) if r["event"] == "refused"]
    assert notes and "unsigned" in notes[0]["detail"]
    assert command(m, 21) == 0  # its owner still lands it
    wait_for(lambda: truth(run)["armed"] == "0", 40, "the landing")


def _mavproxy(processes, tmp_path, url, params=True):
    if not Path(MAVPROXY).exists():
        pytest.skip("mavproxy.py not installed")
    proxy = processes.start([PY, MAVPROXY, f"--master={url}"], stdin=subprocess.PIPE,
                            cwd=tmp_path, stop_grace=5.0)
    output: list[str] = []
    threading.Thread(target=lambda: output.extend(iter(proxy.stdout.readline, "")),
                     daemon=True).start()

    def wait_text(text: str, timeout: float) -> None:
        wait_for(lambda: any(text in line for line in output), timeout,
                 f"MAVProxy to print {text!r}:\n{''.join(output)[-3000:]}")

    def send(line: str) -> None:
        proxy.stdin.write(line + "\n")
        proxy.stdin.flush()

    wait_text("online system 1", 60)  # it reads the vehicle's signed frames without the key
    if params:  # an unsigned parameter request to a signed vehicle is refused: no download
        wait_text("Received", 60)
    return send, wait_text


def test_mavproxy_without_the_key_cannot_command_it_with_signing_key_it_flies(processes,
                                                                               tmp_path):
    info = start(processes, tmp_path)
    run = tmp_path / "run"
    send, wait_text = _mavproxy(processes, tmp_path, info["vehicles"][0]["url"], params=False)
    send("mode guided")
    send("arm throttle")
    time.sleep(3.0)
    assert truth(run)["armed"] == "0" and truth(run)["mode"] == "STABILIZE"
    assert control(info["control"], "status 1")["vehicles"][0]["refused"].get("unsigned", 0)
    send(f"signing key {PASS}")
    wait_text("Setup signing key", 10)
    send("mode guided")
    wait_for(lambda: truth(run)["mode"] == "GUIDED", 15, "GUIDED")
    send("arm throttle")
    wait_for(lambda: truth(run)["armed"] == "1", 15, "armed")
    send("takeoff 3")
    wait_for(lambda: float(truth(run)["up"]) > 2.8, 30, "the climb")
    send("mode land")
    wait_for(lambda: truth(run)["armed"] == "0", 40, "the landing")
    send("exit")


def test_mavproxy_signing_setup_installs_the_key_on_an_open_vehicle(processes, tmp_path):
    info = start(processes, tmp_path, signed=False)
    run, veh = tmp_path / "run", info["vehicles"][0]
    send, wait_text = _mavproxy(processes, tmp_path, veh["url"])
    send(f"signing setup {PASS}")
    wait_text("Setup signing key", 10)
    wait_for(lambda: control(info["control"], "status 1")["vehicles"][0]["signing"], 10,
             "the vehicle to take the key")
    send("mode guided")
    wait_for(lambda: truth(run)["mode"] == "GUIDED", 15, "GUIDED")
    send("arm throttle")
    wait_for(lambda: truth(run)["armed"] == "1", 15, "armed")
    # from now on an unsigned client is refused, as the key's owner intends
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{veh['vehicle_port']}", source_system=254)
    m.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    time.sleep(1.5)
    assert truth(run)["armed"] == "1"
    assert control(info["control"], "status 1")["vehicles"][0]["refused"].get("unsigned", 0)
    send("disarm")
    wait_for(lambda: truth(run)["armed"] == "0", 15, "disarmed by the key holder")
    send("exit")


def test_the_agents_signed_link_flies_a_signed_vehicle(processes, tmp_path):
    """swarmctl's agent link (link/vehicle.py) with the vehicle's key file: it signs, the
    vehicle signs back, and the link's own counters see no refused frame from the vehicle."""
    from swarmctl.link.config import VehicleConfig
    from swarmctl.link.vehicle import Origin, Vehicle

    info = start(processes, tmp_path)
    run, veh, o = tmp_path / "run", info["vehicles"][0], info["origin"]
    cfg = VehicleConfig(url=veh["url"], sysid=1, heartbeat_timeout=10.0,
                        peer=f"127.0.0.1:{veh['vehicle_port']}",
                        signing_key=str(tmp_path / "vehicle-1.key"))
    v = Vehicle(cfg, Origin(o["lat"], o["lon"], o["alt"]))
    try:
        v.wait_heartbeat()
        v.request_telemetry(20.0)
        v.set_offboard()
        v.arm()
        v.takeoff(2.0)
        v.wait_until(lambda: v.position is not None and v.position[2] > 1.8, 30, "the climb")
        v.land()
        v.wait_until(v.on_ground, 40, "touch-down")
        counters = v.link_counters()
    finally:
        v.close()
    assert counters.get("unsigned", 0) == 0 and counters.get("badsig", 0) == 0, counters
    status = control(info["control"], "status 1")["vehicles"][0]
    assert status["signing"] and not status["refused"], status
    wait_for(lambda: truth(run)["landed_state"] == "1", 10, "truth.csv to show it landed")
