"""End-to-end flight safety (issue 13), real processes through `swarmctl run`, judged on the
emulator's ground truth (truth.csv: every vehicle at the truth rate; pair distances computed here
and by swarmctl/runplots.py) and on the emulator's own separation monitor (every physics tick:
near_miss rows in events.csv, the counts in separation.json and the run summary; the launcher sets
its warning distance to d_safe).

Three runs, shared by the tests:

* `crossing` (2D, the paper's 8 agents, collision avoidance on): take-off from a scatter chosen
  so that the acquisition paths cross (seed 148: offline, without the filter, two vehicles pass
  0.05 m apart), form, then `mode: pose` to a commanded centre, heading and scale, then
  consensus until the formation would be smaller than the vehicles, land.
* `unfiltered` (2D, `safety: {avoid: false}`): form, the same consensus, land.
* `cage3d` (3D, configs/cage3d.yaml at scale 3, altitude 8, 50 Hz, as the issue flew it): form
  until converged with the smallest principal scale >= 1.5, pitch for 20 s, land.

Tolerances: separation >= d_safe - 1.5 cm on truth: the agents know their positions from
GLOBAL_POSITION_INT, whose 1e-7 degree resolution is 1.1 cm (the filter keeps d_safe between the
positions it knows; it keeps the smaller of the lead-point and current separations,
tests/unit/agent/test_avoid_tick.py), and truth.csv rounds to the millimetre; the pose on truth at
the end of its phase within twice the mission's tolerance (0.5 m, 6 deg, 6 % in stretch: the
GCS decides on states a pose period old of lagging vehicles).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarmctl.runrecord import RunLayout, read_csv, read_events, separation_summary
from tests.e2e.test_swarm_flight import PAPER8, _phase_times, _truth, launch_args
from tests.helpers import ProcessGroup

pytestmark = pytest.mark.e2e
CONFIGS = Path(__file__).resolve().parents[2] / "configs"
D_SAFE = 1.0  # the default: 2 x vehicle radius 0.3 m + 0.4 m
KEPT = D_SAFE - 0.015  # d_safe within the vehicles' position resolution (module docstring)
AIRBORNE_UP = 0.3  # m above home
RATE = 0.2  # consensus: the formation shrinks as exp(-RATE t)
CONSENSUS_S = 12.0
POSE = {"x": 5.0, "y": -3.0, "heading": 30.0, "scale": 4.0}

PAPER8_SWARM = (
    f"formation: {PAPER8}\nmission: mission.yaml\nscale: 4.0\n"
    "control: {h: 1.5, rate_hz: 50, stale_after: 0.5}\n")
CROSSING = """
on_agent_lost: hold
phases:
  - action: takeoff
  - {name: form, mode: form, until: {converged: 0.02}, timeout: 40}
  - {name: pose, mode: pose, timeout: 40,
     params: {x: 5, y: -3, heading: 30, scale: 4, tol_centre: 0.25, tol_angle: 3,
              tol_shape: 0.03}}
  - {name: consensus, mode: consensus, params: {rate: 0.2}, until: {elapsed: 12}}
  - action: land
"""
UNFILTERED = """
on_agent_lost: hold
phases:
  - action: takeoff
  - {name: form, mode: form, until: {converged: 0.02}, timeout: 40}
  - {name: consensus, mode: consensus, params: {rate: 0.2}, until: {elapsed: 12}}
  - action: land
"""
PITCH = """
on_agent_lost: hold
phases:
  - action: takeoff
  - {name: form, mode: form, until: {converged: 0.02, min_scale: 1.5}, timeout: 40}
  - {name: pitch, mode: pitch, until: {elapsed: 20}}
  - action: land
"""


def fly(d: Path, config: str, mission: str) -> dict:
    """`swarmctl run` of `config` with `mission` in d, to the end (plots included)."""
    (d / "mission.yaml").write_text(mission)
    cfg = d / "swarm.yaml"
    cfg.write_text(config)
    run_dir = d / "run"
    group = ProcessGroup()
    try:
        with open(d / "launcher.log", "w") as log:
            args = [a for a in launch_args(cfg, run_dir) if a != "--no-plots"]
            proc = group.start(args, stdout=log, stderr=subprocess.STDOUT)
            code = proc.wait(timeout=300)
    finally:
        group.stop_all()
    log = (d / "launcher.log").read_text()
    assert code == 0, log[-3000:]
    return {"run_dir": run_dir, "log": log, "info": json.loads((run_dir / "run.json").read_text())}


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("crossing"),
               "name: cross8\n" + PAPER8_SWARM + "vehicles: {altitude: 3.0, speed_limit: 3.0, "
               "scatter: {radius: 5, min_separation: 3, seed: 148}}\n", CROSSING)


@pytest.fixture(scope="module")
def unfiltered(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("unfiltered"),
               "name: plain8\n" + PAPER8_SWARM + "vehicles: {altitude: 3.0, speed_limit: 3.0, "
               "scatter: {radius: 3, min_separation: 3, seed: 8}}\nsafety: {avoid: false}\n",
               UNFILTERED)


@pytest.fixture(scope="module")
def cage3d(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("cage3d"),
               f"name: s3d\nformation: {CONFIGS / 'cage3d.yaml'}\nmission: mission.yaml\n"
               "scale: 3\nvehicles: {altitude: 8, speed_limit: 3.0, scatter: {radius: 3}}\n"
               "control: {rate_hz: 50}\n", PITCH)


def separation(run_dir: Path, t0: float = -math.inf, t1: float = math.inf):
    """(min distance, pair, time) over truth samples in [t0, t1] with both vehicles airborne."""
    tr = _truth(run_dir)
    sel = np.flatnonzero((tr.times >= t0) & (tr.times <= t1))
    P = tr.positions[sel]
    n = P.shape[1]
    iu, ju = np.triu_indices(n, 1)
    d = np.linalg.norm(P[:, iu] - P[:, ju], axis=2)
    up = P[:, :, 2] > AIRBORNE_UP
    d[~(up[:, iu] & up[:, ju])] = np.inf
    k, p = np.unravel_index(np.argmin(d), d.shape)
    return float(d[k, p]), (tr.ids[iu[p]], tr.ids[ju[p]]), float(tr.times[sel[k]])


def phase_window(run_dir: Path, phase: str) -> tuple[float, float]:
    times = sorted(_phase_times(run_dir).items(), key=lambda kv: kv[1])
    names = [n for n, _ in times]
    k = names.index(phase)
    return times[k][1], times[k + 1][1] if k + 1 < len(times) else math.inf


# ------------------------------------------------------------------------ crossing paths
def test_crossing_paths_during_acquisition_keep_d_safe(crossing):
    from swarmctl.formation.document import Design
    from swarmctl.formation.simulate import Variant, simulate

    run_dir = crossing["run_dir"]
    lay = RunLayout(run_dir)
    design = Design.from_json(json.loads(lay.design.read_text()))
    h = float(json.loads(lay.agent_settings(1).read_text())["h"])
    homes = np.asarray(crossing["info"]["homes"], dtype=float)
    # the scatter does make the paths cross: the same acquisition offline, unfiltered
    times = np.arange(0.0, 20.0, 0.1)
    plain = simulate(-h * design.KL, homes, times, Variant(period=0.02, lag=0.3, saturate=3.0))
    gaps = np.linalg.norm(plain.positions[:, :, None] - plain.positions[:, None], axis=3)
    gaps[:, np.arange(8), np.arange(8)] = np.inf
    assert gaps.min() < 0.5 * D_SAFE
    # flown with the filter: no pair under d_safe, from take-off to touch-down
    assert crossing["info"]["safety"] == {"avoid": True, "d_safe": D_SAFE,
                                          "vehicle_radius": 0.3, "min_scale": 1.0}
    t0, t1 = phase_window(run_dir, "form")
    dist, pair, t = separation(run_dir)
    assert dist >= KEPT, (dist, pair, t)
    # ... because the filter acted (counted like clips, in the agents' records and statuses)
    filtered = sum(read_csv(lay.agent_csv(i))["avoid"][
        (read_csv(lay.agent_csv(i))["t"] >= t0) & (read_csv(lay.agent_csv(i))["t"] < t1)].sum()
        for i in range(1, 9))
    assert filtered > 0
    st = read_csv(lay.status)
    assert st["avoid_ticks"].max() > 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["separation"]["min_m"] >= KEPT and summary["separation"]["avoid"]
    monitor = separation_summary(run_dir)  # the emulator's, every physics tick
    assert monitor["collisions"] == 0 and monitor["min_distance"] >= KEPT, monitor
    assert (lay.plots / "separation.png").is_file() and (lay.plots / "scales.png").is_file()


def test_consensus_below_the_vehicles_size_keeps_d_safe_with_the_filter(crossing):
    run_dir = crossing["run_dir"]
    t0, t1 = phase_window(run_dir, "consensus")
    start, _, _ = separation(run_dir, t0, t0 + 0.2)
    # unfiltered, the field shrinks every distance by exp(-rate t): by the end of this phase
    # the formation would be smaller than the vehicles (2 x their radius, 0.3 m)
    assert start * math.exp(-RATE * CONSENSUS_S) < 2 * 0.3
    dist, pair, t = separation(run_dir, t0, t1)
    assert dist >= KEPT, (dist, pair, t - t0)
    assert dist < 1.2 * D_SAFE  # the formation did shrink to the vehicles' limit


def test_pose_moves_the_formation_to_the_commanded_centre_heading_and_scale(crossing):
    from swarmctl.formation.pose import PoseTarget, deviation
    from swarmctl.formation.shape import affine_image

    run_dir = crossing["run_dir"]
    t0, t1 = phase_window(run_dir, "pose")
    [reached] = [e for e in read_events(run_dir, "phase") if e["phase"] == "consensus"]
    assert "pose reached within tolerance" in reached["reason"]
    modes = [e for e in read_events(run_dir, "mode") if e["name"] == "pose"]
    assert len(modes) >= 2 * (t1 - t0) * 0.8  # a new field at 2 Hz ...
    assert all(e["activate_at"] > e["issued"] for e in modes)  # ... each with its activation
    ref = np.asarray(json.loads(RunLayout(run_dir).design.read_text())["reference"])
    tr = _truth(run_dir)
    img = affine_image(ref, tr.positions[np.searchsorted(tr.times, t1), :, :2])
    target = PoseTarget.build((POSE["x"], POSE["y"]), POSE["scale"],
                              math.radians(POSE["heading"]))
    dev = deviation(img.A, img.b, target)
    assert dev.centre <= 0.5 and dev.angle <= math.radians(6.0) and dev.shape <= 0.06, dev


# ------------------------------------------------------------------------ without the filter
def test_without_the_filter_the_same_consensus_brings_vehicles_closer_than_d_safe(unfiltered):
    run_dir = unfiltered["run_dir"]
    assert unfiltered["info"]["safety"]["avoid"] is False
    t0, t1 = phase_window(run_dir, "consensus")
    dist, pair, t = separation(run_dir, t0, t1)
    assert dist < 0.7 * D_SAFE, (dist, pair)
    st = read_csv(RunLayout(run_dir).status)
    assert st["avoid_ticks"].max() == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["separation"]["min_m"] < D_SAFE
    assert summary["separation"]["below_d_safe_s"] > 1.0 and not summary["separation"]["avoid"]
    assert "collision avoidance off" in (run_dir / "summary.txt").read_text()
    # ... and the emulator's monitor reported them: near misses in events.csv (pair, time,
    # distance), counted in separation.json and in the run summary
    with open(run_dir / "events.csv", newline="") as f:
        near = [r for r in csv.DictReader(f) if r["event"] == "near_miss"]
    assert near and all("with vehicle" in r["detail"] and "closest" in r["detail"]
                        for r in near), near
    monitor = separation_summary(run_dir)
    assert monitor["warn_distance"] == D_SAFE and monitor["near_misses"] >= 1, monitor
    assert monitor["min_distance"] < D_SAFE
    assert summary["monitor"]["near_misses"] == monitor["near_misses"]
    assert "near misses (< 1 m)" in (run_dir / "summary.txt").read_text()


# ------------------------------------------------------------------------ 3D
def test_cage3d_pitch_keeps_d_safe_and_a_full_dimensional_image(cage3d):
    from swarmctl.formation.shape import affine_image

    run_dir = cage3d["run_dir"]
    [pitch] = [e for e in read_events(run_dir, "phase") if e["phase"] == "pitch"]
    assert "smallest scale" in pitch["reason"]  # form ended converged and not flat
    t0, t1 = phase_window(run_dir, "pitch")
    dist, pair, t = separation(run_dir)
    assert dist >= KEPT, (dist, pair, t - t0)
    ref = np.asarray(json.loads(RunLayout(run_dir).design.read_text())["reference"])
    tr = _truth(run_dir)
    sel = np.flatnonzero((tr.times >= t0) & (tr.times <= t1))
    smallest = min(affine_image(ref, tr.positions[k]).scales[-1] for k in sel)
    assert smallest >= 1.5, smallest
    # the GCS saw it too: its image records and its summary
    img = read_csv(RunLayout(run_dir).image)
    flying = (img["t"] >= t0) & (img["t"] <= t1)
    assert img["s3"][flying].min() >= 1.5 and img["degenerate"][flying].max() == 0
    monitor = separation_summary(run_dir)  # the emulator's, every physics tick
    assert monitor["collisions"] == 0 and monitor["min_distance"] >= KEPT, monitor
