"""End-to-end: the 8-agent demo-like mission over lossy MAVLink links set in the swarm config
(`vehicles.faults`: 20 % loss each way, 50 ms +- 20 ms latency), default link settings. The
mission completes and every vehicle ends landed and disarmed on truth.csv; no vehicle's own
GCS failsafe fires on the agents' heartbeats (1 Hz, 20 % lost)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

import pytest

from swarmctl.runrecord import RunLayout, final_vehicle_states, read_events, separation_summary
from tests.e2e.test_swarm_flight import MISSION, PAPER8
from tests.helpers import ProcessGroup

pytestmark = pytest.mark.e2e
PY = sys.executable
FAULTS = {"loss_in": 0.2, "loss_out": 0.2, "latency": 0.03, "jitter": 0.04}  # 30..70 ms


def test_the_mission_completes_over_lossy_links_and_every_vehicle_lands(tmp_path):
    (tmp_path / "mission.yaml").write_text(MISSION)
    cfg = tmp_path / "swarm.yaml"
    cfg.write_text(
        f"name: lossy8\nformation: {PAPER8}\nmission: mission.yaml\nscale: 4.0\n"
        "vehicles:\n  altitude: 3.0\n  speed_limit: 3.0\n"
        "  scatter: {radius: 3, min_separation: 3, seed: 8}\n"
        f"  faults: {json.dumps(FAULTS)}\n"
        "control: {h: 1.5, rate_hz: 50, stale_after: 0.5}\n")
    run_dir = tmp_path / "run"
    group = ProcessGroup()
    t0 = time.time()
    try:
        with open(tmp_path / "launcher.log", "w") as log:
            proc = group.start([PY, "-m", "swarmctl", "run", str(cfg), "--run-dir", str(run_dir),
                                "--no-plots"], stdout=log, stderr=subprocess.STDOUT)
            code = proc.wait(timeout=400)
    finally:
        group.stop_all()
    took = time.time() - t0
    text = (tmp_path / "launcher.log").read_text()
    sim = json.loads(RunLayout(run_dir).sim_config.read_text())
    assert {k: sim["faults"][k] for k in FAULTS} == FAULTS  # from the swarm config
    info = json.loads(RunLayout(run_dir).run_json.read_text())
    assert code == 0 and info["outcome"] == "completed", text[-3000:]
    final = final_vehicle_states(run_dir)
    assert sorted(final) == list(range(1, 9))
    assert all(r["armed"] == "0" and r["landed_state"] == "1" for r in final.values()), final
    phases = [(e["phase"], e["t"]) for e in read_events(run_dir, "phase") if e.get("phase")]
    assert [p for p, _ in phases] == ["takeoff", "form", "consensus", "escort", "hold", "land"]
    with open(run_dir / "events.csv", newline="") as f:  # once an agent has landed and left,
        fired = [e for e in csv.DictReader(f) if e["event"] == "failsafe"  # its vehicle's
                 and "FS_GCS_ENABLE" in e["detail"]                         # failsafe finds
                 and not e["detail"].endswith("disarmed, nothing to do")]   # nothing to do
    assert not fired, fired
    summary = separation_summary(run_dir)
    assert summary is not None and summary["collisions"] == 0
    steps = " ".join(f"{p} +{t - phases[0][1]:.1f}s" for p, t in phases)
    print(f"\nlossy run: {took:.0f} s wall; phases {steps}; min separation "
          f"{summary['min_distance']:.2f} m")
