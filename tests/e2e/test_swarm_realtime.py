"""End-to-end: `--realtime on` (what big swarms get by default): the emulator runs under
SCHED_RR two levels above the agents, the launcher puts every agent's threads under SCHED_RR
once the whole swarm is airborne, each agent notices, says so and takes up its publish-first
levels (agent.PublishFirst), the run completes and the run directory says which scheduling
was used."""

from __future__ import annotations

import json
import subprocess

import pytest

from swarmctl.runrecord import RunLayout
from swarmctl.threads import realtime_refusal
from tests.e2e.test_swarm_flight import _write_inputs, launch_args

pytestmark = pytest.mark.e2e


def test_realtime_on_flies_under_round_robin_and_records_it(tmp_path):
    refusal = realtime_refusal()
    if refusal is not None:
        pytest.skip(f"this host refuses real-time scheduling ({refusal})")
    cfg = _write_inputs(tmp_path)
    cfg.write_text(cfg.read_text().replace("mission: mission.yaml\n", ""))
    run_dir = tmp_path / "run"
    args = launch_args(cfg, run_dir) + ["--mode", "form", "--duration", "4", "--realtime", "on"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    lay = RunLayout(run_dir)
    info = json.loads(lay.run_json.read_text())
    assert info["outcome"] == "completed"
    assert info["scheduling"]["emulator"].startswith("SCHED_RR priority 3 (")
    assert info["scheduling"]["agents"] == "SCHED_RR priority 1 once all airborne (8 of 8 agents)"
    for i in range(1, 9):
        # the launcher does it, not the agent at its own take-off (that starved agents starting)
        assert json.loads(lay.agent_settings(i).read_text())["realtime"] == 0
        log = (lay.agents / f"agent-{i}.log").read_text()
        assert "scheduling: SCHED_RR priority 1 (set from outside" in log, log[-800:]
        assert "publish-first: state out at priority 2, command at 1" in log, log[-800:]
        assert "leaving real-time" not in log, log[-800:]
