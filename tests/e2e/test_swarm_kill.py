"""End-to-end test 5: kill one agent process of a flying 8-agent swarm. Its neighbours detect it
within stale_after (plus one tick), the swarm holds (zero velocity), the GCS reports the loss, and
after the run nothing is left running."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import psutil
import pytest

from swarmctl.runrecord import RunLayout, read_csv, read_events
from tests.e2e.test_swarm_flight import _truth, launched_swarm

pytestmark = pytest.mark.e2e
VICTIM = 3


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    d = tmp_path_factory.mktemp("kill")
    with launched_swarm(d) as (proc, run_dir):
        time.sleep(1.0)
        info = json.loads((run_dir / "run.json").read_text())
        pid = info["pids"][f"agent-{VICTIM}"]
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        time.sleep(6.0)  # the swarm holds; then stop the run as Ctrl-C would
        os.killpg(proc.pid, signal.SIGTERM)
        code = proc.wait(timeout=120)
        info = json.loads((run_dir / "run.json").read_text())
        yield {"run_dir": run_dir, "t_kill": t_kill, "code": code, "info": info,
               "design": json.loads(RunLayout(run_dir).design.read_text())}


def test_5_neighbours_detect_within_stale_after(killed):
    lay = RunLayout(killed["run_dir"])
    stale_after = killed["info"]["stale_after"]
    period = killed["info"]["control_period"]
    neighbours = [j for row in killed["design"]["agents"] if row["id"] == VICTIM
                  for j in row["neighbours"]]
    for j in neighbours:
        c = read_csv(lay.agent_csv(j))
        held = (c["t"] > killed["t_kill"]) & (c["hold"] > 0)
        assert held.any(), f"agent {j} never held"
        t_hold = c["t"][held][0]
        assert t_hold - killed["t_kill"] <= stale_after + 3 * period, (j, t_hold)


def test_5_swarm_holds_and_gcs_reports(killed):
    run_dir = killed["run_dir"]
    lost = read_events(run_dir, "lost")
    assert [e["agent"] for e in lost] == [VICTIM]
    # Whoever notices first puts the swarm on hold: the GCS (liveliness lost -> abort-hold) or
    # the launcher (process crashed -> HOLD request -> manual-hold).
    stops = [e for e in read_events(run_dir, "phase")
             if e.get("phase") in ("abort-hold", "manual-hold")]
    assert stops and stops[0]["t"] >= killed["t_kill"]
    holds = [e for e in read_events(run_dir, "mode")
             if e["command"] == "hold" and e["t"] >= killed["t_kill"]]
    assert holds
    tr = _truth(run_dir)
    t0 = killed["t_kill"] + 2.0
    sel = (tr.times > t0) & (tr.times < t0 + 3.0)
    others = [k for k, i in enumerate(tr.ids) if i != VICTIM]  # the victim's vehicle is on its
    speeds = np.linalg.norm(tr.velocities[sel][:, others, :2], axis=2)  # own (GUID_TIMEOUT)
    assert speeds.max() < 0.15, speeds.max()


def test_5_crash_reported_and_nothing_left_running(killed):
    info = killed["info"]
    assert any(f"agent-{VICTIM}" in c and "signal 9" in c for c in info["crashes"])
    assert killed["code"] != 0  # a run with a crash does not report success
    for name, pid in info["pids"].items():
        alive = psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        assert not alive, name
