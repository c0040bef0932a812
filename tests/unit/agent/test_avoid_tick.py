"""Collision avoidance inside the tick step: the filter on the formation command, with graph
neighbours and other sensed vehicles, lead points, shares, counters, the stall report; and the
loop feeding the proximity store's vehicles into the step. Fakes only."""

from __future__ import annotations

import math

import pytest

from swarmctl.agent.tick import AIRBORNE, AVOID_ON, AVOIDING, Avoid, Controller, TickInput
from swarmctl.avoidance import Barrier
from swarmctl.bus.codec import AgentState
from swarmctl.control import AgentRow, Limits
from tests.unit.agent.test_loop import P, make_loop, rows

D, GAMMA, VMAX = 1.0, 4.0, 3.0
AHEAD = (20.0, 0.0, 5.0)  # neighbour 3, far east: with 2 it pulls agent 1 east


def controller(lead: float = 0.0, report_after: float = 3.0, avoid: bool = True,
               h: float = 1.0, **kw) -> Controller:
    """Agent 1 with neighbours 2 and 3 (weights 1): the law pulls it towards them."""
    row = AgentRow(1, 1.0, (2, 3), (1.0, 1.0), tuple((0.0, 0.0) for _ in range(6)))
    av = Avoid(Barrier(D, GAMMA, VMAX), lead=lead, report_after=report_after,
               near_period=0.5) if avoid else None
    return Controller(row, h, 2, P, 0.5, Limits(max_speed=VMAX, altitude=5.0), avoid=av, **kw)


def state(i: int, p, t: float = 10.0, v=(0.0, 0.0, 0.0), flags: int = AIRBORNE | AVOID_ON):
    return AgentState(i, 1, t, tuple(p), tuple(v), flags)


def slot(i: int, p, t: float = 10.0, **kw):
    return (state(i, p, t, **kw), t, t)


def tick(ctl: Controller, nb2, nb3=AHEAD, nearby=(), own=(0.0, 0.0, 5.0), v=(0.0, 0.0, 0.0),
         t: float = 10.0, k: int = 200):
    n2 = nb2 if isinstance(nb2, tuple) and len(nb2) == 3 and isinstance(nb2[0], AgentState) \
        else slot(2, nb2, t)
    return ctl.step(TickInput(t, k, t, own, t, [n2, slot(3, nb3, t)], v, list(nearby)))


def budget(d: float, share: float = 0.5) -> float:
    return share * GAMMA * (d * d - D * D) / (2 * d)


def test_far_vehicles_leave_the_command_untouched() -> None:
    on, off = controller(), controller(avoid=False)
    a, b = tick(on, (6.0, 0.0, 5.0), (0.0, 6.0, 5.0)), tick(off, (6.0, 0.0, 5.0), (0.0, 6.0, 5.0))
    assert a.v == pytest.approx(b.v, abs=1e-12) and not a.avoided and on.avoid_ticks == 0
    assert a.flags & AVOID_ON and not a.flags & AVOIDING and not b.flags & AVOID_ON
    assert a.nearest == pytest.approx(6.0) and b.nearest == math.inf


def test_a_neighbour_ahead_bounds_the_approach_speed_by_its_share() -> None:
    ctl = controller(h=5.0)  # pulled east (speed limit) towards neighbour 2, 1.5 m ahead
    d = tick(ctl, (1.5, 0.0, 5.0))
    assert d.avoided and d.flags & AVOIDING and ctl.avoid_ticks == 1
    assert d.v[0] == pytest.approx(budget(1.5), rel=1e-6)  # half the pair's budget
    assert abs(d.v[1]) < 1e-9 and d.nearest == pytest.approx(1.5)
    # a vehicle that does not filter (no AVOID_ON) leaves this agent the whole constraint
    ctl = controller(h=5.0)
    d = tick(ctl, slot(2, (1.5, 0.0, 5.0), flags=AIRBORNE))
    assert d.v[0] == pytest.approx(budget(1.5, share=1.0), rel=1e-6)


def test_other_sensed_vehicles_count_and_grounded_ones_do_not() -> None:
    ctl = controller(h=5.0)  # neighbours far ahead; a non-neighbour (7) 1.2 m on the way
    ahead = state(7, (1.2, 0.0, 5.0))
    free = tick(controller(h=5.0), AHEAD)
    d = tick(ctl, AHEAD, nearby=[ahead])
    assert free.v[:2] == pytest.approx((VMAX, 0.0)) and d.avoided
    assert d.v[0] == pytest.approx(budget(1.2), rel=1e-6) and d.nearest == pytest.approx(1.2)
    # a non-neighbour within the relevant distance: own proximity states every tick; farther,
    # as rarely as the two could close to it, at most every near_period
    assert ctl.near_gap == pytest.approx(1.2) and ctl.avoid.publish_period(ctl.near_gap) == 0
    rel = ctl.avoid.barrier.relevant_distance()
    assert ctl.avoid.publish_period(rel + 0.6) == pytest.approx(0.1 - 0.02)
    assert ctl.avoid.publish_period(50.0) == 0.5
    landed = state(7, (1.2, 0.0, 0.0), flags=0)  # on the ground: not an obstacle
    d = tick(controller(h=5.0), AHEAD, nearby=[landed])
    assert d.v == free.v and not d.avoided
    # the agent itself and a graph neighbour's (older) proximity state are not counted twice
    me, stale_2 = state(1, (0.3, 0.0, 5.0)), state(2, (1.0, 0.0, 5.0), t=9.0)
    d = tick(controller(h=5.0), AHEAD, nearby=[me, stale_2])
    assert d.v == free.v


def test_lead_points_brake_earlier_when_closing_fast() -> None:
    """Own velocity 2 m/s towards a vehicle 2.5 m ahead: its lead point (lag 0.3 s) is 1.9 m
    from the obstacle, so the budget is that of 1.9 m, not 2.5 m."""
    slow = tick(controller(h=5.0), (2.5, 0.0, 5.0))
    fast = tick(controller(h=5.0, lead=0.3), (2.5, 0.0, 5.0), v=(2.0, 0.0, 0.0))
    assert slow.v[0] == pytest.approx(budget(2.5), rel=1e-6)
    assert fast.v[0] == pytest.approx(budget(2.5 - 0.6), rel=1e-6)
    # another vehicle's state is extrapolated by its age: 0.2 s old at 1 m/s towards us
    ctl = controller(h=5.0)
    d = ctl.step(TickInput(10.0, 200, 10.2, (0.0, 0.0, 5.0), 10.2,
                           [slot(2, (2.7, 0.0, 5.0), v=(-1.0, 0.0, 0.0)),
                            slot(3, AHEAD, 10.2)]))
    assert d.v[0] == pytest.approx(budget(2.5), rel=1e-6)


def test_hold_still_backs_away_from_a_vehicle_inside_d_safe() -> None:
    ctl = controller()
    ctl.hold_override = True  # the GCS asked for hold: zero formation command
    d = tick(ctl, (0.8, 0.0, 5.0))  # closer than d_safe
    assert d.hold and d.avoided and d.v[0] < 0.0  # it moves away


def test_a_long_stop_is_reported_once_and_its_end_too() -> None:
    ctl = controller(h=5.0, report_after=1.0)
    events = []
    for k in range(60):  # 3 s at 20 Hz, neighbour 2 parked right at d_safe on the way
        d = tick(ctl, (1.0 + 1e-6, 0.0, 5.0), t=10.0 + k * P, k=200 + k)
        events += d.events
    said = [e for e in events if "held this agent (almost) still" in e]
    assert len(said) == 1 and "vehicle(s) [2]" in said[0] and ctl.avoid_stalls == 1
    assert ctl.avoid_stopped_for > 2.5
    d = tick(ctl, (6.0, 0.0, 5.0), t=13.0, k=260)  # the way is free again
    assert any("no longer holds" in e for e in d.events) and ctl.avoid_stopped_for == 0.0


def test_the_loop_feeds_the_proximity_store_and_records_the_filter(tmp_path) -> None:
    class Store:
        published, received = 4, 7

        def __init__(self) -> None:
            self.seen = []

        def sense(self, position, now):
            self.seen.append(position)
            return [state(9, (0.9, 0.0, 5.0), t=now)]  # 0.9 m east: inside d_safe

    ctl = controller()
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path, ctl=ctl,
                                                                 stop_after=5)
    loop.proximity = store = Store()
    loop.run()
    table = rows(records, tmp_path)
    assert len(store.seen) == 5 and table[0]["avoid"] == "1"
    assert float(table[0]["vx_cmd"]) < 0  # pushed west, away from vehicle 9 (0.9 m east)
    assert float(table[0]["nearest"]) == pytest.approx(0.9, abs=1e-3)
    assert ctl.avoid_ticks == sum(int(r["avoid"]) for r in table) >= 1
    assert (table[-1]["near_pub"], table[-1]["near_rx"]) == ("4", "7")


def test_sliding_past_a_vehicle_keeps_the_current_separation_too() -> None:
    """Moving north at 3 m/s past a vehicle 1.05 m east: the own lead point (lag 0.3 s) is
    0.9 m ahead, 1.38 m from it, but the vehicles are 1.05 m apart now: the filter keeps the
    smaller separation, so the pull east is bounded by the budget of 1.05 m."""
    d = tick(controller(h=5.0, lead=0.3), (1.05, 0.0, 5.0), v=(0.0, 3.0, 0.0))
    assert d.avoided and d.v[0] == pytest.approx(budget(1.05), rel=1e-6)
