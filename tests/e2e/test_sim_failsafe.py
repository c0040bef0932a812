"""No single fault leaves an emulated vehicle flying uncontrolled, read off truth.csv with real
processes: a companion SIGKILLed (and not restarted) -> its vehicle's own GCS failsafe lands and
disarms it; the launcher SIGKILLed -> the emulator keeps simulating until the vehicle is down,
then exits by itself; a plain SIGTERM from a live launcher still stops it at once."""

from __future__ import annotations

import csv
import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from sim.testing import emulator_command, read_ready, write_config
from tests.helpers import free_udp_port

pytestmark = pytest.mark.e2e
PY = sys.executable


def rows(run_dir: Path, sysid: int = 1) -> list[dict]:
    with open(run_dir / "truth.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r["sysid"] == str(sysid)]


def events(run_dir: Path) -> list[dict]:
    with open(run_dir / "events.csv", newline="") as f:
        return list(csv.DictReader(f))


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def companion(processes, url: str, altitude: float = 4.0):
    proc = processes.start([PY, "-m", "tests.e2e.sim_client", url, str(altitude)])
    line = proc.stdout.readline()
    assert line.strip() == "flying", line + proc.stdout.read()
    return proc


def landed_and_disarmed(run_dir: Path):
    r = rows(run_dir)
    return r and r[-1]["landed_state"] == "1" and r[-1]["armed"] == "0" and r[-1]


def test_a_killed_companions_vehicle_lands_and_disarms_on_its_own(processes, tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {
        "vehicles": [{"ports": {"client": port}}], "local_base": 0, "gcs_port": 0,
        "params": {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 3.0, "FS_OPTIONS": 0}})
    run = tmp_path / "run"
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir", str(run)),
                          stderr=None)
    info = read_ready(sim)
    client = companion(processes, info["vehicles"][0]["url"])
    time.sleep(2.0)  # hovering under its companion's control
    assert rows(run)[-1]["mode"] == "GUIDED" and rows(run)[-1]["armed"] == "1"
    os.killpg(client.pid, signal.SIGKILL)  # the companion dies and nobody restarts it
    t_kill = time.time()
    # GUID_TIMEOUT (3 s) stops it; FS_GCS_TIMEOUT 3 s, a 4 s pause, 4 m at 0.5-1.5 m/s, 1 s
    last = wait_for(lambda: landed_and_disarmed(run), 40, "the vehicle down and disarmed")
    assert float(last["up"]) < 0.05
    fs = [e for e in events(run) if e["event"] == "failsafe" and "FS_GCS_ENABLE" in e["detail"]]
    # the last heartbeat came up to 1 s before the kill
    assert fs and fs[0]["detail"] == ("no heartbeat from the ground station for 3 s "
                                      "(FS_GCS_ENABLE 5): LAND (after a 4 s pause)")
    assert float(fs[0]["time_unix"]) - t_kill >= 1.5
    modes = [r["mode"] for r in rows(run) if float(r["time_unix"]) > t_kill]
    assert "LAND" in modes


LAUNCHER = """
import os, subprocess, sys, time
env = {**os.environ, "SWARMCTL_PARENT_PID": str(os.getpid())}
sim = subprocess.Popen(sys.argv[1:], env=env, stdout=subprocess.DEVNULL, start_new_session=True)
print(sim.pid, flush=True)
time.sleep(600)
"""


def launched(processes, tmp_path):
    """The emulator started the way swarmctl's launcher starts it (its own session, the
    launcher's pid in SWARMCTL_PARENT_PID), by a stand-in launcher process."""
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    run = tmp_path / "run"
    launcher = processes.start([PY, "-c", LAUNCHER, *emulator_command(
        "--config", str(cfg), "--run-dir", str(run))])
    pid = int(launcher.stdout.readline())
    processes.procs.append(_Pid(pid))  # stopped at teardown like the others
    ready = wait_for(lambda: (run / "sim-ready.json").is_file() and json.loads(
        (run / "sim-ready.json").read_text()), 30, "the emulator's ready file")
    return launcher, pid, ready, run


class _Pid:
    """A process the test did not start itself (the emulator under the stand-in launcher)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def poll(self):
        return None if _alive(self.pid) else 0

    def wait(self, timeout=None):
        wait_for(lambda: not _alive(self.pid), timeout or 60, f"pid {self.pid} to exit")
        return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not reaped by its dead parent yet) is gone for us
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_without_its_launcher_it_simulates_until_the_vehicle_is_down(processes, tmp_path):
    launcher, sim_pid, ready, run = launched(processes, tmp_path)
    client = companion(processes, ready["vehicles"][0]["url"])
    os.killpg(launcher.pid, signal.SIGKILL)  # the launcher dies: the kernel SIGHUPs the emulator
    launcher.wait(10)
    time.sleep(3.0)
    assert _alive(sim_pid), "the emulator stopped with its vehicle in the air"
    assert rows(run)[-1]["armed"] == "1" and float(rows(run)[-1]["up"]) > 3
    [first] = [e for e in events(run) if e["event"] == "orphaned"]
    assert first["detail"].startswith("SIGHUP: the launcher died or hung up: simulating until "
                                      "every vehicle is disarmed on the ground")
    os.killpg(client.pid, signal.SIGKILL)
    from pymavlink import mavutil  # the agent's landing, as its own SIGHUP would make it

    m = mavutil.mavlink_connection(ready["vehicles"][0]["url"], source_system=255)
    assert m.wait_heartbeat(timeout=10) is not None
    m.mav.command_long_send(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
    wait_for(lambda: not _alive(sim_pid), 60, "the emulator to stop by itself once down")
    assert landed_and_disarmed(run)  # the final truth row, written at exit
    last = [e for e in events(run) if e["event"] == "orphaned"][-1]
    assert last["detail"].startswith("every vehicle disarmed on the ground after")


def test_a_sigterm_from_a_live_launcher_stops_it_at_once(processes, tmp_path):
    launcher, sim_pid, ready, run = launched(processes, tmp_path)
    companion(processes, ready["vehicles"][0]["url"])
    t0 = time.monotonic()
    os.kill(sim_pid, signal.SIGTERM)
    wait_for(lambda: not _alive(sim_pid), 10, "the emulator to stop")
    assert time.monotonic() - t0 < 10
    assert not [e for e in events(run) if e["event"] == "orphaned"]
    assert rows(run)[-1]["armed"] == "1"  # as before: the launcher lands the agents first
