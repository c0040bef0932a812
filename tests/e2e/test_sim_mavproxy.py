"""Unmodified MAVProxy flies the emulator: GUIDED take-off and velocity, parameters at connect,
waypoint upload/download and an AUTO mission."""

from __future__ import annotations

import csv
import math
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim.testing import control, emulator_command, read_ready, read_truth, write_config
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
                            stdin=subprocess.PIPE, cwd=tmp_path, stop_grace=5.0)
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


class Proxy:
    """MAVProxy on stdin/stdout with bounded waits on what it prints."""

    def __init__(self, processes, url: str, cwd: Path) -> None:
        self.proc = processes.start([sys.executable, MAVPROXY, f"--master={url}"],
                                    stdin=subprocess.PIPE, cwd=cwd, stop_grace=5.0)
        self.output: list[str] = []
        self.times: list[float] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            self.output.append(line)
            self.times.append(time.monotonic())

    def wait_for(self, text: str, timeout: float, after: int = 0) -> int:
        """Index of the first line from `after` on that contains text."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for k in range(after, len(self.output)):
                if text in self.output[k]:
                    return k
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {text!r}:\n{''.join(self.output)}")

    def send(self, line: str) -> int:
        """Send a command; returns the output index from which its answer comes."""
        mark = len(self.output)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return mark

    def exit(self) -> None:
        self.send("exit")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def waypoint_file(path: Path, origin: dict, legs) -> Path:
    """A QGC WPL 110 file: home, then (command, east, north, alt) items, relative altitude."""
    from sim.geo import Origin

    o = Origin(origin["lat"], origin["lon"], origin["alt"])
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{o.lat:.8f}\t{o.lon:.8f}\t{o.alt:.2f}\t1"]
    for seq, (command, east, north, alt) in enumerate(legs, start=1):
        lat, lon, _ = o.to_global(east, north, 0.0)
        if command == 22:
            lat = lon = 0.0
        lines.append(f"{seq}\t0\t3\t{command}\t0\t0\t0\t0\t{float(lat):.8f}\t{float(lon):.8f}"
                     f"\t{alt:.2f}\t1")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_mavproxy_params_at_once_wp_load_list_and_auto(processes, tmp_path):
    if not Path(MAVPROXY).exists():
        pytest.skip("mavproxy.py not installed")
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    run = tmp_path / "run"
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir", str(run)),
                          stderr=None)
    info = read_ready(sim)
    proxy = Proxy(processes, info["vehicles"][0]["url"], tmp_path)
    online = proxy.wait_for("online system 1", 60)
    received = proxy.wait_for("Received", 30)            # MAVFTP NAKed: PARAM protocol at once
    took = proxy.times[received] - proxy.times[online]
    print(f"MAVProxy: parameters {took:.2f} s after 'online system 1'")
    assert took < 6.0, "parameter download was slow"
    mark = proxy.send("param set WPNAV_SPEED 600")
    time.sleep(1.0)
    mark = proxy.send("param fetch WPNAV_SPEED")
    proxy.wait_for("WPNAV_SPEED = 600", 10, mark)
    legs = [(22, 0, 0, 5.0), (16, 0, 12, 5.0), (16, 8, 12, 7.0), (21, 8, 12, 0.0)]
    mission = waypoint_file(tmp_path / "square.txt", info["origin"], legs)
    mark = proxy.send(f"wp load {mission}")
    proxy.wait_for("Sent all 5 waypoints", 20, mark)
    mark = proxy.send("wp list")
    proxy.wait_for("Requesting 5 waypoints", 10, mark)
    proxy.wait_for("Saved 5 waypoints", 10, mark)
    listed = [line for line in proxy.output[mark:] if line.startswith(("16 3", "22 3", "21 3"))]
    assert [int(line.split()[0]) for line in listed] == [22, 16, 16, 21], listed
    proxy.send("mode guided")
    proxy.wait_for("GUIDED", 10)
    proxy.send("arm throttle")
    proxy.wait_for("ARMED", 10)
    t_auto = time.time()
    proxy.send("mode auto")
    row = wait_truth(run, lambda r: float(r["time_unix"]) > t_auto + 1 and r["armed"] == "0"
                     and r["mode"] == "AUTO", 90)
    assert abs(float(row["east"]) - 8) < 0.6 and abs(float(row["north"]) - 12) < 0.6
    rx = control(info["control"], "status")["vehicles"][0]["rx"]
    print("rx", rx)
    assert rx["over_budget"] == 0 and rx["malformed"] == 0, rx    # MAVProxy is never throttled
    proxy.exit()
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    assert not any("fence present" in line or "fence enabled" in line
                   for line in proxy.output), "MAVProxy saw a geofence that does not exist"
    rows = [r for r in read_truth(run) if float(r["time_unix"]) > t_auto]
    path = [(float(r["east"]), float(r["north"]), float(r["up"])) for r in rows]
    for waypoint in ((0.0, 12.0, 5.0), (8.0, 12.0, 7.0)):
        assert min(math.dist(p, waypoint) for p in path) < 2.0, waypoint
    assert max(p[2] for p in path) < 7.5                  # WPNAV_SPEED 600: no overshoot


def test_mavproxy_takeoff_on_px4_climbs_to_the_minimum(processes, tmp_path):
    if not Path(MAVPROXY).exists():
        pytest.skip("mavproxy.py not installed")
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0,
                                               "flavour": "px4"})
    run = tmp_path / "run"
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir", str(run)),
                          stderr=None)
    info = read_ready(sim)
    proxy = Proxy(processes, info["vehicles"][0]["url"], tmp_path)
    proxy.wait_for("online system 1", 60)
    proxy.wait_for("Received", 30)
    proxy.send("arm throttle")
    proxy.wait_for("ARMED", 10)
    mark = proxy.send("takeoff 5")       # p7 = 5: below home AMSL, so PX4's minimum applies
    proxy.wait_for("Using minimum takeoff altitude: 2.50 m", 10, mark)
    row = wait_truth(run, lambda r: float(r["up"]) > 2.4, 30)
    assert row["mode"] in ("AUTO.TAKEOFF", "AUTO.LOITER")
    time.sleep(2.0)
    proxy.exit()
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    assert max(float(r["up"]) for r in read_truth(run)) < 2.7
