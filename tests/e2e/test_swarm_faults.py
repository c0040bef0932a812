"""End-to-end faults of the ground station on a real 8-agent swarm (`swarmctl run`), read off the
emulator's ground truth: no single fault may leave a vehicle flying uncontrolled.

* GCS killed (SIGKILL) mid-flight: the router keeps the bus up, `swarmctl land` still reaches the
  agents, the launcher restarts the GCS, whose new epoch makes the agents obey its HOLD and LAND
  although its sequence numbers start again; every vehicle ends landed and disarmed.
* GCS stopped for 5 s (SIGSTOP/SIGCONT): a stall of the GCS is not the loss of every agent; the
  mission goes on and completes.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from swarmctl.runrecord import RunLayout, final_vehicle_states, read_events
from tests.e2e.test_swarm_flight import launched_swarm

pytestmark = pytest.mark.e2e
PY = sys.executable


def _pids(run_dir):
    return json.loads(RunLayout(run_dir).run_json.read_text())["pids"]


def _all_landed_and_disarmed(run_dir) -> bool:
    rows = final_vehicle_states(run_dir)
    return len(rows) == 8 and all(r["armed"] == "0" and r["landed_state"] == "1"
                                  for r in rows.values())


def _nothing_left(info) -> list[int]:
    return [pid for pid in info["pids"].values() if psutil.pid_exists(pid)
            and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]


def test_gcs_killed_mid_flight_the_swarm_lands_under_a_restarted_gcs(tmp_path):
    with launched_swarm(tmp_path) as (proc, run_dir):
        os.kill(_pids(run_dir)["gcs"], signal.SIGKILL)
        t_kill = time.time()
        land = subprocess.run([PY, "-m", "swarmctl", "land", "--run", str(run_dir)],
                              capture_output=True, text=True, timeout=60)
        assert land.returncode == 0, land.stdout + land.stderr
        assert "LAND" in land.stdout
        code = proc.wait(timeout=120)
    info = json.loads(RunLayout(run_dir).run_json.read_text())
    assert code == 1 and info["outcome"] == "gcs-crash", info
    assert "restarted it to land the swarm" in info["reason"]
    assert _all_landed_and_disarmed(run_dir), final_vehicle_states(run_dir)
    assert _nothing_left(info) == []
    # the restarted GCS announced itself and its modes were flown although their sequence
    # numbers restarted (a new epoch)
    assert read_events(run_dir, "gcs-restart")
    for i in range(1, 9):
        log = (RunLayout(run_dir).agents / f"agent-{i}.log").read_text()
        seqs = [int(s) for s in re.findall(r"mode '[^']+' seq (\d+) \(\w+\) scheduled", log)]
        assert seqs and min(seqs[seqs.index(max(seqs)):]) < max(seqs), log[-1500:]
    # landed within a bounded time of the kill (take-off altitude 3 m at ~0.5-1 m/s)
    landed = [e["t"] for e in read_events(run_dir, "landed")]
    assert landed and landed[-1] - t_kill < 60


def test_a_stalled_gcs_is_not_the_loss_of_the_swarm(tmp_path):
    with launched_swarm(tmp_path) as (proc, run_dir):
        gcs = _pids(run_dir)["gcs"]
        os.kill(gcs, signal.SIGSTOP)
        time.sleep(5.0)
        os.kill(gcs, signal.SIGCONT)
        code = proc.wait(timeout=150)
    info = json.loads(RunLayout(run_dir).run_json.read_text())
    assert code == 0 and info["outcome"] == "completed", info
    assert read_events(run_dir, "stall"), "the GCS did not notice its own stall"
    assert not read_events(run_dir, "lost"), read_events(run_dir, "lost")
    assert _all_landed_and_disarmed(run_dir)


def test_agents_land_on_their_own_without_a_ground_station(tmp_path):
    """The GCS stops answering (SIGSTOP) for longer than gcs_land_after: every agent holds after
    gcs_lost_after and lands after gcs_land_after by itself; the resumed GCS reports it."""
    failsafe = "failsafe: {gcs_lost_after: 2, gcs_land_after: 5}\n"
    with launched_swarm(tmp_path, failsafe) as (proc, run_dir):
        gcs = _pids(run_dir)["gcs"]
        os.kill(gcs, signal.SIGSTOP)
        t_stop = time.time()
        try:
            deadline = time.monotonic() + 40
            while not _all_landed_and_disarmed(run_dir) and time.monotonic() < deadline:
                time.sleep(0.5)
            t_down = time.time()
        finally:
            os.kill(gcs, signal.SIGCONT)
        assert _all_landed_and_disarmed(run_dir), final_vehicle_states(run_dir)
        assert t_down - t_stop < 5 + 25  # gcs_land_after + the descent from 3 m, bounded
        code = proc.wait(timeout=120)
    for i in range(1, 9):
        log = (RunLayout(run_dir).agents / f"agent-{i}.log").read_text()
        assert "no ground station heard for" in log and "failsafe: no ground station" in log
    info = json.loads(RunLayout(run_dir).run_json.read_text())
    assert code == 1 and info["outcome"] == "aborted", info  # truthful: not "completed"
    # the GCS, back, sees agents that landed on their own (or whose processes had ended): the
    # first it sees aborts the mission; the others may already be down when it looks again
    assert read_events(run_dir, "lost")


def _control(run_dir, line: str) -> dict:
    """One command on the emulator's control channel (kill/revive SYSID)."""
    import socket

    ready = json.loads(RunLayout(run_dir).sim_ready.read_text())
    host, port = ready["control"].split(":")[1:]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(line.encode(), (host, int(port)))
        return json.loads(s.recv(4096))


def test_one_vehicle_link_lost_for_15_s_its_neighbours_hold_and_nothing_runs_away(tmp_path):
    from swarmctl.runrecord import read_csv

    victim = 3
    with launched_swarm(tmp_path) as (proc, run_dir):
        assert _control(run_dir, f"kill {victim}")["ok"]
        t_kill = time.time()
        time.sleep(15.0)
        assert _control(run_dir, f"revive {victim}")["ok"]
        t_revive = time.time()
        time.sleep(6.0)
    lay = RunLayout(run_dir)
    settings = json.loads(lay.agent_settings(victim).read_text())
    stale_after = settings["stale_after"]
    for j in settings["row"]["neighbours"]:  # they stop flying around a ghost
        rows = read_csv(lay.agents / f"agent-{j}.csv")
        held = rows["t"][(rows["hold"] == 1) & (rows["t"] > t_kill)]
        assert held.size and held[0] - t_kill <= stale_after + 0.5, (j, held[:1])
    [lost] = [e for e in read_events(run_dir, "lost") if e["agent"] == victim]
    assert "vehicle link" in lost["reason"]
    aborts = [e for e in read_events(run_dir, "phase") if e.get("abort")]
    assert aborts and str(victim) in aborts[0]["reason"]  # the mission's on_agent_lost (hold)
    # ground truth: no pair closer than 1 m while airborne, nobody racing after the revive
    from tests.e2e.test_swarm_flight import _truth

    tr = _truth(run_dir)
    P, V, t = tr.positions, tr.velocities, tr.times
    flying = P[:, :, 2] > 0.5
    for k in range(0, len(t), 5):
        pts = P[k][flying[k]]
        if len(pts) > 1:
            d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
            assert d[np.triu_indices(len(pts), 1)].min() >= 1.0, t[k]
    after = (t > t_revive) & (t < t_revive + 5)
    assert np.linalg.norm(V[after], axis=2).max() < 1.5  # held: not flying off at 3 m/s
    assert _all_landed_and_disarmed(run_dir)
