"""The ground station's logic without a bus: requests, refusals, mission actions, loss detection.
Bus callbacks are fed fake samples/queries carrying real encoded payloads."""

from __future__ import annotations

import json
import time

import pytest

from swarmctl.bus.codec import (
    AgentState,
    AgentStatus,
    Command,
    Phase,
    Request,
    RequestKind,
    decode_reply,
    encode,
)
from swarmctl.config.swarm import parse_mission, parse_swarm
from swarmctl.gcs import GcsOptions, GroundStation
from swarmctl.runrecord import read_events
from tests.unit.formation.gen import OCTAGON, octagon8

MISSION = {"on_agent_lost": "land", "phases": [
    {"action": "takeoff"}, {"mode": "form", "until": {"converged": 0.05}},
    {"mode": "consensus", "params": {"rate": 0.1}, "until": {"elapsed": 5}}, {"action": "land"}]}


@pytest.fixture
def gcs(tmp_path):
    (tmp_path / "f.yaml").write_text("name: f\n")
    cfg = parse_swarm({"name": "t", "formation": "f.yaml", "kappa": 1.0,
                       "control": {"rate_hz": 50, "activation_margin": 0.3}},
                      str(tmp_path / "s.yaml"))
    g = GroundStation(cfg, octagon8(), parse_mission(MISSION, "m.yaml"),
                      GcsOptions(run_dir=tmp_path / "run", lost_after=1.0))
    yield g
    g.recorder.close()


def ask(g, kind, name="", **params):
    return decode_reply(g.handle_request(
        encode(Request(7, time.time(), kind, name, tuple(params.items())))))


def test_unknown_mode_is_refused_and_the_mode_kept(gcs):
    before = gcs.mode
    r = ask(gcs, RequestKind.MODE, "warp")
    assert not r.ok and "unknown mode 'warp'" in r.message and r.seq == 7
    assert gcs.mode == before and r.mode == before
    r = ask(gcs, RequestKind.MODE, "escort", agent=42.0)
    assert not r.ok and "42" in r.message and gcs.mode == before
    refused = read_events(gcs.options.run_dir, "refused")
    assert [e["name"] for e in refused] == ["warp", "escort"]


def test_accepted_mode_gets_new_seq_and_an_aligned_future_tick(gcs):
    t = time.time()
    r = ask(gcs, RequestKind.MODE, "consensus", rate=0.2)
    assert r.ok and r.mode.seq == 1 and r.mode.name == "consensus"
    assert r.mode.command == Command.FLY
    assert r.mode.activate_at >= t + 0.3 - 0.001
    assert abs(r.mode.activate_at / 0.02 - round(r.mode.activate_at / 0.02)) < 0.01
    assert r.mode.T[0][0] == pytest.approx(-0.2)
    assert gcs.manual  # an operator's mode stops the mission from advancing
    assert ask(gcs, RequestKind.GET_MODE).message == "consensus"
    summary = json.loads(ask(gcs, RequestKind.PING).message)
    assert summary["mode"] == "consensus" and summary["expected"] == 8


def test_garbage_request_gets_a_refusal_not_a_crash(gcs):
    reply = decode_reply(gcs.handle_request(b"junk"))
    assert not reply.ok and "bad request" in reply.message
    assert gcs.drops.total == 1


def test_land_request_publishes_land(gcs):
    r = ask(gcs, RequestKind.LAND)
    assert r.ok and gcs.mode.command == Command.LAND and gcs.landing


def _status(i, phase=Phase.FLYING, stale=()):
    return AgentStatus(i, 1, time.time(), phase, 0, 10, 0, 0, 0, 0, 0, 0.001, 0.002, stale)


def _feed(g, i, phase=Phase.FLYING, pos=None, stale=()):
    key = g.keys.status(i)
    g.on_status(key, encode(_status(i, phase, stale)))
    p = pos if pos is not None else (OCTAGON[i - 1][0] * 4, OCTAGON[i - 1][1] * 4, 3.0)
    st = AgentState(i, 1, time.time(), p, (0.0, 0.0, 0.0), 1)
    g.on_state(g.keys.pose(i), encode(st))
    g.agents[i].alive = g.agents[i].seen_alive = True


def test_mission_runs_on_observations_and_a_lost_agent_lands_everyone(gcs):
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    assert gcs.tick()
    assert gcs.runner.phase.name == "form"  # all airborne ended the take-off
    assert gcs.tick() and gcs.runner.phase.name == "consensus"  # the shape is exact: converged
    assert gcs.mode.name == "consensus" and gcs.mode.command == Command.FLY
    gcs.agents[3].alive = False  # liveliness token gone
    _feed(gcs, 2, stale=(3,))
    assert gcs.tick()
    assert gcs.mode.command == Command.LAND and gcs.landing
    kinds = [e["kind"] for e in read_events(gcs.options.run_dir)]
    assert "lost" in kinds and "stale" in kinds
    [lost] = read_events(gcs.options.run_dir, "lost")
    assert lost["agent"] == 3 and "liveliness" in lost["reason"]
    for i in (1, 2, 4, 5, 6, 7, 8):
        _feed(gcs, i, phase=Phase.LANDED)
    assert not gcs.tick()  # everyone down (or lost): the GCS is done
    assert gcs.final_reason == "landed"


def test_mismatched_state_key_is_dropped(gcs):
    st = AgentState(2, 1, time.time(), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0)
    gcs.on_state(gcs.keys.pose(5), encode(st))
    gcs.on_state(gcs.keys.pose(5), b"xx")
    assert gcs.agents[2].state is None and gcs.drops.total == 2


def test_mismatched_status_key_is_dropped(gcs):
    """Agent 3's identity may publish on agent/3/status only: a status for agent 5 there is
    dropped and counted, agent 5's view unchanged."""
    gcs.on_status(gcs.keys.status(3), encode(_status(5, Phase.LANDED)))
    assert gcs.agents[5].status is None and gcs.agents[3].status is None
    assert gcs.drops.total == 1
    gcs.on_status(gcs.keys.status(5), encode(_status(5)))
    assert gcs.agents[5].status is not None and gcs.drops.total == 1


def test_no_mode_or_hold_once_landing(gcs):
    ask(gcs, RequestKind.LAND)
    for kind in (RequestKind.MODE, RequestKind.HOLD):
        r = ask(gcs, kind, "consensus")
        assert not r.ok and "landing" in r.message
    assert gcs.mode.command == Command.LAND


def test_too_fast_mode_is_accepted_with_a_clipping_note(tmp_path):
    design = octagon8()
    (tmp_path / "f.yaml").write_text("name: f\n")
    cfg = parse_swarm({"name": "t", "formation": "f.yaml", "control": {"h": 2.0},
                       "vehicles": {"speed_limit": 1.0}}, str(tmp_path / "s.yaml"))
    g = GroundStation(cfg, design, parse_mission(MISSION, "m.yaml"),
                      GcsOptions(run_dir=tmp_path / "run"))
    try:
        for i in range(1, 9):
            _feed(g, i)  # the reference at 4 m per unit
        r = ask(g, RequestKind.MODE, "escort", agent=2.0, omega=0.1)
        assert r.ok and "note" not in r.message  # <= 0.1 rad/s * 9 m < 1 m/s
        r = ask(g, RequestKind.MODE, "escort", agent=2.0, omega=0.5)
        assert r.ok and "note: agent(s)" in r.message and "1 m/s limit" in r.message
        assert "4" in r.message.split("agent(s)")[1].split("would")[0]  # the farthest from 2
    finally:
        g.recorder.close()


def test_stale_neighbours_before_take_off_are_not_flight_events(gcs):
    """Agents of a later start-up wave do not exist yet: a waiting agent reports them stale,
    which is not an event; the same stale set once the agent flies is one."""
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i, phase=Phase.WAITING_NEIGHBOURS, stale=(5, 6) if i == 3 else ())
    gcs.tick()
    assert "stale" not in [e["kind"] for e in read_events(gcs.options.run_dir)]
    _feed(gcs, 3, phase=Phase.FLYING, stale=(5, 6))
    gcs.tick()
    [ev] = read_events(gcs.options.run_dir, "stale")
    assert ev["agent"] == 3 and ev["neighbours"] == [5, 6]


def test_a_stall_of_the_gcs_itself_is_not_agent_loss(gcs):
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    assert gcs.tick()
    for v in gcs.agents.values():  # the GCS was stopped for 6 s: its statuses look old
        v.status_rx -= 6.0
    gcs.last_tick -= 6.0
    assert gcs.tick()
    assert not gcs.last_obs.lost and read_events(gcs.options.run_dir, "stall")


def test_a_silent_agent_is_lost_then_back_when_its_status_resumes(gcs):
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    gcs.tick()
    gcs.agents[4].status_rx -= 10.0  # no status for 10 s while the GCS ran
    gcs.tick()
    assert gcs.last_obs.lost == (4,)
    _feed(gcs, 4)
    gcs.tick()
    assert gcs.last_obs.lost == () and read_events(gcs.options.run_dir, "recovered")


def test_a_lasting_vehicle_link_loss_is_agent_loss_a_moment_is_not(gcs):
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    gcs.tick()
    _feed(gcs, 6, phase=Phase.VEHICLE_LOST)
    gcs.tick()
    assert gcs.last_obs.lost == ()  # a moment: the agent holds, the mission goes on
    gcs.agents[6].vehicle_lost_since -= gcs.options.lost_after
    _feed(gcs, 6, phase=Phase.VEHICLE_LOST)
    gcs.tick()
    assert gcs.last_obs.lost == (6,)
    [lost] = read_events(gcs.options.run_dir, "lost")
    assert "vehicle link" in lost["reason"]


def test_a_restarted_gcs_holds_and_numbers_its_modes_in_a_new_epoch(gcs, tmp_path):
    first = gcs.mode.epoch
    assert gcs.mode.command == Command.FLY and not gcs.restarted
    gcs.recorder.event("phase", phase="takeoff")
    again = GroundStation(config=gcs.config, design=gcs.design, mission=gcs.mission,
                          options=gcs.options)
    try:
        assert again.restarted and again.mode.command == Command.HOLD
        assert again.mode.epoch >= first and again.mode.seq == 0
        again.start_mission()
        assert again.runner.finished and again.manual
        r = ask(again, RequestKind.MODE, "consensus", rate=0.1)
        assert r.ok and r.mode.seq == 1 and r.mode.epoch == again.epoch
        assert read_events(gcs.options.run_dir, "gcs-restart")
    finally:
        again.recorder.close()


def test_an_agent_held_still_by_collision_avoidance_is_an_event_and_its_release_too(gcs):
    """The agents say it in their status note; the GCS makes it an event (once per hold) and
    leaves the mission alone: the operator decides (change the mode or scale up)."""
    from dataclasses import replace

    from swarmctl.avoidance import HELD_NOTE

    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    gcs.tick()
    held = replace(_status(3), note=f"{HELD_NOTE} for 4 s (the formation wants it closer than "
                                    "d_safe)")
    for _ in range(2):  # the same hold in two statuses: one event
        gcs.on_status(gcs.keys.status(3), encode(held))
        gcs.tick()
    [ev] = read_events(gcs.options.run_dir, "avoid_held")
    assert ev["agent"] == 3 and HELD_NOTE in ev["note"]
    assert not read_events(gcs.options.run_dir, "avoid_released")
    assert not gcs.runner.aborted
    _feed(gcs, 3)
    gcs.tick()
    [ev] = read_events(gcs.options.run_dir, "avoid_released")
    assert ev["agent"] == 3


def test_processes_gone_mid_period_are_lost_not_a_landed_mission(gcs, monkeypatch):
    """Every agent's liveliness drops between a period's observation and its end (a GCS resumed
    after a stall gets them all at once): the mission is not "landed" that period; the next one
    sees the agents lost and aborts (the outcome stays truthful)."""
    gcs.apply(gcs.runner.start(time.time()))
    for i in range(1, 9):
        _feed(gcs, i)
    assert gcs.tick() and gcs.tick() and gcs.runner.phase.name == "consensus"
    observe = gcs.observe

    def observe_then_all_gone(now):
        obs = observe(now)
        for v in gcs.agents.values():
            v.alive = False
        return obs

    monkeypatch.setattr(gcs, "observe", observe_then_all_gone)
    assert gcs.tick()  # not over: nobody was seen lost yet
    monkeypatch.setattr(gcs, "observe", observe)
    assert not gcs.tick()  # now lost, the mission aborted to land, and nobody is left flying
    assert [e["agent"] for e in read_events(gcs.options.run_dir, "lost")] == list(range(1, 9))
    assert any(e.get("abort") for e in read_events(gcs.options.run_dir, "phase"))
