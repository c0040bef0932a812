"""Fault injection over real UDP, `swarmctl sim`, SIGINT, and mavlogdump on the tlog."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from sim.testing import read_ready, write_config
from tests.e2e.test_sim_mavlink import Client, start, truth
from tests.helpers import free_udp_port

pytestmark = pytest.mark.e2e


def rate(c: Client, seconds: float = 2.0) -> float:
    """LOCAL_POSITION_NED received per second of the vehicle's own clock (backlog-proof)."""
    stamps, deadline = [], time.monotonic() + seconds + 0.5
    while time.monotonic() < deadline:
        msg = c.m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
        if msg is not None:
            stamps.append(msg.time_boot_ms)
    t0 = stamps[-1] - 1000 * seconds
    return sum(1 for t in stamps if t > t0) / seconds


def test_loss_latency_and_noise(processes, tmp_path):
    faults = {"loss_out": 0.5, "latency": 0.25, "position_noise": 0.5}
    proc, info = start(processes, tmp_path, n=2, vehicles=[
        {"sysid": 1, "ports": {"client": free_udp_port()}, "faults": faults},
        {"sysid": 2, "ports": {"client": free_udp_port()}}])
    lossy = Client(info["vehicles"][0]["url"], sysid=1)
    clean = Client(info["vehicles"][1]["url"], sysid=2)
    r_lossy, r_clean = rate(lossy), rate(clean)
    assert 0.3 < r_lossy / r_clean < 0.7, (r_lossy, r_clean)
    xs = [lossy.wait("LOCAL_POSITION_NED", 10).x for _ in range(20)]
    assert max(xs) - min(xs) > 0.3                     # noisy reports of a vehicle at rest
    for _ in range(20):                                # lost ACKs: retry like a GCS does
        t0 = time.monotonic()
        if lossy.command(400, 1, timeout=1.5) == 0:
            break
    assert time.monotonic() - t0 >= 0.25               # at least one way of latency
    proc.terminate()
    assert proc.wait(timeout=15) == 0
    rows = truth(tmp_path / "run", 1)
    assert all(float(r["east"]) == 0.0 and float(r["north"]) == 0.0 for r in rows)


def test_wind_drifts_the_true_position(processes, tmp_path):
    proc, info = start(processes, tmp_path, extra=("--wind", "1,0,0"))
    c = Client(info["vehicles"][0]["url"])
    assert c.command(176, 1, 4) == 0 and c.command(400, 1) == 0
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2) == 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4.0:                 # velocity control at 0: drift with wind
        c.velocity(0, 0, 0)
        time.sleep(0.1)
    proc.terminate()
    assert proc.wait(timeout=15) == 0
    rows = truth(tmp_path / "run")
    assert float(rows[-1]["east"]) > 1.0 and abs(float(rows[-1]["north"])) < 0.01


def test_swarmctl_sim_entry_point_sigint_and_clean_errors(processes, tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path / "s.json", {"vehicles": [{"ports": {"client": port}}],
                                             "local_base": 0, "gcs_port": 0})
    proc = processes.swarmctl("sim", "--config", str(cfg), "--run-dir", str(tmp_path / "run"),
                              "--truth-rate", "50", stderr=None)
    info = read_ready(proc)
    assert info["vehicles"][0]["client_port"] == port
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=15) == 0
    with open(tmp_path / "run" / "truth.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2 and rows[-1]["sysid"] == "1"   # the first row and the one at exit
    bad = write_config(tmp_path / "bad.json", {"flavour": "inav"})
    out = subprocess.run([sys.executable, "-m", "swarmctl", "sim", "--config", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "swarmctl sim: error:" in out.stderr and "bad.json: flavour: unknown value 'inav'; " \
        "use one of: ardupilot, px4" in out.stderr


def test_mavlogdump_reads_the_tlog(processes, tmp_path):
    proc, info = start(processes, tmp_path, extra=("--tlog",))
    c = Client(info["vehicles"][0]["url"])
    assert c.command(400, 1) == 0
    time.sleep(0.3)
    proc.terminate()
    assert proc.wait(timeout=15) == 0
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "vehicle-1.tlog"))
    kinds = set()
    while (msg := log.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_LONG", "COMMAND_ACK"} <= kinds
    tool = Path(sys.executable).parent / "mavlogdump.py"
    if not tool.exists():
        pytest.skip("mavlogdump.py not installed")
    out = subprocess.run([sys.executable, str(tool), "--types", "COMMAND_ACK,HEARTBEAT",
                          str(tmp_path / "run" / "vehicle-1.tlog")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "COMMAND_ACK" in out.stdout and "HEARTBEAT" in out.stdout
