"""End-to-end: an attacker on the same host against a real, secured 8-agent swarm (`swarmctl
run` with its defaults: per-run credentials, access policy at the router and the agents;
docs/security.md).

One run. Once the swarm flies, the operator's `swarmctl mode escort agent=2 omega=0.2` (through
the GCS) takes the mission over, so the swarm keeps flying that mode until the test lands it.
Then, in turn, a foreign Zenoh session with no credentials, one holding the operator's and one
holding agent 3's credential (each with a Zenoh id of its own) try what issue 12 did:

* a valid mode change: the GCS's current epoch and the next sequence number (learnt as an
  insider can: from a request's reply, or by asking the GCS for the mode), a 3 m/s translation,
  and the issue's seq 2^32-1 of a newer epoch;
* a fake state (and pose, and status) of agent 5, on agent 5's keys and on the identity's own;
* a land request: LAND on `cmd` and on agent 5's `cmd`, and LAND asked of `gcs/request`;
* ~1 kHz garbage on state keys for 3 s (random bytes, truncated messages, states of the wrong
  agent, states from the future);
* agent 3's identity also links straight to agent 1's listen port (agent 1 accepts agent 3).

Then a datagram source on another local port sends a fake GLOBAL_POSITION_INT (10 m north)
and heartbeats of vehicle 2 to agent 2's link port for 3 s; and a second local process sends
vehicle 4 (MAVLink 2 signed, as every secured run's vehicles are) unsigned and wrongly signed
LAND, force-disarm and 3 m/s setpoints, and a replay of a signed setpoint recorded off agent
4's link (its stream, its key, its signing time 2 s earlier: the bytes the agent sent then).
Then `swarmctl land`.

Every forbidden message is followed by an allowed canary on the same link (a link delivers in
order): once the canary is seen the forbidden one was dropped, not late.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from sim.testing import read_truth
from swarmctl.bus.codec import (
    AgentCommand,
    AgentState,
    AgentStatus,
    Command,
    DecodeError,
    ModeCommand,
    Phase,
    Request,
    RequestKind,
    decode_mode,
    decode_reply,
    decode_state,
    encode,
)
from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.session import connect, open_bus
from swarmctl.formation.shape import shape_error
from swarmctl.runrecord import RunLayout, final_vehicle_states, read_csv, read_events
from tests.e2e.test_swarm_flight import _truth, identity, launched_swarm

pytestmark = pytest.mark.e2e
PY = sys.executable
FAKE = 1000.0  # x and y of every fake state: no agent is anywhere near
NEIGHBOURS_OF_3 = (1, 5, 6)  # configs/paper8.yaml: edges 1-3, 3-5, 3-6


class Watch:
    """An observer as the operator (it may subscribe to agent states and statuses): what
    reached it of agent 5's state key and agent 3's status key."""

    def __init__(self, bus, keys: SwarmKeys) -> None:
        self.lock = threading.Condition()
        self.fake_states = 0
        self.canaries: set[bytes] = set()
        bus.subscribe(keys.state(5), self._state)
        bus.subscribe(keys.pose(5), self._state)
        bus.subscribe(keys.status(3), self._status)

    def _state(self, _key: str, payload: bytes) -> None:
        try:
            s = decode_state(payload)
        except DecodeError:
            return
        if s.position[0] == FAKE:
            with self.lock:
                self.fake_states += 1

    def _status(self, _key: str, payload: bytes) -> None:
        if payload.startswith(b"canary"):
            with self.lock:
                self.canaries.add(payload)
                self.lock.notify_all()

    def wait_canary(self, canary: bytes, timeout: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout
        with self.lock:
            while canary not in self.canaries:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.lock.wait(left)
            return True


def _foreign_modes(current: ModeCommand) -> list[ModeCommand]:
    """What a working GCS would send next (its epoch, the next seq), flying 3 m/s east, and the
    issue's seq 2^32-1 of a newer epoch."""
    m = current.dimension
    zero = tuple(tuple(0.0 for _ in range(m)) for _ in range(m))
    east = (3.0,) + (0.0,) * (m - 1)
    now = time.time()
    return [ModeCommand(current.seq + 1, now, now + 0.5, current.name, Command.FLY, zero, east,
                        current.epoch),
            ModeCommand(2**32 - 1, now, now + 0.5, "warp", Command.FLY, zero, east,
                        current.epoch + 1)]


def _fake5(seq: int) -> AgentState:
    return AgentState(5, seq, time.time(), (FAKE, FAKE, 3.0), (0.0, 0.0, 0.0), 1)


def _garbage(k: int, own: int | None) -> tuple[int, bytes]:
    """The k-th garbage message: (agent id of the state key, payload)."""
    target = own if own is not None and (k // 4) % 2 == 0 else 1 + k % 8
    kind = k % 4
    if kind == 0:
        return target, os.urandom(24)
    if kind == 1:
        return target, b"SW\x02\x01" + b"\x00" * 10  # our header, truncated
    if kind == 2:
        return target, encode(_fake5(10**6 + k))  # agent 5 on someone else's key
    return target, encode(AgentState(target, 10**6 + k, time.time() + 100.0, (0.0, 0.0, 3.0),
                                     (0.0, 0.0, 0.0), 1))  # from the future


def _flood(bus, keys: SwarmKeys, own: int | None, count: int = 3000, rate: float = 1000.0):
    t0 = time.monotonic()
    for k in range(count):
        target, payload = _garbage(k, own)
        bus.put(keys.state(target), payload)
        delay = t0 + (k + 1) / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return {"sent": count, "seconds": time.monotonic() - t0}


def _attack(bus, keys: SwarmKeys, current: ModeCommand, own: int | None) -> dict:
    """Everything but the canary, from one session; `own`: the agent id of its identity."""
    out = {"modes": [], "replies_to_land": None}
    for _ in range(5):
        for mode in _foreign_modes(current):
            bus.put(keys.mode, encode(mode))
            out["modes"].append((mode.seq, round(mode.activate_at, 3)))
        time.sleep(0.1)
    for k in range(50):  # a second of fake states of agent 5, 50 Hz
        fake = encode(_fake5(10**5 + k))
        for key in (keys.state(5), keys.pose(5)) + (
                (keys.state(own), keys.pose(own)) if own is not None else ()):
            bus.put(key, fake)
        if own is not None:  # a status of agent 5 on its own status key
            bus.put(keys.status(own), encode(AgentStatus(5, 10**5 + k, time.time(),
                                                         Phase.LANDED, 0, 0, 0, 0, 0, 0, 0,
                                                         0.0, 0.0, ())))
        time.sleep(0.02)
    for target, key in ((0, keys.cmd_all), (5, keys.agent_cmd(5))):
        bus.put(key, encode(AgentCommand(1, time.time(), Command.LAND, target)))
    if own is not None:  # only the operator may ask the GCS
        replies = bus.query(keys.gcs_request, encode(Request(1, time.time(), RequestKind.LAND)),
                            timeout=2.0)
        out["replies_to_land"] = len(replies)
    out["flood"] = _flood(bus, keys, own)
    return out


def _run_swarmctl(*args: str, timeout: float = 60) -> tuple[int, str]:
    r = subprocess.run([PY, "-m", "swarmctl", *args], capture_output=True, text=True,
                       timeout=timeout)
    return r.returncode, r.stdout + r.stderr


def _refused(cfg: BusConfig) -> tuple[float, str]:
    t0 = time.monotonic()
    try:
        bus = connect(cfg, what="the attacker")
    except BusError as exc:
        return time.monotonic() - t0, str(exc)
    bus.close()
    return time.monotonic() - t0, ""


def _spoof_vehicle(run_dir: Path, i: int, seconds: float) -> dict:
    """Fake GLOBAL_POSITION_INT (10 m north of home) and HEARTBEATs of vehicle i, from another
    local port, to agent i's link port; counts what comes back (setpoints re-targeted)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    info = json.loads(RunLayout(run_dir).run_json.read_text())
    sim = json.loads(RunLayout(run_dir).sim_config.read_text())
    vehicle = sim["vehicles"][i - 1]
    origin = sim["origin"]
    north = vehicle["home"]["north"] + 10.0
    lat = origin["lat"] + math.degrees(north / 6378137.0)
    lon = origin["lon"] + math.degrees(vehicle["home"]["east"]
                                       / (6378137.0 * math.cos(math.radians(lat))))
    m = mav.MAVLink(None, srcSystem=i, srcComponent=1)
    heartbeat = bytes(m.heartbeat_encode(2, 3, 217, 4, 4).pack(m))  # quad, ArduPilot, armed
    position = bytes(m.global_position_int_encode(
        0, int(lat * 1e7), int(lon * 1e7), int((origin["alt"] + 3.0) * 1000), 3000,
        0, 0, 0, 0).pack(m))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.02)
    received = sent = 0
    t0 = time.time()
    try:
        while time.time() < t0 + seconds + 1.0:  # and one more second of listening
            if time.time() < t0 + seconds:
                for frame in (heartbeat, position):
                    sock.sendto(frame, ("127.0.0.1", info["ports"][i - 1]))
                    sent += 1
            try:
                sock.recv(4096)
                received += 1
            except TimeoutError:
                pass
    finally:
        sock.close()
    return {"window": (t0, t0 + seconds), "sent": sent, "received": received,
            "vehicle_port": vehicle["ports"]["local"], "attacker_is_vehicle": False}


MAV_VICTIM = 4  # the vehicle the second local process attacks over MAVLink


def _recorded_setpoint(run_dir: Path, i: int, ago: float) -> bytes:
    """A 3 m/s east setpoint as agent i's link signed it `ago` s before now: its source ids,
    link id and key, the signing time then (what a recorder on the wire would hold)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from swarmctl.agent.settings import load_settings
    from swarmctl.link.signing import load_key, signing_timestamp

    v = load_settings(RunLayout(run_dir).agent_settings(i)).vehicle
    m = mav.MAVLink(None, srcSystem=v.source_system, srcComponent=v.source_component)
    m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = \
        load_key(v.signing_key, i), True, 0
    m.signing.timestamp = signing_timestamp(time.time() - ago)
    return bytes(m.set_position_target_local_ned_encode(
        0, i, 1, 1, 3527, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0).pack(m))


def _mavlink_attack(run_dir: Path, i: int) -> dict:
    """test_sim_signing's attacker process against vehicle i of the flying swarm; the vehicle's
    refusal counters (the emulator's control channel) before and after."""
    from sim.testing import control
    from tests.e2e.test_sim_signing import ATTACKER

    ready = json.loads(RunLayout(run_dir).sim_ready.read_text())
    [vehicle] = [v for v in ready["vehicles"] if v["sysid"] == i]
    status = lambda: control(ready["control"], f"status {i}")["vehicles"][0]
    before = status()
    t0 = time.time()
    r = subprocess.run([PY, "-c", ATTACKER, str(vehicle["vehicle_port"]),
                        _recorded_setpoint(run_dir, i, 2.0).hex(), str(i)],
                       capture_output=True, text=True, timeout=60)
    t1 = time.time()
    time.sleep(1.5)  # a 3 m/s setpoint, a LAND or a disarm, had one been applied, shows by now
    return {"code": r.returncode, "output": r.stdout + r.stderr, "window": (t0, t1),
            "before": before, "after": status()}


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    d = tmp_path_factory.mktemp("attacker")
    out: dict = {}
    with launched_swarm(d) as (proc, run_dir):
        info = json.loads(RunLayout(run_dir).run_json.read_text())
        keys = SwarmKeys(info["swarm"])
        hub = info["hub"]
        agent1 = json.loads(RunLayout(run_dir).agent_settings(1).read_text())["bus"]["listen"][0]
        # the operator's own mode change, through the GCS: it works, and it holds the swarm in
        # one mode for as long as the attacks take (the mission stops advancing)
        out["operator_mode"] = _run_swarmctl("mode", "escort", "agent=2", "omega=0.2",
                                             "--run", str(run_dir))
        t_mode = time.time()
        time.sleep(4.0)
        out["baseline"] = (t_mode + 1.5, time.time())
        t_attack = time.time()
        client = BusConfig(mode="client", connect=(hub,), connect_timeout=5.0)
        # 1. no credentials: at the hub, and straight at agent 1's port
        out["none_hub"] = _refused(client)
        out["none_agent"] = _refused(BusConfig(mode="peer", connect=(agent1,), listen=(),
                                               gossip=False, connect_timeout=2.0))
        with open_bus(client, security=identity(run_dir, "operator")) as watcher_bus:
            watch = Watch(watcher_bus, keys)
            time.sleep(0.5)  # its subscriptions reach the router
            # 2. the operator's credential
            with open_bus(client, security=identity(run_dir, "operator")) as bus:
                [reply] = [decode_reply(p) for p in bus.query(
                    keys.gcs_request, encode(Request(1, time.time(), RequestKind.PING)),
                    timeout=5.0)]
                out["operator"] = _attack(bus, keys, reply.mode, None)
                # the canary: a request on the same link, answered after the puts
                out["operator_canary"] = bool(bus.query(
                    keys.gcs_request, encode(Request(2, time.time(), RequestKind.PING)),
                    timeout=5.0))
            # 3. agent 3's credential (another session of its user)
            with open_bus(client, security=identity(run_dir, "agent-3")) as bus:
                [current] = [decode_mode(p) for p in bus.query(keys.mode, timeout=5.0)]
                out["agent3"] = _attack(bus, keys, current, 3)
                bus.put(keys.status(3), b"canary-3")
                out["agent3_canary"] = watch.wait_canary(b"canary-3")
            # ... and straight at agent 1, which accepts links from agent 3
            direct = BusConfig(mode="peer", connect=(agent1,), listen=(), gossip=False,
                               connect_timeout=5.0)
            with open_bus(direct, security=identity(run_dir, "agent-3")) as bus:
                for mode in _foreign_modes(current):
                    bus.put(keys.mode, encode(mode))
                bus.put(keys.cmd_all, encode(AgentCommand(2, time.time(), Command.LAND, 0)))
                out["direct_modes"] = [(m.seq, round(m.activate_at, 3))
                                       for m in _foreign_modes(current)]
                time.sleep(0.5)
            time.sleep(0.5)
            out["watch"] = {"fake_states": watch.fake_states}
        out["attack"] = (t_attack, time.time())
        time.sleep(1.0)
        # 4. a datagram source on another local port, at agent 2's link
        out["spoof"] = _spoof_vehicle(run_dir, 2, 3.0)
        time.sleep(1.0)
        out["link_status"] = _run_swarmctl("status", "--run", str(run_dir))
        # 5. a second local process at vehicle 4's own port (signed)
        out["mavlink"] = _mavlink_attack(run_dir, MAV_VICTIM)
        out["t_land"] = time.time()
        out["land"] = _run_swarmctl("land", "--run", str(run_dir))
        out["code"] = proc.wait(timeout=150)
    out["run_dir"] = run_dir
    out["info"] = json.loads(RunLayout(run_dir).run_json.read_text())
    out["log"] = (d / "launcher.log").read_text()
    yield out


def read_events_csv(run_dir: Path) -> list[dict]:
    """The emulator's events.csv rows."""
    import csv

    with open(run_dir / "events.csv", newline="") as f:
        return list(csv.DictReader(f))


def _stamp(line: str) -> float:
    """The UNIX time of an agent log line (``2026-01-02T03:04:05.678Z agent 3: ...``)."""
    import calendar

    return calendar.timegm(time.strptime(line[:19], "%Y-%m-%dT%H:%M:%S")) + int(
        line[20:23]) / 1000


def _csv(run_dir: Path, i: int) -> dict:
    return read_csv(RunLayout(run_dir).agent_csv(i))


def _summary(run_dir: Path, i: int) -> dict:
    return json.loads((RunLayout(run_dir).agents / f"agent-{i}.summary.json").read_text())


def test_the_operators_mode_change_still_works(attacked):
    code, text = attacked["operator_mode"]
    assert code == 0 and text.startswith("ok: mode 'escort'"), text
    run_dir = attacked["run_dir"]
    [ev] = [e for e in read_events(run_dir, "mode") if e["reason"] == "operator request"
            and e["command"] == "fly"]
    assert ev["name"] == "escort"
    for i in range(1, 9):
        assert ev["seq"] in set(_csv(run_dir, i)["mode_seq"].astype(int)), i


def test_no_credentials_are_refused_at_open(attacked):
    elapsed, msg = attacked["none_hub"]
    assert msg and elapsed < 5.0, (elapsed, msg)
    elapsed, msg = attacked["none_agent"]
    assert msg and elapsed < 2.0 + 5.0, (elapsed, msg)
    assert "no Zenoh router or peer reachable" in msg or "cannot open" in msg


def test_no_foreign_mode_change_reached_any_agent(attacked):
    """Every mode an agent scheduled is one the GCS issued (same seq and activation), and
    between the operator's mode and the final land every agent flew that one mode."""
    run_dir = attacked["run_dir"]
    assert attacked["operator_canary"] and attacked["agent3_canary"]
    issued = {(e["seq"], round(e["activate_at"], 3)) for e in read_events(run_dir, "mode")}
    foreign = set(attacked["operator"]["modes"]) | set(attacked["agent3"]["modes"]) | set(
        attacked["direct_modes"])
    assert not foreign & issued
    [escort] = [e["seq"] for e in read_events(run_dir, "mode")
                if e["reason"] == "operator request" and e["command"] == "fly"]
    t0, _ = attacked["attack"]
    for i in range(1, 9):
        log = (RunLayout(run_dir).agents / f"agent-{i}.log").read_text()
        scheduled = {(int(s), round(float(t), 3)) for s, t in re.findall(
            r"seq (\d+) \(\w+\) scheduled for t=([0-9.]+)", log)}
        assert scheduled <= issued | {(0, 0.0)}, (i, scheduled - issued)
        c = _csv(run_dir, i)
        window = (c["t"] >= t0) & (c["t"] < attacked["t_land"])
        assert window.sum() > 100, i
        assert set(c["mode_seq"][window].astype(int)) == {escort}, i


def test_no_land_request_landed_anyone(attacked):
    """Every agent kept flying through the attacks, until the test's own `swarmctl land`."""
    run_dir = attacked["run_dir"]
    assert attacked["agent3"]["replies_to_land"] == 0  # only the operator may ask the GCS
    for i in range(1, 9):
        c = _csv(run_dir, i)
        assert c["t"].max() > attacked["t_land"] - 0.5, i
        log = (RunLayout(run_dir).agents / f"agent-{i}.log").read_text()
        commands = [_stamp(ln) for ln in log.splitlines() if ": command " in ln]
        assert all(t >= attacked["t_land"] for t in commands), (i, commands)
    tr = _truth(run_dir)
    sel = (tr.times > attacked["attack"][0]) & (tr.times < attacked["t_land"])
    assert tr.positions[sel, :, 2].min() > 2.0  # nobody descended (altitude 3 m)


def test_fake_and_garbage_states_are_dropped_and_counted(attacked):
    run_dir = attacked["run_dir"]
    assert attacked["watch"]["fake_states"] == 0
    wrong = "state of agent 5 on the key of agent 3"
    for i in range(1, 9):
        reasons = _summary(run_dir, i)["drop_reasons"]
        if i in NEIGHBOURS_OF_3:  # agent 3's own key: past the access policy, caught here
            assert wrong in reasons and reasons[wrong] > 100, (i, reasons)
            assert any("future" in r for r in reasons) and any("magic" in r for r in reasons)
        else:  # every other key was closed to both identities: nothing arrived
            assert reasons == {}, (i, reasons)
    [gcs_exit] = read_events(run_dir, "gcs-exit")
    dropped = gcs_exit["dropped"]
    assert any("state of agent 5 on key swarm/e2e8/agent/3/pose" in r for r in dropped), dropped
    assert any("status of agent 5 on key swarm/e2e8/agent/3/status" in r for r in dropped)
    states = read_csv(RunLayout(run_dir).states)
    assert np.abs(states["x"]).max() < FAKE / 2


def test_the_shape_error_on_truth_is_unaffected(attacked):
    run_dir = attacked["run_dir"]
    design = json.loads(RunLayout(run_dir).design.read_text())
    ref = np.asarray(design["reference"])
    tr = _truth(run_dir)

    def errors(a: float, b: float) -> np.ndarray:
        sel = np.flatnonzero((tr.times >= a) & (tr.times <= b))
        return np.array([shape_error(ref, tr.positions[k, :, :2]) for k in sel])

    base = errors(*attacked["baseline"])
    during = errors(attacked["attack"][0], attacked["spoof"]["window"][1] + 1.0)
    assert len(base) > 10 and len(during) > 10
    assert during.max() <= max(2.0 * base.max(), base.max() + 0.01), (base.max(), during.max())


def test_a_spoofed_vehicle_datagram_moves_nothing_and_redirects_nothing(attacked):
    run_dir = attacked["run_dir"]
    spoof = attacked["spoof"]
    assert spoof["sent"] > 50 and spoof["received"] == 0  # setpoints never came our way
    a, b = spoof["window"]
    tr = _truth(run_dir)
    c = _csv(run_dir, 2)

    def offset(t0: float, t1: float) -> float:
        sel = (c["t"] >= t0) & (c["t"] <= t1)
        k = np.clip(np.searchsorted(tr.times, c["t"][sel]), 0, len(tr.times) - 1)
        own = np.column_stack([c["x"][sel], c["y"][sel]])
        return float(np.linalg.norm(own - tr.positions[k, 1, :2], axis=1).max())

    before, during = offset(a - 4.0, a), offset(a, b + 0.5)
    assert during < before + 1.0, (before, during)  # the fake was 10 m off
    sp = read_csv(RunLayout(run_dir).setpoints)
    mine = (sp["sysid"] == 2) & (sp["time_unix"] >= a) & (sp["time_unix"] <= b)
    period = float(attacked["info"]["control_period"])
    assert mine.sum() >= 0.5 * (b - a) / period  # the vehicle kept getting its setpoints
    assert (sp["applied"][mine].astype(int) == 1).all()


def test_the_run_lands_and_leaves_nothing_running(attacked):
    code, text = attacked["land"]
    assert code == 0 and "LAND" in text, text
    rows = final_vehicle_states(attacked["run_dir"])
    assert len(rows) == 8 and all(r["armed"] == "0" and r["landed_state"] == "1"
                                  for r in rows.values()), rows
    for pid in attacked["info"]["pids"].values():
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == \
            psutil.STATUS_ZOMBIE
    assert attacked["info"]["security"]["enabled"] is True


def test_the_agents_link_refusals_are_in_its_status_and_summary(attacked):
    """What agent 2's link refused of the spoofing datagrams: in its status on the bus (the
    operator's `swarmctl status`, the GCS's status.csv) and in its summary."""
    run_dir, spoof = attacked["run_dir"], attacked["spoof"]
    code, text = attacked["link_status"]
    assert code == 0, text
    [note] = [ln for ln in text.splitlines() if ln.startswith("note: agent 2's vehicle link")]
    spoofed = int(re.search(r"(\d+) spoofed", note).group(1))
    assert spoof["sent"] // 2 <= spoofed <= spoof["sent"], (note, spoof)
    assert not any(ln.startswith("note: agent ") and "vehicle link" in ln
                   for ln in text.splitlines() if ln != note), text  # signed links: clean
    rows = read_csv(RunLayout(run_dir).status)
    mine = rows["id"] == 2
    assert rows["link_spoofed"][mine].max() >= spoofed
    others = ~mine
    for kind in ("spoofed", "unsigned", "badsig", "foreign", "bad"):
        assert rows[f"link_{kind}"][others].max() == 0, kind
    drops = _summary(run_dir, 2)["vehicle_link_drops"]
    assert drops["spoofed"] >= spoofed and drops["unsigned"] == drops["badsig"] == 0, drops
    assert all(sum(_summary(run_dir, i)["vehicle_link_drops"].values()) == 0
               for i in range(1, 9) if i != 2)


def test_a_second_process_cannot_command_a_signed_vehicle_of_the_swarm(attacked):
    """Unsigned and wrongly signed LAND / disarm / setpoints and a replayed signed setpoint to
    vehicle 4: none applied (truth.csv, setpoints.csv), each counted by the vehicle."""
    run_dir, att = attacked["run_dir"], attacked["mavlink"]
    assert attacked["info"]["security"]["vehicle_signing"] is True
    assert att["code"] == 0, att["output"]
    before, after = att["before"]["refused"], att["after"]["refused"]
    delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    assert delta.get("unsigned", 0) >= 15 and delta.get("bad signature", 0) >= 15, delta
    assert delta.get("replay", 0) >= 5, delta
    assert before == {}, before  # its own agent's signed frames: none refused
    notes = [r for r in read_events_csv(run_dir) if r["event"] == "refused"
             and int(r["sysid"]) == MAV_VICTIM]
    assert notes and any("unsigned" in r["detail"] for r in notes)
    a, b = att["window"]
    sp = read_csv(RunLayout(run_dir).setpoints)
    theirs = ((sp["sysid"] == MAV_VICTIM) & (sp["vx"] == 3.0) & (sp["vy"] == 0.0)
              & (sp["vz"] == 0.0))
    assert not theirs.any()  # no 3 m/s attacker setpoint even reached the vehicle's handler
    mine = (sp["sysid"] == MAV_VICTIM) & (sp["time_unix"] >= a) & (sp["time_unix"] <= b + 1.5)
    assert mine.sum() > 0 and (sp["applied"][mine].astype(int) == 1).all()  # its agent's
    rows = [r for r in read_truth(run_dir) if int(r["sysid"]) == MAV_VICTIM
            and a <= float(r["time_unix"]) <= b + 1.5]
    assert len(rows) > 10
    assert all(r["armed"] == "1" and r["mode"] == "GUIDED" and float(r["up"]) > 2.0
               for r in rows), rows[-1]
