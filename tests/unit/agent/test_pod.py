"""The pod's shared control loop (swarmctl/agent/pod.py), driven by the fake clock, vehicles
and neighbours of test_loop.py: members ticked together, joining and leaving on their own."""

from __future__ import annotations

import dataclasses
import threading

import pytest

from swarmctl.agent.loop import ControlLoop
from swarmctl.agent.pod import SharedLoop, check_pod
from swarmctl.agent.records import TickLog
from swarmctl.agent.scheduling import RealtimeLevels
from swarmctl.agent.settings import AgentError
from swarmctl.bus.codec import AgentState
from tests.unit.agent.test_loop import (
    FakeClock,
    FakeNeighbours,
    FakeVehicle,
    P,
    square_controller,
)


def member_loop(tmp_path, clock, i: int, order: list, stop_after: int = 20, period=P,
                arrive: float = 0.0):
    """Member i's loop on the fake clock; its neighbours' states of tick t are in from
    t + ``arrive``; ``order`` gets ('begin', i) at each publish, ('finish', i) at each send."""
    vehicle = FakeVehicle(clock, position=(float(i), 0.0, 5.0))
    ns = FakeNeighbours(clock, {2: (float(i) + 1.0, 0.0, 5.0), 3: (float(i), 1.0, 5.0)},
                        delay=0.0)
    ctl = square_controller()
    if period != P:
        ctl.period = period
    base_wait, base_send = ns.wait_fresh, vehicle.send_velocity

    def wait_fresh(t_min, timeout, give_up_before=float("-inf")):
        t_tick = t_min + P / 2
        if clock.t < t_tick + arrive:
            clock.sleep(min(timeout, t_tick + arrive - clock.t))
        if clock.t < t_tick + arrive:
            return False
        return base_wait(t_min, 0.0, give_up_before)

    def send(*v):
        order.append(("finish", i))
        return base_send(*v)

    ns.wait_fresh, vehicle.send_velocity = wait_fresh, send

    def publish(t, pose):
        order.append(("begin", i))

    loop = ControlLoop(
        controller=ctl, clock=clock, vehicle=vehicle, neighbours=ns, publish=publish,
        drain=lambda: None, status=lambda: order.append(("status", i)) or False,
        stopped=lambda: len(vehicle.sent) >= stop_after, log=lambda _t: None,
        records=TickLog(tmp_path / f"agent-{i}.csv", ns.ids),
        realtime=RealtimeLevels(round(1 / P), lambda _t: None))
    return loop, vehicle


def fly_all(shared: SharedLoop, loops: list[ControlLoop], together: bool = False):
    """Each loop flown by shared.fly on its own thread (as a member's lifecycle does), the
    shared loop on this one (``together``: once all have asked to join); returns what each
    fly() returned or raised."""
    results: dict[int, object] = {}

    def member(j, loop):
        try:
            results[j] = shared.fly(loop)
        except Exception as exc:
            results[j] = exc

    threads = [threading.Thread(target=member, args=(j, lp), daemon=True)
               for j, lp in enumerate(loops)]
    for t in threads:
        t.start()
    while together and len(shared._joining) < len(loops):
        threading.Event().wait(0.001)
    shared.run(alive=lambda: any(t.is_alive() for t in threads))
    for t in threads:
        t.join(5)
    return results


def test_members_tick_together_one_wakeup_per_tick_first_halves_first(tmp_path):
    clock, order = FakeClock(), []
    loops = [member_loop(tmp_path, clock, i, order)[0] for i in (1, 2, 3)]
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    results = fly_all(shared, loops, together=True)
    assert results == {0: "stop", 1: "stop", 2: "stop"}
    # every tick: all begins, then all setpoints, then all statuses and records
    per_tick = [order[n:n + 9] for n in range(0, len(order), 9)]
    assert len(per_tick) == 20
    for chunk in per_tick:
        assert [kind for kind, _ in chunk] == ["begin"] * 3 + ["finish"] * 3 + ["status"] * 3
    assert shared.wakeups == shared.ticks == 21  # 20 flown, the 21st finds them stopped
    assert all(len(lp.vehicle.sent) == 20 for lp in loops)
    assert all(lp.stats.overruns == 0 for lp in loops)


def test_second_halves_run_as_the_members_neighbours_complete(tmp_path):
    """Member 1's neighbours are late (in 5 ms), member 2's are in: member 2 sends first, and
    member 1 sends once its states are in, after sleeps of the shared loop only."""
    clock, order = FakeClock(), []
    late, v_late = member_loop(tmp_path, clock, 1, order, arrive=0.005)
    on_time, _ = member_loop(tmp_path, clock, 2, order)
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    fly_all(shared, [late, on_time], together=True)
    sends = [i for kind, i in order if kind == "finish"]
    assert sends[:4] == [2, 1, 2, 1]
    rows = late.records
    rows.close()
    head, *lines = (tmp_path / "agent-1.csv").read_text().splitlines()
    col = head.split(",").index("sent")
    sent_ms = [float(r.split(",")[col]) * 1e3 for r in lines]
    assert all(5.0 <= ms <= 7.0 for ms in sent_ms), sent_ms  # 5 ms + the sleeps' granularity
    assert len(v_late.sent) == 20


def test_late_joiner_and_early_leaver_fly_their_own_ticks(tmp_path):
    clock, order = FakeClock(), []
    early, v_early = member_loop(tmp_path, clock, 1, order, stop_after=5)
    late, v_late = member_loop(tmp_path, clock, 2, order, stop_after=30)
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    results = fly_all(shared, [early, late])
    assert results == {0: "stop", 1: "stop"}
    assert len(v_early.sent) == 5 and len(v_late.sent) == 30
    for loop, name in ((early, "agent-1.csv"), (late, "agent-2.csv")):
        loop.records.close()
        rows = (tmp_path / name).read_text().splitlines()[1:]
        ticks = [int(r.split(",")[1]) for r in rows]
        assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # no gap, no repeat


def test_a_member_whose_tick_raises_gets_the_error_and_the_others_fly_on(tmp_path):
    clock, order = FakeClock(), []
    bad, v_bad = member_loop(tmp_path, clock, 1, order)
    good, v_good = member_loop(tmp_path, clock, 2, order)
    calls = {"n": 0}
    real_send = v_bad.send_velocity

    def failing_send(*v):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("link gone")
        return real_send(*v)

    v_bad.send_velocity = failing_send
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    results = fly_all(shared, [bad, good])
    assert isinstance(results[0], OSError) and "link gone" in str(results[0])
    assert results[1] == "stop" and len(v_good.sent) == 20


def test_a_land_decision_ends_that_member_only(tmp_path):
    clock, order = FakeClock(), []
    lands, _ = member_loop(tmp_path, clock, 1, order)
    flies, v_flies = member_loop(tmp_path, clock, 2, order)
    lands.controller.land_requested = True
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    results = fly_all(shared, [lands, flies])
    assert results == {0: "land", 1: "stop"} and len(v_flies.sent) == 20


def test_a_member_of_another_rate_is_refused(tmp_path):
    clock = FakeClock()
    other, _ = member_loop(tmp_path, clock, 1, [], period=2 * P)
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock)
    with pytest.raises(AgentError, match="control period"):
        shared.fly(other)


def _settings(i: int, **changes):
    from tests.unit.agent.test_settings import _settings as example

    s = example()
    return dataclasses.replace(s, row=dataclasses.replace(s.row, id=i), **changes)


def test_check_pod_refuses_mixed_or_repeated_members():
    a = _settings(1)
    with pytest.raises(AgentError, match="no agent settings"):
        check_pod([])
    with pytest.raises(AgentError, match="repeat"):
        check_pod([a, a])
    with pytest.raises(AgentError, match="control_period"):
        check_pod([a, _settings(2, control_period=a.control_period * 2)])
    with pytest.raises(AgentError, match="swarm"):
        check_pod([a, _settings(3, swarm="other")])
    with pytest.raises(AgentError, match="clock_offset"):
        check_pod([a, _settings(3, clock_offset=0.5)])
    check_pod([a, _settings(2)])


class _FakeRuntime:
    """Stands in for AgentRuntime in run_pod: fails its first `fails` runs."""

    runs: dict[int, int] = {}

    def __init__(self, settings, fly, stop, fails: int) -> None:
        self.id, self.fails = settings.id, fails

    def run(self) -> int:
        n = _FakeRuntime.runs[self.id] = _FakeRuntime.runs.get(self.id, 0) + 1
        if n <= self.fails:
            raise RuntimeError(f"agent {self.id} crash {n}")
        return 0


@pytest.mark.parametrize("fails, code", [(0, 0), (2, 0), (3, 1)])
def test_run_pod_restarts_a_crashed_member_up_to_the_limit(monkeypatch, fails, code):
    import io

    import swarmctl.agent.runtime as runtime
    from swarmctl.agent.pod import run_pod
    from swarmctl.agent.settings import AGENT_RESTARTS

    _FakeRuntime.runs = {}
    monkeypatch.setattr(runtime, "prepare_process", lambda nice, log: None)
    monkeypatch.setattr(runtime, "install_stop_signals", lambda stops: None)
    monkeypatch.setattr(runtime, "new_runtime", lambda s, fly, stop: _FakeRuntime(
        s, fly, stop, fails if s.id == 1 else 0))
    out = io.StringIO()
    assert run_pod([_settings(1), _settings(2)], out=out) == code
    assert _FakeRuntime.runs == {1: min(fails, AGENT_RESTARTS) + 1, 2: 1}
    said = out.getvalue()
    assert said.count("starting it again to take over its vehicle") == min(fails,
                                                                           AGENT_RESTARTS)
    assert ("agents [1] failed" in said) == (code == 1)


def test_ready_members_send_in_the_order_their_newest_states_came_in(tmp_path):
    """Both members ready; member 2's newest neighbour state is older than member 1's: member
    2's setpoint goes first (its state-to-setpoint time is the longer one)."""
    clock, order = FakeClock(), []
    one, _ = member_loop(tmp_path, clock, 1, order, stop_after=3)
    two, _ = member_loop(tmp_path, clock, 2, order, stop_after=3)
    for loop, rx_ago in ((one, 0.001), (two, 0.004)):
        ns = loop.neighbours

        def fresh(t_min, timeout, give_up_before=float("-inf"), ns=ns, rx_ago=rx_ago):
            st = AgentState(2, 1, t_min + P / 2, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), 0)
            ns.slots[:] = [(st, clock.t - rx_ago, clock.t - rx_ago)] * len(ns.slots)
            return True

        ns.wait_fresh = fresh
    shared = SharedLoop(P, RealtimeLevels(round(1 / P), lambda _t: None), clock,
                        idle_wait=0.001)
    fly_all(shared, [one, two], together=True)
    sends = [i for kind, i in order if kind == "finish"]
    assert sends == [2, 1, 2, 1, 2, 1]
