"""End-to-end: the router topology (`bus.mode: client`): the run's own router process
(`swarmctl router`) listens on the launcher's port and every agent and the GCS are clients of it,
as in a multi-host deployment. A short
`--mode form` run must take off, converge, land by itself and leave nothing running."""

from __future__ import annotations

import json
import subprocess

import psutil
import pytest

from swarmctl.runrecord import RunLayout, read_events
from tests.e2e.test_swarm_flight import _write_inputs, launch_args

pytestmark = pytest.mark.e2e


def test_router_topology_flies_and_lands(tmp_path):
    cfg = _write_inputs(tmp_path)
    cfg.write_text(cfg.read_text().replace("mission: mission.yaml\n", "")
                   + "bus: {mode: client}\n")
    run_dir = tmp_path / "run"
    args = launch_args(cfg, run_dir) + ["--mode", "form", "--duration", "6"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    info = json.loads(RunLayout(run_dir).run_json.read_text())
    assert info["outcome"] == "completed"
    settings = json.loads(RunLayout(run_dir).agent_settings(1).read_text())
    assert settings["bus"]["mode"] == "client"
    assert settings["bus"]["connect"] == [info["hub"]]
    [ready] = read_events(run_dir, "gcs-ready")
    assert ready["bus_mode"] == "client" and ready["connect"] == [info["hub"]]
    router = json.loads(RunLayout(run_dir).router_ready.read_text())
    assert router["listen"] == [info["hub"]] and info["pids"]["router"] == router["pid"]
    phases = [e["phase"] for e in read_events(run_dir, "phase")]
    assert phases[:2] == ["takeoff", "form"] and "land" in phases
    for pid in info["pids"].values():
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
