"""End-to-end: the swarm across hosts, each host a Linux network namespace the test builds.

    sw0 (the swarm's network, 10.77.0.0/24)      vh0 (the vehicles' links, 10.78.0.0/24)
      ground  10.77.0.1   router + GCS
      comp-a  10.77.0.11  agents 1-4    ------   comp-a 10.78.0.11
      comp-b  10.77.0.12  agents 5-8    ------   comp-b 10.78.0.12
                                                 vehicles 10.78.0.2  the emulator

`swarmctl prepare` writes one bundle per host; each host runs its bundle's start.sh and nothing
else (an agent has only its settings file, its credentials and its vehicle's URL). The paper's
8-agent formation flies a mission end to end; the emulator's truth.csv is the judge. Skipped,
with the system's reason, where unprivileged namespaces are refused.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarmctl.bus.config import small_runtime_env
from swarmctl.formation.shape import shape_error
from swarmctl.runrecord import (
    RunLayout,
    read_csv,
    read_events,
    tracks_from_columns,
    vehicles_left_flying,
)
from tests.e2e.netns import NamespaceRefused, Network

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[2]

HOSTS = """ground: {address: 10.77.0.1}
companions:
  - {name: comp-a, address: 10.77.0.11, agents: [1, 2, 3, 4], vehicle_address: 10.78.0.11,
     autopilot_address: 10.78.0.2}
  - {name: comp-b, address: 10.77.0.12, agents: [5, 6, 7, 8], vehicle_address: 10.78.0.12,
     autopilot_address: 10.78.0.2}
emulator: {address: 10.78.0.2}
"""
MISSION = """name: multihost
on_agent_lost: land
phases:
  - {action: takeoff, timeout: 60}
  - {name: form, mode: form, until: {converged: 0.02}, timeout: 40}
  - {name: consensus, mode: consensus, params: {rate: 0.08}, until: {elapsed: 5}}
  - action: land
"""


def _inputs(d: Path) -> Path:
    (d / "mission.yaml").write_text(MISSION)
    (d / "hosts.yaml").write_text(HOSTS)
    cfg = (ROOT / "configs/demo8.yaml").read_text()
    cfg = cfg.replace("formation: paper8.yaml", f"formation: {ROOT}/configs/paper8.yaml")
    cfg = cfg.replace("mission: missions/demo.yaml", "mission: mission.yaml")
    (d / "swarm.yaml").write_text(cfg)
    return d / "swarm.yaml"


def _network() -> Network:
    try:
        net = Network.create()
    except NamespaceRefused as exc:
        pytest.skip(f"unprivileged user and network namespaces are refused here: {exc}")
    try:
        for b in ("sw0", "vh0"):
            net.bridge(b)
        for h in ("ground", "comp-a", "comp-b", "vehicles"):
            net.host(h)
        net.link("ground", "sw0", "g0", "10.77.0.1/24")
        net.link("comp-a", "sw0", "ca0", "10.77.0.11/24")
        net.link("comp-b", "sw0", "cb0", "10.77.0.12/24")
        net.link("comp-a", "vh0", "ca1", "10.78.0.11/24")
        net.link("comp-b", "vh0", "cb1", "10.78.0.12/24")
        net.link("vehicles", "vh0", "v0", "10.78.0.2/24")
    except NamespaceRefused as exc:
        net.close()
        pytest.skip(f"namespaces are allowed but not veth links or bridges: {exc}")
    return net


def _wait_file(path: Path, timeout: float, procs) -> None:
    deadline = time.monotonic() + timeout
    while not path.is_file():
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited {p.returncode} before {path.name}"
        assert time.monotonic() < deadline, f"{path} not written within {timeout:g} s"
        time.sleep(0.1)


def _phases(ground: Path) -> dict[str, float]:
    try:
        return {e["phase"]: e["t"] for e in read_events(ground, "phase") if e.get("phase")}
    except Exception:  # noqa: BLE001 - the GCS may be writing its first lines
        return {}


def _fly(net: Network, d: Path, during=None) -> dict:
    """Start every host from its bundle; `during(net, ground, procs)` runs while it flies."""
    out = d / "out"
    r = subprocess.run([sys.executable, "-m", "swarmctl", "prepare", str(_inputs(d)),
                        "--hosts", str(d / "hosts.yaml"), "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    env = {**small_runtime_env(), "PYTHONPATH": str(ROOT),
           "SWARMCTL": f"{sys.executable} -m swarmctl"}
    procs: dict[str, subprocess.Popen] = {}

    def start(host: str) -> None:
        log = open(d / f"{host}.log", "w")  # noqa: SIM115 - closed with the process
        procs[host] = net.start(host, ["sh", str(out / host / "start.sh")], env=env,
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        log.close()

    ground = out / "ground"
    start("vehicles")
    _wait_file(out / "vehicles/records/sim-ready.json", 30, procs)
    start("ground")
    _wait_file(RunLayout(ground).gcs_ready, 60, procs)
    t0 = time.time()
    start("comp-a")
    start("comp-b")
    result = {"out": out, "ground": ground, "t0": t0, "marks": {}}
    try:
        if during is not None:
            during(net, ground, procs, result["marks"])
        result["gcs_code"] = procs["ground"].wait(timeout=150)
        for c in ("comp-a", "comp-b"):  # agents exit once landed and disarmed
            result[f"{c}_code"] = procs[c].wait(timeout=60)
    finally:
        for name in ("comp-a", "comp-b", "ground", "vehicles"):
            if name in procs:
                net.stop(procs[name], timeout=45)
    result["logs"] = {h: (d / f"{h}.log").read_text(errors="replace") for h in procs}
    return result


def _truth(out: Path):
    cols = read_csv(out / "vehicles/records/truth.csv")
    return tracks_from_columns(cols, "time_unix", "sysid", ("east", "north", "up"),
                               ("v_east", "v_north", "v_up"))


def _separation(out: Path) -> dict:
    return json.loads((out / "vehicles/records/separation.json").read_text())


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("multihost")
    net = _network()
    try:
        yield _fly(net, d)
    finally:
        net.close()


def test_bundles_fly_the_mission_across_hosts_and_land(flight):
    out, ground = flight["out"], flight["ground"]
    assert flight["gcs_code"] == 0, flight["logs"]["ground"][-3000:]
    assert vehicles_left_flying(out / "vehicles/records") == {}
    phases = _phases(ground)
    assert {"takeoff", "form", "consensus", "land"} <= set(phases), phases
    [form] = [e for e in read_events(ground, "phase") if e.get("phase") == "consensus"]
    assert "shape converged" in form["reason"]
    design = json.loads((ground / "design.json").read_text())
    tr = _truth(out)
    k = np.searchsorted(tr.times, phases["consensus"])
    err = shape_error(np.asarray(design["reference"]), tr.positions[k, :, :2])
    assert err <= 0.03, err  # truth at the switch (the GCS's bus view said <= 0.02)
    assert _separation(out)["collisions"] == 0


def test_each_agent_ran_from_its_own_bundle_over_the_hosts_links(flight):
    out = flight["out"]
    for name, ids, net in (("comp-a", range(1, 5), "10.78.0.11"),
                           ("comp-b", range(5, 9), "10.78.0.12")):
        assert flight[f"{name}_code"] == 0, flight["logs"][name][-2000:]
        for i in ids:
            log = (out / name / "records" / f"agent-{i}.log").read_text()
            assert f"vehicle udpin:{net}:{14540 + i} (ardupilot) up" in log, log[:2000]
            assert f"authenticated as agent-{i}" in log and "all neighbours present" in log
    ready = json.loads((out / "ground/router-ready.json").read_text())
    assert ready["listen"] == ["tcp/10.77.0.1:7447"] and ready["identity"] == "router"
    assert not (out / "ground/agents").exists()
