"""End-to-end: the 8-agent test swarm flown in two pods of four agents (`swarmctl run --pod 4`:
two agent processes, each running four agents on one shared control loop). The pods fly the
mission's form and consensus as separate agent processes do; one pod killed with SIGKILL in
flight is restarted by the launcher and its four agents take over their vehicles in flight;
stopped, the run lands every vehicle and leaves nothing running."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time

import numpy as np
import psutil
import pytest

from swarmctl.runrecord import RunLayout, read_csv, read_events
from tests.e2e.test_swarm_flight import (
    _law,
    _phase_times,
    _truth,
    _write_inputs,
    flown_h,
    launch_args,
    wait_phase,
)
from tests.helpers import ProcessGroup

pytestmark = pytest.mark.e2e
VICTIM = "pod-2"  # agents 5-8


def _taken_over(run_dir, ids, after: float, timeout: float) -> bool:
    """Every agent of `ids` flying again after `after`: CSV rows stamped after it."""
    deadline = time.monotonic() + timeout
    lay = RunLayout(run_dir)
    while time.monotonic() < deadline:
        try:
            if all((read_csv(lay.agent_csv(i))["t"] > after + 1.0).any() for i in ids):
                return True
        except Exception:
            pass
        time.sleep(0.5)
    return False


@pytest.fixture(scope="module")
def pods(tmp_path_factory):
    d = tmp_path_factory.mktemp("pods")
    run_dir = d / "run"
    cfg = _write_inputs(d)
    group = ProcessGroup()
    log = open(d / "launcher.log", "w")
    try:
        proc = group.start(launch_args(cfg, run_dir) + ["--pod", "4"], stdout=log,
                           stderr=subprocess.STDOUT)
        consensus = wait_phase(run_dir, "consensus", 150)
        started = json.loads((run_dir / "run.json").read_text())
        time.sleep(max(0.0, consensus["t"] + 6.0 - time.time()))
        t_kill = time.time()
        os.kill(started["pids"][VICTIM], signal.SIGKILL)
        back = _taken_over(run_dir, (5, 6, 7, 8), t_kill, 60.0)
        os.killpg(proc.pid, signal.SIGTERM)  # Ctrl-C: the launcher lands the swarm
        code = proc.wait(timeout=150)
        yield {"run_dir": run_dir, "started": started, "t_kill": t_kill, "back": back,
               "consensus": consensus, "code": code,
               "info": json.loads((run_dir / "run.json").read_text()),
               "log": (d / "launcher.log").read_text()}
    finally:
        group.stop_all()
        log.close()


def test_two_pod_processes_run_the_eight_agents(pods):
    names = set(pods["started"]["pids"])
    assert {"pod-1", "pod-2"} <= names and not any(n.startswith("agent-") for n in names)
    lay = RunLayout(pods["run_dir"])
    for i in range(1, 9):  # each agent keeps its own records, every column
        rows = read_csv(lay.agent_csv(i))
        assert len(rows["t"]) > 100 and "latency" in rows and "near_rx" in rows
    pod_log = (lay.logs / "pod-1.log").read_text()
    assert "4 agents [1, 2, 3, 4], one control loop at 50 Hz" in pod_log


def test_pods_converge_and_fly_the_designed_consensus_field(pods):
    run_dir = pods["run_dir"]
    design = json.loads(RunLayout(run_dir).design.read_text())
    assert "shape converged" in pods["consensus"]["reason"]
    design["h_flown"] = flown_h(run_dir)
    [ev] = [e for e in read_events(run_dir, "mode")
            if e["name"] == "consensus" and e["command"] == "fly"]
    tr = _truth(run_dir)
    sel = np.where((tr.times > ev["activate_at"] + 2.0) & (tr.times < pods["t_kill"] - 0.1))[0]
    assert len(sel) > 20
    errs = []
    for k in sel:
        kl = np.searchsorted(tr.times, tr.times[k] - 0.3)  # the vehicle lags its command
        U = _law(design, ev["field_T"], ev["field_t"], tr.positions[kl, :, :2])
        errs.append(np.linalg.norm(tr.velocities[k, :, :2] - U) / np.linalg.norm(U))
    assert np.median(errs) <= 0.05, np.median(errs)


def test_a_killed_pod_is_restarted_and_its_agents_take_over_in_flight(pods):
    assert pods["back"], pods["log"][-3000:]
    info, lay = pods["info"], RunLayout(pods["run_dir"])
    assert info["restarts"] == {VICTIM: 1}
    assert any(VICTIM in c and "signal 9" in c for c in info["crashes"])
    for i in (5, 6, 7, 8):
        assert "taking over in flight" in (lay.agents / f"agent-{i}.log").read_text(), i
    phases = _phase_times(pods["run_dir"])
    assert phases  # the mission ran under the GCS throughout


def test_stopped_pods_land_every_vehicle_and_leave_nothing_running(pods):
    info = pods["info"]
    tr = _truth(pods["run_dir"])
    assert (tr.positions[-1, :, 2] < 0.3).all(), tr.positions[-1, :, 2]
    assert "NOT LANDED" not in info.get("reason", "")
    for name, pid in info["pids"].items():
        with contextlib.suppress(psutil.NoSuchProcess):
            alive = psutil.pid_exists(pid) and psutil.Process(pid).status() != \
                psutil.STATUS_ZOMBIE
            assert not alive, name
    assert pods["code"] != 0  # a run with a crash does not report success
