"""End-to-end: one real 8-agent swarm (emulator + GCS + 8 agent processes, Zenoh on loopback,
MAVLink over UDP) flown once per module through `swarmctl run`; the tests read its records.

Mission: take-off -> form (until shape error <= 0.02) -> consensus (rate 0.1, 8 s) -> escort
(agent 2, omega 0.2, 8 s) -> hold (2 s) -> land. While it flies the fixture sends the bad inputs
of test 6 (unknown mode, bad parameter, garbage payloads on the bus).

Tolerances: convergence residual <= 2 % (issue), within 3x the design's prediction
ln(50) / (h * margin) plus take-off lag; steady velocities within 5 % of sum_j c_ij (p_i - p_j)
evaluated on the truth positions one vehicle lag (0.3 s) earlier; trajectory vs the offline RK4
simulation (same initial state, control period, vehicle lag) within 5 % of the formation size
over 4 s; same-tick switching; setpoint mask/frame/target/rate +-10 %.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from swarmctl.runrecord import RunLayout, read_csv, read_events, tracks_from_columns
from tests.helpers import ProcessGroup

pytestmark = pytest.mark.e2e
PY = sys.executable
LAG = 0.3  # the emulator's velocity time constant (sim/physics.py TAU)

MISSION = """
on_agent_lost: hold
phases:
  - action: takeoff
  - {name: form, mode: form, until: {converged: 0.02}, timeout: 40}
  - {name: consensus, mode: consensus, params: {rate: 0.1}, until: {elapsed: 8}}
  - {name: escort, mode: escort, params: {agent: 2, omega: 0.2}, until: {elapsed: 8}}
  - {name: hold, action: hold, until: {elapsed: 2}}
  - action: land
"""


PAPER8 = Path(__file__).resolve().parents[2] / "configs" / "paper8.yaml"


def _write_inputs(d: Path, extra: str = "") -> Path:
    """The swarm config (paper8, as configs/demo8.yaml flies it; `extra`: more lines of it) and
    the mission, in d."""
    (d / "mission.yaml").write_text(MISSION)
    cfg = d / "swarm.yaml"
    cfg.write_text(
        f"name: e2e8\nformation: {PAPER8}\nmission: mission.yaml\nscale: 4.0\n"
        "vehicles: {altitude: 3.0, speed_limit: 3.0, scatter: {radius: 3, min_separation: 3, "
        "seed: 8}}\n"
        # h as configs/demo8.yaml (no saturation wind-up on the K route)
        "control: {h: 1.5, rate_hz: 50, stale_after: 0.5}\n" + extra)
    return cfg


def launch_args(cfg: Path, run_dir: Path) -> list[str]:
    return [PY, "-m", "swarmctl", "run", str(cfg), "--run-dir", str(run_dir), "--no-plots"]


def wait_phase(run_dir: Path, phase: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if RunLayout(run_dir).events.is_file():
            for e in read_events(run_dir, "phase"):
                if e.get("phase") == phase:
                    return e
        time.sleep(0.2)
    raise AssertionError(f"phase {phase!r} not reached within {timeout} s")


def bad_inputs(run_dir: Path) -> dict:
    """Test 6 while the swarm flies: refused mode requests and garbage on the bus; first the
    status table (and when it was asked: on a loaded host a phase may end meanwhile)."""
    out = {}
    t0 = time.time()
    r = subprocess.run([PY, "-m", "swarmctl", "status", "--run", str(run_dir)],
                       capture_output=True, text=True, timeout=60)
    out["status"] = (r.returncode, r.stdout + r.stderr)
    out["status_window"] = (t0, time.time())
    for name, extra in (("warp", []), ("escort", ["agent=42"])):
        r = subprocess.run([PY, "-m", "swarmctl", "mode", name, *extra, "--run", str(run_dir)],
                           capture_output=True, text=True, timeout=60)
        out[name] = (r.returncode, r.stderr)
    from swarmctl.bus.config import BusConfig
    from swarmctl.bus.keys import SwarmKeys
    from swarmctl.bus.session import open_bus

    info = json.loads((run_dir / "run.json").read_text())
    keys = SwarmKeys(info["swarm"])
    # clients of the swarm's router, as every tool is (the router serves clients; it does not
    # broker between peers, so a peer linked only to the hub would reach no agent). The bus is
    # secured: the garbage comes from a session holding agent 2's credential (a buggy agent 2:
    # the only keys it may publish on are its own), the junk request from the operator's.
    client = BusConfig(mode="client", connect=(info["hub"],))
    with open_bus(client, security=identity(run_dir, "agent-2")) as s:
        time.sleep(0.5)
        for _ in range(20):
            s.put(keys.state(2), b"\x00garbage")
            s.put(keys.state(2), b"SW\x01\x01" + b"\x00" * 10)  # ours, truncated
            s.put(keys.mode, b"not a mode")  # not its key: dropped by the router
            time.sleep(0.02)
    with open_bus(client, security=identity(run_dir, "operator")) as s:
        out["junk_request_replied"] = bool(s.query(keys.gcs_request, b"junk", timeout=3.0))
    return out


def identity(run_dir: Path, name: str):
    """A session security holding `name`'s credential of the run, with a Zenoh id of its own
    (the run's id of an identity belongs to its process)."""
    import dataclasses

    from swarmctl.bus.security import SessionSecurity

    sec = SessionSecurity.load(name, run_dir / "security" / "zenoh" / f"{name}.json")
    return dataclasses.replace(sec, credentials=dataclasses.replace(sec.credentials, zid=None))


@contextlib.contextmanager
def launched_swarm(d: Path, extra: str = ""):
    """`swarmctl run` of the 8-agent test swarm in d (`extra`: more lines of its config), once
    it flies consensus; stopped on exit."""
    run_dir = d / "run"
    cfg = _write_inputs(d, extra)
    group = ProcessGroup()
    log = open(d / "launcher.log", "w")
    try:
        proc = group.start(launch_args(cfg, run_dir), stdout=log,
                           stderr=subprocess.STDOUT)
        wait_phase(run_dir, "consensus", 150)
        yield proc, run_dir
    finally:
        group.stop_all()
        log.close()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    with launched_swarm(d) as (proc, run_dir):
        bad = bad_inputs(run_dir)
        code = proc.wait(timeout=150)
        info = json.loads((run_dir / "run.json").read_text())
        yield {"run_dir": run_dir, "code": code, "bad": bad, "info": info,
               "log": (d / "launcher.log").read_text()}


def _truth(run_dir: Path):
    cols = read_csv(RunLayout(run_dir).truth)
    return tracks_from_columns(cols, "time_unix", "sysid", ("east", "north", "up"),
                               ("v_east", "v_north", "v_up"))


def _phase_times(run_dir: Path) -> dict[str, float]:
    return {e["phase"]: e["t"] for e in read_events(run_dir, "phase") if e.get("phase")}


def test_run_completes_and_leaves_nothing_running(flight):
    assert flight["code"] == 0, flight["log"][-3000:]
    info = flight["info"]
    assert info["outcome"] == "completed" and not info["crashes"]
    alive = [pid for pid in info["pids"].values() if psutil.pid_exists(pid)
             and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
    assert alive == []
    for e in info["exits"]:
        assert e["code"] == 0 or e["expected"], e


def test_1_converges_to_an_affine_image_in_predicted_time(flight):
    run_dir = flight["run_dir"]
    design = json.loads(RunLayout(run_dir).design.read_text())
    phases = _phase_times(run_dir)
    [form] = [e for e in read_events(run_dir, "phase") if e.get("phase") == "consensus"]
    assert "shape converged" in form["reason"]
    from swarmctl.formation.shape import shape_error

    tr = _truth(run_dir)
    k = np.searchsorted(tr.times, phases["consensus"])
    err = shape_error(np.asarray(design["reference"]), tr.positions[k, :, :2])
    assert err <= 0.02 * 1.5  # truth at the switch (bus view said <= 0.02)
    h = flown_h(run_dir)
    predicted = math.log(50) / (h * float(design["stress"]["margin"]))
    took = phases["consensus"] - phases["form"]
    assert took <= 3 * predicted + 10, (took, predicted)


def flown_h(run_dir: Path) -> float:
    """The h the agents fly (their settings: the config's control.h or the design's)."""
    return float(json.loads(RunLayout(run_dir).agent_settings(1).read_text())["h"])


def _law(design: dict, field_T, field_t, P: np.ndarray) -> np.ndarray:
    """u_i = sum_j c_ij (p_i - p_j), c_ij = -h k_i w_ij + sum_c kappa_c mu^c_ij (docs/agent.md)."""
    h = float(design["h_flown"])
    m = int(design["dimension"])
    kappa = {f"t{a + 1}": field_t[a] for a in range(m)}
    kappa.update({f"E{a + 1}{b + 1}": field_T[a][b] for a in range(m) for b in range(m)})
    U = np.zeros_like(P)
    for row in design["agents"]:
        i = row["id"] - 1
        for k, j in enumerate(row["neighbours"]):
            c = -h * row["k"] * row["weights"][k] + sum(
                kappa[name] * row["mu"][name][k] for name in kappa)
            U[i] += c * (P[i] - P[j - 1])
    return U


@pytest.mark.parametrize("mode", ["consensus", "escort"])
def test_2_steady_velocities_match_the_designed_field(flight, mode):
    run_dir = flight["run_dir"]
    design = json.loads(RunLayout(run_dir).design.read_text())
    design["h_flown"] = flown_h(run_dir)
    [ev] = [e for e in read_events(run_dir, "mode") if e["name"] == mode and e["command"] == "fly"]
    phases = _phase_times(run_dir)
    end = min(t for t in phases.values() if t > ev["activate_at"])
    tr = _truth(run_dir)
    sel = np.where((tr.times > ev["activate_at"] + 2.0) & (tr.times < end - 0.2))[0]
    assert len(sel) > 20
    errs = []
    for k in sel:
        kl = np.searchsorted(tr.times, tr.times[k] - LAG)  # the vehicle lags its command
        U = _law(design, ev["field_T"], ev["field_t"], tr.positions[kl, :, :2])
        V = tr.velocities[k, :, :2]
        errs.append(np.linalg.norm(V - U) / np.linalg.norm(U))
    assert np.median(errs) <= 0.05, np.median(errs)


def test_2_trajectory_matches_offline_simulation(flight):
    from swarmctl.formation.simulate import Variant, simulate

    run_dir = flight["run_dir"]
    design = json.loads(RunLayout(run_dir).design.read_text())
    design["h_flown"] = flown_h(run_dir)
    [ev] = [e for e in read_events(run_dir, "mode") if e["name"] == "consensus"
            and e["command"] == "fly"]
    tr = _truth(run_dir)
    k0 = np.searchsorted(tr.times, ev["activate_at"] + 1.0)
    k1 = np.searchsorted(tr.times, tr.times[k0] + 4.0)
    n = int(design["n"])
    # A = -h K L + kappa Lmu assembled from the rows (the same numbers the agents use).
    A = np.zeros((n, n))
    for i in range(n):
        e = np.zeros((n, 2))
        e[i] = 1.0
    for col in range(n):
        P = np.zeros((n, 2))
        P[col, 0] = 1.0
        A[:, col] = _law(design, ev["field_T"], ev["field_t"], P)[:, 0]
    times = tr.times[k0 : k1 + 1] - tr.times[k0]
    P0 = tr.positions[k0, :, :2]
    period = float(flight["info"]["control_period"])
    sim = simulate(A, P0, times, Variant(period=period, lag=LAG, saturate=3.0))
    size = np.sqrt(((P0 - P0.mean(0)) ** 2).sum(1).mean())
    dev = np.linalg.norm(tr.positions[k0 : k1 + 1, :, :2] - sim.positions, axis=2).max()
    assert dev <= 0.05 * size + 0.2, (dev, size)


def test_3_mode_change_takes_effect_on_the_same_tick(flight):
    run_dir = flight["run_dir"]
    lay = RunLayout(run_dir)
    seqs = [e["seq"] for e in read_events(run_dir, "mode") if e["command"] == "fly"]
    assert len(seqs) >= 2
    for seq in seqs[1:]:
        first = {}
        for i in range(1, 9):
            c = read_csv(lay.agent_csv(i))
            ticks = c["tick"][c["mode_seq"] >= seq]
            first[i] = int(ticks[0])
        assert len(set(first.values())) == 1, (seq, first)


def test_4_setpoints_on_the_wire(flight):
    run_dir = flight["run_dir"]
    c = read_csv(RunLayout(run_dir).setpoints)
    assert set(c["type_mask"].astype(int)) == {3527}
    assert set(c["frame"].astype(int)) == {1}
    assert set(c["sysid"].astype(int)) == set(range(1, 9))
    period = float(flight["info"]["control_period"])
    phases = _phase_times(run_dir)
    t0, t1 = phases["form"] + 1.0, phases["land"] - 0.5
    for i in range(1, 9):
        t = c["time_unix"][(c["sysid"] == i) & (c["time_unix"] > t0) & (c["time_unix"] < t1)]
        rate = (len(t) - 1) / (t[-1] - t[0])
        assert abs(rate * period - 1) <= 0.10, (i, rate)
    assert (c["applied"].astype(int) == 1).mean() > 0.99  # right target: the vehicle applied them


def test_6_bad_inputs_are_refused_and_the_swarm_is_unaffected(flight):
    bad = flight["bad"]
    code, err = bad["warp"]
    assert code == 2 and "unknown mode 'warp'" in err and "keeps" in err
    code, err = bad["escort"]
    assert code == 2 and "42" in err
    assert bad["junk_request_replied"]
    run_dir = flight["run_dir"]
    refused = read_events(run_dir, "refused")
    assert {e["name"] for e in refused} >= {"warp", "escort"}
    st = read_csv(RunLayout(run_dir).status)
    assert st["dropped"].max() > 0  # agents counted the garbage ...
    assert flight["info"]["outcome"] == "completed"  # ... and flew the mission to the end
    fly_modes = [e["name"] for e in read_events(run_dir, "mode") if e["command"] == "fly"]
    assert fly_modes == ["form", "consensus", "escort"]  # the refused requests changed nothing


def test_6_wrong_config_is_refused_before_anything_starts(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nformation: nowhere.yaml\n")
    before = {p.pid for p in psutil.Process(os.getpid()).children(recursive=True)}
    r = subprocess.run([PY, "-m", "swarmctl", "run", str(bad), "--run-dir", str(tmp_path / "r")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "formation" in r.stderr and "not found" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "r").exists()
    after = {p.pid for p in psutil.Process(os.getpid()).children(recursive=True)}
    assert after <= before


def test_status_table_while_flying(flight):
    code, text = flight["bad"]["status"]
    assert code == 0, text
    lines = text.splitlines()
    # the phase the GCS was in while the table was asked for: consensus, unless the host was
    # so loaded that the 8 s phase ended before the status command got its answer
    t0, t1 = flight["bad"]["status_window"]
    phases = [(e["t"], e["phase"]) for e in read_events(flight["run_dir"], "phase")]
    during = {p for k, (t, p) in enumerate(phases)
              if t <= t1 and (k + 1 == len(phases) or phases[k + 1][0] >= t0)}
    assert "consensus" in during
    assert any(f"swarm e2e8: phase {p}," in lines[0] for p in during), (lines[0], during)
    assert "alive 8/8" in lines[0]
    assert "shape error 0.0" in lines[0]
    rows = [ln.split() for ln in lines[2:] if ln.strip() and ln.split()[0].isdigit()]
    assert [int(r[0]) for r in rows] == list(range(1, 9))
    assert all(r[1] in ("FLYING", "HOLD") for r in rows)
