"""Unmodified MAVProxy connects, switches to GUIDED, arms, takes off and flies the emulator."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim.testing import emulator_command, read_ready, read_truth, write_config
from tests.helpers import free_udp_port

pytestmark = pytest.mark.e2e

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def wait_truth(run_dir: Path, cond, timeout: float) -> dict:
    """The first truth.csv row (flushed every second) that satisfies cond."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with open(run_dir / "truth.csv") as f:
            for row in csv.DictReader(f):
                if cond(row):
                    return row
        time.sleep(0.3)
    raise AssertionError("the emulator's truth never met the condition")


def test_mavproxy_arms_takes_off_and_flies(processes, tmp_path):
    if not Path(MAVPROXY).exists():
        pytest.skip("mavproxy.py not installed")
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                           str(tmp_path / "run")), stderr=None)
    info = read_ready(sim)
    # MAVProxy reads commands from stdin (not with --non-interactive); it writes mav.tlog in cwd
    proxy = processes.start([sys.executable, MAVPROXY, f"--master={info['vehicles'][0]['url']}"],
                            stdin=subprocess.PIPE, cwd=tmp_path)
    output: list[str] = []
    reader = threading.Thread(target=lambda: output.extend(iter(proxy.stdout.readline, "")),
                              daemon=True)
    reader.start()

    def wait_for(text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in output):
                return
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {text!r}:\n{''.join(output)}")

    def send(line: str) -> None:
        proxy.stdin.write(line + "\n")
        proxy.stdin.flush()

    wait_for("online system 1", 60)
    wait_for("Received", 30)  # the parameter download finished
    send("mode guided")
    wait_for("GUIDED", 10)
    send("arm throttle")
    wait_for("ARMED", 10)
    send("takeoff 3")
    wait_truth(tmp_path / "run", lambda r: float(r.get("up") or 0) > 2.8, 30)
    send("velocity 1 0 0")    # 1 m/s north once: flies until GUID_TIMEOUT (3 s) stops it
    wait_truth(tmp_path / "run", lambda r: float(r.get("north") or 0) > 1.5, 30)
    time.sleep(2.5)
    send("mode land")
    wait_for("LAND", 10)
    time.sleep(1)
    send("exit")
    try:
        proxy.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proxy.kill()
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    rows = read_truth(tmp_path / "run")
    top = max(float(r["up"]) for r in rows)
    assert 2.7 < top < 3.3, top
    north = max(float(r["north"]) for r in rows)
    assert 1.8 < north < 3.5, north
    assert rows[-1]["mode"] == "LAND"
