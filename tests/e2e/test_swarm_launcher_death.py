"""End-to-end: the launcher of a flying 8-agent swarm (`swarmctl run`) dies mid-flight.

SIGKILL: the launcher cannot do anything; its children (router, GCS, agents, emulator) get a
SIGHUP from the kernel (PR_SET_PDEATHSIG), land the swarm and exit by themselves. SIGHUP: the
launcher's terminal is closed (a pseudo-terminal whose master side is closed: the kernel hangs
up the launcher, its session leader, and every later write to the terminal fails); it lands the
swarm and stops everything as on Ctrl-C. Either way, within a bounded time every vehicle is on
the ground and disarmed (the emulator's final ground truth), no process of the run is left, and
run.json says how the run ended.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import termios
import time

import psutil
import pytest

from swarmctl.runrecord import RunLayout, read_events, vehicles_left_flying
from tests.e2e.test_swarm_flight import _write_inputs, launch_args, wait_phase

pytestmark = pytest.mark.e2e

# from the launcher's death: the agents land (~3 m at the landing speed, ~6 s on a loaded host)
# and every process exits (the router lingers 3 s after the swarm has left)
BOUND = 60.0


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _controlling_tty() -> None:  # in the child, after setsid: stdin (the pty) becomes its tty
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


def _start_on_terminal(args: list[str], log) -> tuple[subprocess.Popen, int]:
    """The launcher as the session leader of a pseudo-terminal (its stdin/stdout/stderr), as
    in an interactive shell; returns the process and the terminal's master side."""
    master, slave = os.openpty()
    proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave,
                            start_new_session=True, preexec_fn=_controlling_tty)
    os.close(slave)
    os.set_blocking(master, False)
    return proc, master


def _drain(master: int, log) -> None:
    try:
        while chunk := os.read(master, 65536):
            log.write(chunk.decode(errors="replace"))
    except (BlockingIOError, OSError):
        pass


@pytest.fixture(scope="module", params=["SIGKILL", "SIGHUP"])
def death(request, tmp_path_factory):
    how = request.param
    d = tmp_path_factory.mktemp(f"launcher-{how.lower()}")
    cfg = _write_inputs(d)
    run_dir = d / "run"
    log = open(d / "launcher.log", "w")
    proc, master = _start_on_terminal(launch_args(cfg, run_dir), log)
    pids: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:  # flying, and run.json names every process
            _drain(master, log)
            info = json.loads(RunLayout(run_dir).run_json.read_text()) \
                if RunLayout(run_dir).run_json.is_file() else {}
            if info.get("state") == "running" and RunLayout(run_dir).events.is_file() and any(
                    e.get("phase") == "consensus" for e in read_events(run_dir, "phase")):
                break
            time.sleep(0.3)
        wait_phase(run_dir, "consensus", 1)
        pids = dict(json.loads(RunLayout(run_dir).run_json.read_text())["pids"])
        t_death = time.time()
        if how == "SIGKILL":
            proc.kill()
        else:
            _drain(master, log)
            os.close(master)  # the terminal hangs up: SIGHUP to the launcher
            master = -1
        proc.wait(timeout=BOUND)
        deadline = time.monotonic() + BOUND
        while time.monotonic() < deadline and any(_alive(p) for p in pids.values()):
            time.sleep(0.2)
        t_gone = time.time()
        yield {"how": how, "run_dir": run_dir, "pids": pids, "t_death": t_death,
               "t_gone": t_gone, "left": {n: p for n, p in pids.items() if _alive(p)},
               "info": json.loads(RunLayout(run_dir).run_json.read_text()),
               "code": proc.returncode}
    finally:
        if master >= 0:
            _drain(master, log)
            os.close(master)
        log.close()
        for pid in [proc.pid, *pids.values()]:  # whatever the test found left, it stops
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=10)


def test_nothing_of_the_run_left_running(death):
    assert death["left"] == {}, death["left"]
    assert death["t_gone"] - death["t_death"] < BOUND


def test_every_vehicle_landed_and_disarmed(death):
    assert vehicles_left_flying(death["run_dir"]) == {}


def test_run_json_records_the_death(death):
    info = death["info"]
    assert info["state"] == "stopped", info
    want = "launcher-died" if death["how"] == "SIGKILL" else "interrupted"
    assert info["outcome"] == want, info
    if death["how"] == "SIGHUP":
        assert "SIGHUP" in info["reason"], info
        assert death["code"] != 0
