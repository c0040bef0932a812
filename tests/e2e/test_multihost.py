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
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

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

HOSTS = ROOT / "configs/hosts-netns.yaml"  # the README's recipe uses it too
MISSION = """name: multihost
on_agent_lost: land
phases:
  - {action: takeoff, timeout: 60}
  - {name: form, mode: form, until: {converged: 0.02}, timeout: 40}
  - {name: escort, mode: escort, params: {agent: 2, omega: 0.1}, until: {elapsed: 45}}
  - action: land
"""
# The agents hold after 2 s without the GCS and land after 10 s; the GCS calls an agent lost
# after 12 s without its status (status_hz 0.5: 6 statuses) or once its liveliness token is
# gone (the router's lease, 10 s): a 4 s cut of the ground's link (TCP resends after it within
# ~2 s more) holds the agents and loses nobody.
GROUND_CUT = 4.0
# comp-b's agents run with their wall clocks off (settings.clock_offset, s ahead; the activation
# margin is 0.3 s): agent 8 by more than the margin, the GCS must report it. A neighbour's state
# looks older by the two clocks' difference: every pair stays well under stale_after (0.8 s here)
OFFSETS = {5: 0.05, 6: 0.15, 7: -0.15, 8: 0.4}


def _inputs(d: Path) -> Path:
    (d / "mission.yaml").write_text(MISSION)
    (d / "hosts.yaml").write_text(HOSTS.read_text())
    cfg = (ROOT / "configs/demo8.yaml").read_text()
    cfg = cfg.replace("formation: paper8.yaml", f"formation: {ROOT}/configs/paper8.yaml")
    cfg = cfg.replace("mission: missions/demo.yaml", "mission: mission.yaml")
    assert "  status_hz: 2\n" in cfg
    cfg = cfg.replace("  status_hz: 2\n", "  status_hz: 0.5\n")
    assert "  stale_after: 0.5\n" in cfg
    cfg = cfg.replace("  stale_after: 0.5\n", "  stale_after: 0.8\n")
    cfg += "failsafe: {gcs_lost_after: 2, gcs_land_after: 10}\n"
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
    for i, offset in OFFSETS.items():
        path = out / "comp-b" / f"agent-{i}.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "clock_offset": offset}))
    # what a user's shell gives start.sh: Zenoh's own runtime (the launcher's one-thread runtime
    # is for many agents on one host; with it, an agent's only Zenoh thread closing a link to a
    # cut host stalled its other links for ~8 s)
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    env = {**env, "PYTHONPATH": str(ROOT),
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


def _wait_for(what: str, check, timeout: float, procs) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited {p.returncode} waiting for {what}"
        assert time.monotonic() < deadline, f"no {what} within {timeout:g} s"
        time.sleep(0.1)


def _agent_log(out: Path, i: int) -> str:
    comp = "comp-a" if i <= 4 else "comp-b"
    try:
        return (out / comp / "records" / f"agent-{i}.log").read_text()
    except OSError:
        return ""


def _partitions(net: Network, ground: Path, procs, marks: dict) -> None:
    """In the escort phase: cut the ground's link for GROUND_CUT s, then, once the GCS is
    heard again, cut comp-b's link until the GCS has landed the rest and comp-b's agents
    landed on their own failsafe."""
    out = ground.parent
    _wait_for("escort phase", lambda: "escort" in _phases(ground), 90, procs)
    time.sleep(2.0)
    marks["ground_down"] = time.time()
    net.set_link("ground", "sw0", up=False)
    time.sleep(GROUND_CUT)
    net.set_link("ground", "sw0", up=True)
    marks["ground_up"] = time.time()
    _wait_for("GCS heard again by every agent", lambda: all(
        "ground station heard again" in _agent_log(out, i) for i in range(1, 9)), 20, procs)
    time.sleep(3.0)
    marks["comp_b_down"] = time.time()
    net.set_link("comp-b", "sw0", up=False)
    _wait_for("the GCS's abort", lambda: "abort-land" in _phases(ground), 40, procs)
    _wait_for("comp-b's agents landed", lambda: all(
        "landed" in _agent_log(out, i) for i in range(5, 9)), 40, procs)
    net.set_link("comp-b", "sw0", up=True)
    marks["comp_b_up"] = time.time()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("multihost")
    net = _network()
    try:
        yield _fly(net, d, during=_partitions)
    finally:
        net.close()


def test_bundles_fly_the_mission_across_hosts_and_land(flight):
    out, ground = flight["out"], flight["ground"]
    assert flight["gcs_code"] == 0, flight["logs"]["ground"][-3000:]
    assert vehicles_left_flying(out / "vehicles/records") == {}
    phases = _phases(ground)
    assert {"takeoff", "form", "escort"} <= set(phases), phases
    [form] = [e for e in read_events(ground, "phase") if e.get("phase") == "escort"]
    assert "shape converged" in form["reason"]
    design = json.loads((ground / "design.json").read_text())
    tr = _truth(out)
    k = np.searchsorted(tr.times, phases["escort"])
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


def _log_times(text: str, needle: str) -> list[float]:
    """Wall-clock times of the agent log lines that contain `needle`."""
    from datetime import UTC, datetime

    out = []
    for line in text.splitlines():
        if needle in line:
            stamp = datetime.strptime(line.split(" ", 1)[0], "%Y-%m-%dT%H:%M:%S.%fZ")
            out.append(stamp.replace(tzinfo=UTC).timestamp())
    return out


def _times(out: Path, i: int, needle: str) -> list[float]:
    """True times of agent i's log lines with `needle` (its log reads its own, offset, clock)."""
    return [t - OFFSETS.get(i, 0.0) for t in _log_times(_agent_log(out, i), needle)]


def _first_after(times: list[float], t: float) -> float | None:
    later = [x for x in times if x >= t]
    return min(later) if later else None


def _speeds(out: Path):
    tr = _truth(out)
    return tr.times, np.linalg.norm(tr.velocities[:, :, :2], axis=2)


def _report(flight, name: str, values: dict) -> None:
    """The measured times, printed (pytest -s) and kept beside the bundles."""
    line = f"{name}: " + ", ".join(f"{k} {v}" for k, v in values.items())
    print(line)
    with open(flight["out"].parent / "partition-times.txt", "a") as f:
        f.write(line + "\n")


def test_ground_cut_the_agents_hold_among_themselves_and_resume_under_the_gcs(flight):
    out, m = flight["out"], flight["marks"]
    down, up, cut2 = m["ground_down"], m["ground_up"], m["comp_b_down"]
    holds, resumed = [], []
    for i in range(1, 9):
        # the GCS re-publishes its mode every second: silence > 2 s is 1-2 s after the cut
        hold = _first_after(_times(out, i, "no ground station heard for"), down)
        assert hold is not None and down + 0.5 < hold < up + 0.5, (i, hold, down, up)
        again = _first_after(_times(out, i, "ground station heard again"), hold)
        assert again is not None and again < cut2, (i, again)
        # the neighbour mesh does not need the ground: no neighbour went stale, nobody landed
        stale = [t for t in _times(out, i, "stale neighbours") if down <= t < cut2]
        assert stale == [], (i, stale)
        assert not [t for t in _times(out, i, "landing") if t < cut2], i
        holds.append(hold - down)
        resumed.append(again - up)
    lost = [e for e in read_events(flight["ground"], "lost") if e["t"] < cut2]
    assert lost == [], lost  # the GCS lost nobody: it resumed control of the whole swarm
    t, speed = _speeds(out)
    held = (t > down + max(holds) + 1.0) & (t < up)
    assert held.any() and speed[held].max() < 0.25, speed[held].max()
    flying = (t > up + max(resumed) + 2.0) & (t < cut2)
    assert flying.any() and np.median(speed[flying].max(axis=1)) > 0.2  # escort flown again
    _report(flight, "ground link cut", {
        "cut -> hold (s) min/median/max": "/".join(f"{f(holds):.2f}" for f in (min, np.median,
                                                                                max)),
        "restored -> GCS heard again (s) min/max": f"{min(resumed):.2f}/{max(resumed):.2f}",
        "cut length (s)": f"{up - down:.1f}"})


def test_companion_cut_its_neighbours_go_stale_and_the_gcs_lands_the_rest(flight):
    out, ground, m = flight["out"], flight["ground"], flight["marks"]
    cut = m["comp_b_down"]
    stale, landed_by = [], []
    for i in range(1, 5):  # every agent of comp-a has a neighbour on comp-b
        t = _first_after(_times(out, i, "stale neighbours"), cut)
        assert t is not None and t - cut < 3.0, (i, t)
        stale.append(t - cut)
        # landed: by the GCS's LAND or, when that reached it late, by its own failsafe (while
        # comp-b's links are dead until their 10 s lease ends, messages to comp-a stall too:
        # docs/multihost.md, "Partitions")
        by_gcs = _first_after(_times(out, i, "(LAND) scheduled"), cut)
        by_itself = _first_after(_times(out, i, "(gcs_land_after"), cut)
        assert by_gcs is not None or by_itself is not None, i
        landed_by.append("GCS" if by_itself is None or (by_gcs or 1e30) < by_itself else "own")
    lost = {e["agent"]: e["t"] for e in read_events(ground, "lost") if e["t"] >= cut}
    # the first lost agent aborts the mission; once landing, the GCS counts no more losses
    assert lost and set(lost) <= {5, 6, 7, 8}, lost
    [abort] = [e for e in read_events(ground, "phase") if e.get("phase") == "abort-land"]
    assert "lost" in abort["reason"] and abort["t"] > cut
    own = []
    for i in range(5, 9):  # cut off from the GCS: hold, then land on their own failsafe
        hold = _first_after(_times(out, i, "no ground station heard for"), cut)
        land = _first_after(_times(out, i, "(gcs_land_after 10 s): landing"), cut)
        assert hold is not None and land is not None and hold < land, (i, hold, land)
        own.append(land - cut)
    a_land = [_first_after(_times(out, i, "landing at"), cut) - cut
              for i in range(1, 5)]
    _report(flight, "companion link cut", {
        "cut -> neighbours stale (s) max": f"{max(stale):.2f}",
        "cut -> GCS lost (s) min/max": f"{min(lost.values()) - cut:.2f}/"
                                       f"{max(lost.values()) - cut:.2f}",
        "cut -> GCS abort to land (s)": f"{abort['t'] - cut:.2f}",
        "cut -> comp-a agents landing (s) max": f"{max(a_land):.2f}",
        "comp-a agents landed by": "/".join(landed_by),
        "cut -> comp-b agents landing on their own (s) min/max": f"{min(own):.2f}/{max(own):.2f}"})


def test_truth_shows_no_pair_under_the_separation_limit(flight):
    out = flight["out"]
    sep = _separation(out)
    assert sep["collisions"] == 0 and sep["near_misses"] == 0, sep
    tr = _truth(out)
    p = tr.positions
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=3)
    d[:, np.arange(8), np.arange(8)] = np.inf
    assert np.nanmin(d) > sep["warn_distance"], np.nanmin(d)


def _switch_times(out: Path, since: float, until: float) -> dict[int, float]:
    """Per vehicle, when its setpoints (the emulator's clock) first change by > 0.12 m/s from
    their median over the 0.8 s before `since`: the mode switch as the vehicle saw it."""
    cols = read_csv(out / "vehicles/records/setpoints.csv")
    t, ids = cols["time_unix"], cols["sysid"].astype(int)
    v = np.stack([cols["vx"], cols["vy"]], axis=1)
    out_t = {}
    for i in range(1, 9):
        mine = ids == i
        base = mine & (t > since - 0.8) & (t < since)
        if not base.any():
            continue
        ref = np.median(v[base], axis=0)
        later = np.flatnonzero(mine & (t >= since) & (t < until)
                               & (np.linalg.norm(v - ref, axis=1) > 0.12))
        if later.size:
            out_t[i] = float(t[later[0]])
    return out_t


def test_clock_offsets_shift_the_mode_switch_and_the_gcs_reports_the_one_over_margin(flight):
    import re

    out, ground = flight["out"], flight["ground"]
    margin = 0.3
    line = next(x for x in _agent_log(out, 1).splitlines() if "switched to mode 'escort'" in x)
    t_act = float(re.search(r"activate_at=([0-9.]+)", line).group(1))
    sw = _switch_times(out, t_act - 0.6, t_act + 1.0)
    # agent 2 is the escort's centre (it does not move); the others' commands change at once
    base = float(np.median([sw[i] - t_act for i in (1, 3, 4)]))
    shift = {i: sw[i] - t_act - base for i in OFFSETS}
    for i, offset in OFFSETS.items():
        if abs(offset) < margin:  # early by what its clock is ahead, late by what it is behind
            assert abs(shift[i] + offset) < 0.08, (i, offset, shift[i])
        else:  # it hears the mode after its activation time: it switches on receipt
            assert -margin - 0.03 < shift[i] < -0.15, (i, offset, shift[i])
    # before the partitions (after them, delayed statuses are reported too: rightly, a link
    # that delays by more than the margin also brings modes late)
    clock = [e for e in read_events(ground, "clock") if e["t"] < flight["marks"]["ground_down"]]
    reported = {e["agent"]: e["offset"] for e in clock if e["off"]}
    assert set(reported) == {8}, clock
    # the estimate is the least-delayed status's: under the offset, never above it
    assert margin < reported[8] <= OFFSETS[8] + 0.005, reported
    assert "agent 8's clock is" in flight["logs"]["ground"]
    _report(flight, "clock offsets", {
        "escort switch vs comp-a's (s), injected -> measured": ", ".join(
            f"agent {i}: {OFFSETS[i]:+.2f} -> {shift[i]:+.3f}" for i in OFFSETS),
        "GCS estimate of agent 8 (s)": f"{reported[8]:+.3f}"})
