"""The launcher's preparation: seeded scattered homes, per-agent settings with only that agent's
row, the emulator config, and missions or control periods refused before anything starts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.document import Design
from swarmctl.launch import LaunchError, prepare, scatter_homes
from tests.unit.formation.gen import OCTAGON, ill_conditioned, ill_conditioned_yaml, octagon8

REF = np.array(OCTAGON, float)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 30), st.floats(1.0, 30.0), st.integers(0, 2**31))
def test_homes_are_seeded_separated_and_inside_their_discs(n, radius, seed):
    sep = radius / (2 * np.sqrt(n))
    centres = np.random.default_rng(0).uniform(-50, 50, (n, 2))
    a = scatter_homes(n, radius, sep, seed, centres)
    assert np.array_equal(a, scatter_homes(n, radius, sep, seed, centres))  # seeded
    assert np.all(np.linalg.norm(a - centres, axis=1) <= radius + 1e-9)
    d = np.linalg.norm(a[:, None] - a[None], axis=2) + np.eye(n) * 1e9
    assert d.min() >= sep - 1e-9


def test_impossible_scatter_is_a_clear_error():
    with pytest.raises(LaunchError, match="raise vehicles.scatter.radius"):
        scatter_homes(50, 1.0, 2.0, 1)


def _config(tmp_path, mission: str, control: str = "h: 1.0", formation: str = "name: f\n"
            ) -> str:
    (tmp_path / "f.yaml").write_text(formation)
    (tmp_path / "m.yaml").write_text(mission)
    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: prep\nformation: f.yaml\nmission: m.yaml\nscale: 4\n"
                   "vehicles: {altitude: 5, altitude_step: 0.5, speed_limit: 2.5, "
                   "scatter: {radius: 2, min_separation: 1, seed: 3}}\ncontrol: {" + control +
                   "}\n")
    return str(cfg)


GOOD = """phases:
  - action: takeoff
  - {mode: spin, until: {elapsed: 3}}
  - action: land
"""


def test_prepare_writes_only_each_agents_row(tmp_path):
    plan = prepare(_config(tmp_path, GOOD), design=octagon8(), run_dir=tmp_path / "run")
    lay = plan.layout
    sim = json.loads(lay.sim_config.read_text())
    assert [v["sysid"] for v in sim["vehicles"]] == list(range(1, 9))
    ports = [v["ports"]["client"] for v in sim["vehicles"]]
    assert len(set(ports)) == 8
    homes = np.array([[v["home"]["east"], v["home"]["north"]] for v in sim["vehicles"]])
    assert np.all(np.linalg.norm(homes - 4 * (REF - REF.mean(0)), axis=1) <= 2 + 1e-9)
    for i in range(1, 9):
        s = json.loads(lay.agent_settings(i).read_text())
        assert s["row"]["id"] == i and "agents" not in s and "reference" not in json.dumps(s)
        assert s["vehicle"]["url"] == f"udpin:127.0.0.1:{ports[i - 1]}"
        assert s["altitude"] == pytest.approx(5 + 0.5 * (i - 1))
        assert s["max_speed"] == 2.5 and s["h"] == 1.0
        # the neighbour mesh: the hub (the GCS's router) first, then exactly the listen
        # endpoints of the lower-id neighbours; its own listen port; no gossip
        own = lambda j: f"tcp/127.0.0.1:{plan.bus_ports[j - 1]}"
        lower = [own(j) for j in s["row"]["neighbours"] if j < i]
        assert s["bus"]["connect"] == [plan.hub, *lower] and plan.hub.startswith("tcp/127.0.0.1:")
        assert s["bus"]["listen"] == [own(i)] and s["bus"]["gossip"] is False
        assert s["bus"]["lowlatency"] is True  # agent-agent links; the GCS link falls back
    assert len(set(plan.bus_ports)) == 8
    run = json.loads(lay.run_json.read_text())
    assert run["state"] == "prepared" and run["n"] == 8
    # the run's design.json is the design itself, and each settings row is that agent's row
    assert Design.from_json(json.loads(lay.design.read_text()), str(lay.design)) == octagon8()
    from swarmctl.agent.settings import load_settings

    assert load_settings(lay.agent_settings(3)).row == octagon8().agents[2]


def test_prepare_refuses_a_mission_with_an_unknown_mode(tmp_path):
    bad = GOOD.replace("spin", "warp")
    with pytest.raises(LaunchError) as info:
        prepare(_config(tmp_path, bad), design=octagon8(), run_dir=tmp_path / "run")
    assert "m.yaml: phases[1]" in str(info.value) and "unknown mode 'warp'" in str(info.value)
    assert not (tmp_path / "run").exists()  # refused before anything was written or started


def test_a_design_whose_period_limit_is_microseconds_is_refused_with_the_fix(tmp_path):
    """margin 2e-5 -> h 2e4 -> the agents' loop is stable only below ~53 us: no control rate
    can fly it, nor a lower h, nor slower modes; only a better-conditioned framework."""
    design = ill_conditioned(1e-5)
    assert design.stress.margin < 1e-4 and design.control_period_max < 1e-4
    mission = GOOD.replace("spin", "consensus")
    with pytest.raises(LaunchError) as info:
        prepare(_config(tmp_path, mission, control="rate_hz: 50"), design=design,
                run_dir=tmp_path / "run")
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path / 's.yaml'}: control: the largest stable control period is ")
    limit = float(msg.split("control period is ")[1].split(" µs")[0])
    assert limit == pytest.approx(1e6 * design.max_period(design.modes["consensus"].field,
                                                           design.h), rel=2e-3)
    assert "shorter than the control period 20 ms (50 Hz)" in msg
    assert f"at h = {design.h:.3g}" in msg
    assert "a faster control rate is no fix" in msg and "at most 400" in msg
    assert "a lower h is no fix" in msg and "slower modes are no fix" in msg
    assert "more edges or a better-conditioned reference shape" in msg
    assert f"stress margin is {design.stress.margin:.3g}" in msg
    assert not (tmp_path / "run").exists()  # refused before anything was written or started


def test_a_period_limit_of_milliseconds_is_refused_with_the_rate_that_flies_it(tmp_path):
    design = ill_conditioned(1e-3)  # limit ~5 ms at its h of ~200
    with pytest.raises(LaunchError) as info:
        prepare(_config(tmp_path, GOOD.replace("spin", "consensus"), control="rate_hz: 50"),
                design=design, run_dir=tmp_path / "run")
    msg = str(info.value)
    need = int(msg.split("raise control.rate_hz to at least ")[1].split(" Hz")[0])
    assert 1 / need <= design.control_period_max < 1 / (need - 1)
    assert not (tmp_path / "run").exists()
    plan = prepare(_config(tmp_path, GOOD.replace("spin", "consensus"),
                           control=f"rate_hz: {need}, stale_after: 0.5, activation_margin: 0.3"),
                   design=design, run_dir=tmp_path / "run")  # the fix it names flies
    assert plan.n == 6


def test_swarmctl_run_refuses_the_ill_conditioned_design_before_starting(tmp_path, capsys):
    from swarmctl.cli import main

    cfg = _config(tmp_path, GOOD.replace("spin", "consensus"), control="rate_hz: 50",
                  formation=ill_conditioned_yaml(1e-5))
    assert main(["run", cfg, "--run-dir", str(tmp_path / "run"), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmctl run: error: ") and "Traceback" not in err
    assert "µs" in err and "more edges or a better-conditioned reference shape" in err
    assert not (tmp_path / "run").exists()


def test_vehicle_ports_avoid_the_ephemeral_range():
    from swarmctl.launch import _ephemeral_range, free_udp_ports

    ports = free_udp_ports(50)
    low, high = _ephemeral_range()
    assert len(set(ports)) == 50
    if low > 20200:  # room below it: nothing another process may take meanwhile
        assert all(p < low for p in ports)


def test_agents_get_one_zenoh_worker_thread_and_a_lower_priority(monkeypatch):
    from swarmctl import launch
    from swarmctl.bus.config import SMALL_RUNTIME, small_runtime_env

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    assert small_runtime_env() == {"ZENOH_RUNTIME": SMALL_RUNTIME}
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 2))")
    assert small_runtime_env() == {}  # the user's choice wins
    assert [launch.agent_nice(n) for n in (1, 8, 9, 49, 50, 100)] == [0, 0, 10, 10, 19, 19]


def test_realtime_choice_auto_from_50_agents_on_refused_clearly(monkeypatch):
    from swarmctl import launch

    monkeypatch.setattr(launch, "realtime_refusal", lambda: None)
    monkeypatch.setattr(launch.os, "cpu_count", lambda: 2)
    assert [launch.agent_realtime("auto", n, 20.0) for n in (8, 49, 50, 100)] == [0, 0, 1, 1]
    # more agent ticks than 2 CPUs can take under real-time scheduling: ordinary scheduling
    assert launch.agent_realtime("auto", 100, 50.0) == 0
    assert launch.agent_realtime("auto", 50, 50.0) == 0
    # pods tick at about half the cost: 100 x 30 fits 2 CPUs, 100 x 50 still does not
    assert launch.agent_realtime("auto", 100, 30.0, per_process=10) == 1
    assert launch.agent_realtime("auto", 100, 30.0) == 0
    assert launch.agent_realtime("auto", 100, 50.0, per_process=10) == 0
    assert launch.agent_realtime("on", 100, 50.0) == 1  # the user's choice wins
    assert launch.agent_realtime("on", 8) == 1 and launch.agent_realtime("off", 100) == 0
    monkeypatch.setattr(launch, "realtime_refusal", lambda: "Operation not permitted")
    assert launch.agent_realtime("auto", 100) == 0  # falls back to the nice levels
    with pytest.raises(launch.LaunchError, match=r"refuses real-time scheduling \(Operation not "
                       r"permitted\); it needs root, CAP_SYS_NICE or `ulimit -r` >= 3"):
        launch.agent_realtime("on", 100)
    with pytest.raises(launch.LaunchError, match="--realtime 'yes': expected auto, on or off"):
        launch.agent_realtime("yes", 8)


def test_bad_files_are_refused_before_the_design_and_before_anything_is_written(
        tmp_path, monkeypatch):
    from swarmctl import launch
    from swarmctl.config import ConfigError

    def no_design(_path):
        raise AssertionError("the design ran before the files were checked")

    cfg = _config(tmp_path, "phases: [{action: takeoff}, {action: fly}]\n")
    with monkeypatch.context() as m:
        m.setattr(launch, "compute_design", no_design)
        with pytest.raises(ConfigError, match=r"m\.yaml: phases\[1\]\.action"):
            prepare(cfg, run_dir=tmp_path / "run")
    (tmp_path / "bin.yaml").write_bytes(b"\x00\x01\xff\xfe garbage")
    with pytest.raises(ConfigError, match=r"bin\.yaml: byte 2: not a text file"):
        prepare(tmp_path / "bin.yaml", run_dir=tmp_path / "run")
    ref = [[float(i % 20), float(i // 20)] for i in range(300)]
    edges = [[i + 1, i + 2] for i in range(299)]
    big = "name: big\ndimension: 2\nreference: " + json.dumps(ref) + "\nedges: " + \
        json.dumps(edges) + "\nmodes: {spin: {kappa: {r: 1}}}\n"
    with pytest.raises(LaunchError, match=r"reference: 300 agents.*at most 255 agents per swarm"):
        prepare(_config(tmp_path, GOOD, formation=big), run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_prepare_passes_the_safety_section_and_no_avoid_turns_it_off(tmp_path):
    cfg = _config(tmp_path, GOOD)
    with open(cfg, "a") as f:
        f.write("safety: {vehicle_radius: 0.2, gamma: 5, near_period: 0.4}\n")
    plan = prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    s = json.loads(plan.layout.agent_settings(3).read_text())["avoidance"]
    assert s["on"] is True and s["d_safe"] == pytest.approx(0.8)  # 2 x 0.2 + 0.4
    assert s["gamma"] == 5 and s["near_period"] == 0.4 and s["lead"] == 0.3  # vehicles.tau
    # peer mesh: the proximity keys through a client session of the router
    assert s["bus"]["mode"] == "client" and s["bus"]["connect"] == [plan.hub]
    run = json.loads(plan.layout.run_json.read_text())
    assert run["safety"]["avoid"] is True and run["safety"]["d_safe"] == pytest.approx(0.8)
    off = prepare(cfg, design=octagon8(), run_dir=tmp_path / "off", avoid=False)
    assert json.loads(off.layout.agent_settings(3).read_text())["avoidance"]["on"] is False


@pytest.mark.parametrize("safety, problem", [
    ("{gamma: 60}", "safety.gamma: 60 1/s at 50 Hz"),
    ("{d_safe: 1.5}", "vehicles.scatter.min_separation: 1 m is under safety.d_safe (1.5 m)"),
])
def test_unsafe_safety_settings_are_refused(tmp_path, safety, problem):
    from swarmctl.config import ConfigError

    cfg = _config(tmp_path, GOOD, control="h: 1.0, rate_hz: 50")
    with open(cfg, "a") as f:
        f.write(f"safety: {safety}\n")
    with pytest.raises(ConfigError, match=problem.replace("(", r"\(").replace(")", r"\)")):
        prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_3d_take_off_altitudes_make_the_start_full_dimensional(tmp_path):
    from pathlib import Path

    from swarmctl.formation.shape import affine_image

    cage = Path(__file__).resolve().parents[2] / "configs" / "cage3d.yaml"
    cfg = tmp_path / "s3d.yaml"
    cfg.write_text(f"name: s3d\nformation: {cage}\nscale: 3\n"
                   "vehicles: {altitude: 8, scatter: {radius: 3, min_separation: 1.5, seed: 2}}\n")
    plan = prepare(cfg, mode="pitch", duration=5, run_dir=tmp_path / "run")
    z = [json.loads(plan.layout.agent_settings(i).read_text())["altitude"] for i in range(1, 9)]
    assert len(set(np.round(z, 3))) == 8 and min(z) >= 1.0
    start = np.column_stack([plan.homes, z])  # where the vehicles stop climbing
    img = affine_image(np.asarray(plan.design.reference), start, plan.config.min_scale)
    assert not img.degenerate and img.scales[-1] > 1.5  # flat take-off: ~0.03 (issue 13)
