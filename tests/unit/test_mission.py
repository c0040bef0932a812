"""Mission phase conditions and the runner, stepped with synthetic observations."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from swarmctl.config.swarm import parse_mission
from swarmctl.mission import FLY, HOLD, LAND, MissionRunner, Observation, end_reason

MISSION = {
    "on_agent_lost": "hold",
    "phases": [
        {"action": "takeoff", "timeout": 20},
        {"mode": "form", "until": {"converged": 0.02}, "timeout": 30},
        {"mode": "coverage", "until": {"size_at_least": 9.0}, "timeout": 25},
        {"mode": "consensus", "until": {"size_at_most": 2.0, "elapsed": 10}},
        {"action": "hold", "until": {"elapsed": 4}},
        {"action": "land"},
    ],
}


def obs(t, airborne=8, err=None, size=None, lost=()):
    return Observation(t=t, alive=8, expected=8, airborne=airborne, shape_error=err, size=size,
                       lost=tuple(lost))


def test_full_mission_walk_with_reasons():
    r = MissionRunner(parse_mission(MISSION, "m.yaml"))
    assert r.start(0.0).phase == "takeoff" and r.command() == FLY
    assert r.step(obs(1.0, airborne=5)) == []
    [tr] = r.step(obs(2.0, airborne=8))
    assert (tr.previous, tr.phase) == ("takeoff", "form") and "all 8 agents airborne" in tr.reason
    assert r.step(obs(3.0, err=0.5)) == []
    [tr] = r.step(obs(9.0, err=0.019))
    assert tr.phase == "coverage" and "shape converged" in tr.reason and "7.0 s" in tr.reason
    assert r.step(obs(10.0, size=8.9)) == []
    [tr] = r.step(obs(11.0, size=9.1))
    assert tr.phase == "consensus" and "size 9.10 m >= 9 m" in tr.reason
    [tr] = r.step(obs(21.5, size=5.0))
    assert tr.phase == "hold" and "elapsed 10 s" in tr.reason
    assert r.command() == HOLD
    [tr] = r.step(obs(25.6))
    assert tr.phase == "land" and r.command() == LAND
    assert r.step(obs(100.0)) == []  # land ends when the GCS sees everyone down, not by time
    assert [h.phase for h in r.history] == ["takeoff", "form", "coverage", "consensus", "hold",
                                            "land"]


def test_timeout_continues_or_aborts():
    r = MissionRunner(parse_mission(MISSION, "m.yaml"))
    r.start(0.0)
    r.step(obs(1.0))
    [tr] = r.step(obs(31.5, err=0.2))  # form never converged: timeout, continue by default
    assert tr.phase == "coverage" and tr.reason == "timeout after 30 s" and not tr.abort
    strict = dict(MISSION, on_timeout="abort")
    r = MissionRunner(parse_mission(strict, "m.yaml"))
    r.start(0.0)
    r.step(obs(1.0))
    [tr] = r.step(obs(31.5, err=0.2))
    assert tr.abort and r.finished and r.command() == HOLD and "timeout" in tr.reason


def test_takeoff_timeout_always_aborts():
    r = MissionRunner(parse_mission(MISSION, "m.yaml"))
    r.start(0.0)
    [tr] = r.step(obs(20.5, airborne=7))
    assert tr.abort and "takeoff" in tr.reason


def test_lost_agent_aborts_to_the_configured_action():
    for action, command in (("hold", HOLD), ("land", LAND)):
        r = MissionRunner(parse_mission(dict(MISSION, on_agent_lost=action), "m.yaml"))
        r.start(0.0)
        r.step(obs(1.0))
        [tr] = r.step(obs(2.0, lost=(3,)))
        assert tr.abort and tr.phase == f"abort-{action}" and "agent(s) 3 lost" in tr.reason
        assert r.command() == command and r.step(obs(3.0, lost=(3,))) == []


@given(st.floats(0.001, 100), st.floats(0.0, 200))
def test_elapsed_condition_is_exact(limit, t):
    m = parse_mission({"phases": [{"action": "takeoff"},
                                  {"mode": "form", "until": {"elapsed": limit}},
                                  {"action": "land"}]}, "m.yaml")
    reason = end_reason(m.phases[1], 0.0, obs(t))
    assert (reason is not None) == (t >= limit)


def test_min_scale_qualifies_convergence_and_a_pose_phase_ends_within_tolerance():
    import pytest

    from swarmctl.config import ConfigError

    m = parse_mission({"phases": [
        {"action": "takeoff"},
        {"mode": "pitch", "until": {"converged": 0.02, "min_scale": 1.5}, "timeout": 60},
        {"name": "move", "mode": "pose", "params": {"x": 1.0}},
        {"action": "land"}]}, "m.yaml")
    qualified, pose = m.phases[1], m.phases[2]
    flat = Observation(5.0, 8, 8, 8, 0.001, 3.0, (), (3.0, 2.9, 0.01))
    full = Observation(5.0, 8, 8, 8, 0.001, 3.0, (), (3.0, 2.9, 2.0))
    assert end_reason(qualified, 0.0, flat) is None  # converged, but flat: not the shape
    assert "smallest scale 2.00 >= 1.5" in end_reason(qualified, 0.0, full)
    assert end_reason(qualified, 0.0, Observation(5.0, 8, 8, 8, 0.001, 3.0)) is None  # no fit
    assert pose.timeout == 60.0 and end_reason(pose, 0.0, full) is None
    done = Observation(5.0, 8, 8, 8, 0.001, 3.0, (), (3.0, 3.0, 3.0), pose_done=True)
    assert "pose reached" in end_reason(pose, 0.0, done)
    assert "converged" in end_reason(qualified, 0.0, done)  # pose_done ends pose phases only
    with pytest.raises(ConfigError, match="min_scale: qualifies `converged`"):
        parse_mission({"phases": [{"action": "takeoff"},
                                  {"mode": "form", "until": {"min_scale": 1.0}},
                                  {"action": "land"}]}, "m.yaml")
