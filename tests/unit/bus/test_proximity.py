"""The proximity store: cell arithmetic, coverage of the sensing radius, the moving
subscription, reception (own echo, foreign ids, malformed and future states, forgetting); with a
fake bus, then once through real Zenoh sessions (router + clients on loopback)."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.bus.codec import AgentState, encode_state
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.proximity import ProximityStore, block, cell_of

KEYS = SwarmKeys("px")


class FakeRing:
    def __init__(self, bus, key: str) -> None:
        self.bus, self.key, self.queue, self.closed = bus, key, [], False

    def take(self):
        return self.queue.pop(0) if self.queue and not self.closed else None

    def close(self) -> None:
        self.closed = True
        self.bus.closed.append(self.key)


class FakeBus:
    """Rings on `.../near/<cx>/<cy>/*` get every put on a key of that cell."""

    def __init__(self) -> None:
        self.rings: list[FakeRing] = []
        self.declared: list[str] = []
        self.closed: list[str] = []
        self.puts: list[str] = []

    def ring(self, key: str, depth: int) -> FakeRing:
        self.declared.append(key)
        ring = FakeRing(self, key)
        self.rings.append(ring)
        return ring

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append(key)
        for r in self.rings:
            prefix = r.key[:-1]
            if not r.closed and key.startswith(prefix) and "/" not in key[len(prefix):]:
                r.queue.append((key, payload))

    @property
    def live(self) -> set[str]:
        return {r.key for r in self.rings if not r.closed}


def payload(i: int, x: float, y: float, t: float = 100.0) -> bytes:
    return encode_state(AgentState(i, 1, t, (x, y, 5.0), (0.0, 0.0, 0.0), 1))


def test_cells_floor_towards_minus_infinity_and_blocks_are_3x3() -> None:
    assert cell_of(0.0, 0.0, 5.0) == (0, 0)
    assert cell_of(4.999, -0.001, 5.0) == (0, -1)
    assert cell_of(-5.0, -5.001, 5.0) == (-1, -2)
    b = block((2, -1))
    assert len(b) == 9 and len(set(b)) == 9 and b[4] == (2, -1)
    assert {c[0] for c in b} == {1, 2, 3} and {c[1] for c in b} == {-2, -1, 0}
    assert KEYS.near((-3, 2), 7) == "swarm/px/near/-3/2/7"
    assert KEYS.near_of("swarm/px/near/-3/2/7") == ((-3, 2), 7)
    assert KEYS.near_of("swarm/other/near/-3/2/7") is None
    assert KEYS.near_of("swarm/px/near/a/2/7") is None
    assert KEYS.near_cell((0, -1)) == "swarm/px/near/0/-1/*"


def test_cell_size_follows_the_radius_and_the_hysteresis() -> None:
    s = ProximityStore(KEYS, 1, radius=9.0, hysteresis=0.1)
    assert s.cell_size == pytest.approx(10.0)
    with pytest.raises(BusError, match="sensing radius"):
        ProximityStore(KEYS, 1, radius=0.0)
    with pytest.raises(BusError, match="hysteresis"):
        ProximityStore(KEYS, 1, radius=1.0, hysteresis=0.5)
    with pytest.raises(BusError, match="span"):
        ProximityStore(KEYS, 1, radius=1.0, span=3)
    assert ProximityStore(KEYS, 1, radius=9.5, span=2).cell_size == pytest.approx(5.0)
    assert len(block((0, 0), 2)) == 25


coord = st.floats(-200, 200, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=6),
       st.floats(0, 2 * math.pi), st.floats(0, 1), st.floats(1.0, 20.0), st.sampled_from([1, 2]))
def test_every_vehicle_within_the_radius_is_in_the_block(path, angle, frac, radius,
                                                         span) -> None:
    """Wherever the agent flew before (the hysteresis keeps an older cell), after moving to its
    current position the block holds the cell of every point within the sensing radius, for
    3 x 3 and 5 x 5 blocks."""
    store = ProximityStore(KEYS, 1, radius, span=span).attach(FakeBus())
    for x, y in path:
        store.move(x, y)
    x, y = path[-1]
    r = frac * radius
    other = cell_of(x + r * math.cos(angle), y + r * math.sin(angle), store.cell_size)
    assert other in block(store.cell, span)


def test_the_subscription_moves_with_hysteresis_three_rings_at_a_time() -> None:
    bus = FakeBus()
    store = ProximityStore(KEYS, 1, radius=9.0).attach(bus)  # 10 m cells, 1 m hysteresis
    assert store.move(5.0, 5.0) and store.cell == (0, 0) and len(bus.live) == 9
    assert not store.move(10.5, 5.0)  # just over the edge: within the hysteresis
    assert store.cell == (0, 0) and len(bus.declared) == 9
    assert store.move(11.5, 5.0) and store.cell == (1, 0)
    assert len(bus.declared) == 12 and len(bus.closed) == 3 and len(bus.live) == 9
    assert set(bus.closed) == {KEYS.near_cell((-1, b)) for b in (-1, 0, 1)}
    assert not store.move(9.5, 5.0)  # back over the edge: hysteresis again
    assert store.move(25.0, 35.0) and store.cell == (2, 3) and store.moves == 3
    assert bus.live == {KEYS.near_cell(c) for c in block((2, 3))}
    store.close()
    assert bus.live == set() and store.cell is None


def test_publication_ticks_are_shared_by_agents_with_the_same_wait() -> None:
    """Agents that became airborne on different ticks put on the same ticks from their second
    state on, q ticks apart (0.5 s at 20 Hz: every 10th tick of the shared clock)."""
    tick = 0.05
    ticks = {}
    for first in (3, 7, 12):
        store = ProximityStore(KEYS, 1, radius=9.0)
        ticks[first] = [n for n in range(first, 60) if store.due(n * tick + 1e-4, 0.5, tick)]
    assert ticks[3] == [3, 10, 20, 30, 40, 50] and ticks[7] == [7, 10, 20, 30, 40, 50]
    assert ticks[12] == [12, 20, 30, 40, 50]
    # a period just over a whole number of ticks rounds like "half a tick early"
    store = ProximityStore(KEYS, 1, radius=9.0)
    assert [n for n in range(0, 12) if store.due(n * 0.02, 0.05, 0.02)] == [0, 2, 4, 6, 8, 10]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 0.6), min_size=1, max_size=80), st.integers(0, 1000),
       st.sampled_from([0.02, 0.05, 1 / 30]))
def test_never_later_than_waiting_the_period_since_the_last_state(periods, start, tick) -> None:
    """Whatever the wait does from tick to tick (the nearest non-neighbour coming and going),
    the state is put no later than under the rule "period - half a tick since the last one"
    that the filter's radius and gap assume (docs/flight-safety.md)."""
    store = ProximityStore(KEYS, 1, radius=9.0)
    last = None
    for k, period in enumerate(periods):
        n = start + k
        t = n * tick
        plain = last is None or (n - last) * tick >= period - 0.5 * tick - 1e-9
        put = store.due(t, period, tick)
        assert put or not plain, (n, last, period)
        if put:
            last = n


def test_reception_keeps_the_newest_state_and_drops_what_is_not_one() -> None:
    bus = FakeBus()
    me = ProximityStore(KEYS, 1, radius=9.0).attach(bus)
    me.move(0.0, 0.0)
    other = ProximityStore(KEYS, 2, radius=9.0).attach(bus)
    other.publish(payload(2, 3.0, 4.0, t=100.0), (3.0, 4.0, 5.0))
    other.publish(payload(2, 3.5, 4.0, t=100.1), (3.5, 4.0, 5.0))
    me.publish(payload(1, 0.0, 0.0), (0.0, 0.0, 5.0))  # its own echo: skipped, not a drop
    got = me.sense((0.0, 0.0, 5.0), now=100.2)
    assert [(s.id, s.position[0]) for s in got] == [(2, 3.5)]
    assert me.received == 2 and me.drops.total == 0 and bus.puts[0] == "swarm/px/near/0/0/2"
    # a state of agent 3 on agent 4's key, garbage, a state from 5 s in the future
    bus.put(KEYS.near((0, 0), 4), payload(3, 1.0, 1.0))
    bus.put(KEYS.near((0, 0), 5), b"\x00junk")
    bus.put(KEYS.near((0, 0), 6), payload(6, 1.0, 1.0, t=105.3))
    got = me.sense(None, now=100.3)
    assert [s.id for s in got] == [2] and me.drops.total == 3
    assert any("agent 3 on the key" in r for r in me.drops.reasons)
    assert any("future" in r for r in me.drops.reasons)
    # an older state (out of order) does not replace the newest
    bus.put(KEYS.near((0, 0), 2), payload(2, 9.0, 9.0, t=99.0))
    assert me.sense(None, now=100.4)[0].position[0] == 3.5
    # not heard for forget_after: forgotten
    assert me.sense(None, now=100.1 + me.forget_after + 0.01) == []


def test_vehicles_outside_the_block_are_not_heard() -> None:
    bus = FakeBus()
    me = ProximityStore(KEYS, 1, radius=9.0).attach(bus)
    me.move(0.0, 0.0)  # block: x, y in [-10, 20)
    far = ProximityStore(KEYS, 2, radius=9.0).attach(bus)
    far.publish(payload(2, 25.0, 0.0), (25.0, 0.0, 5.0))
    assert me.sense(None, now=100.0) == []
    me.move(12.0, 0.0)  # flew east: the block now reaches x < 30
    far.publish(payload(2, 25.0, 0.0, t=100.1), (25.0, 0.0, 5.0))
    assert [s.id for s in me.sense(None, now=100.2)] == [2]


@pytest.mark.timeout(60)
def test_through_zenoh_a_router_and_client_sessions() -> None:
    """The same through the bus port: agents' proximity sessions are clients of the router."""
    from swarmctl.bus.config import BusConfig
    from swarmctl.bus.session import open_bus
    from tests.helpers import free_tcp_port

    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = BusConfig(mode="client", connect=(hub,))
    with open_bus(BusConfig(mode="router", listen=(hub,)), check=False), \
            open_bus(client) as a, open_bus(client) as b:
        me = ProximityStore(KEYS, 1, radius=9.0).attach(a)
        you = ProximityStore(KEYS, 2, radius=9.0).attach(b)
        me.move(0.0, 0.0)

        def heard(x: float, t: float) -> list[int]:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                you.publish(payload(2, x, 0.0, t=t), (x, 0.0, 5.0))
                me.publish(payload(1, 0.0, 0.0, t=t), (0.0, 0.0, 5.0))
                time.sleep(0.05)
                got = [s.id for s in me.sense(None, now=t) if s.t == t]
                if got:
                    return got
            return []

        assert heard(4.0, 200.0) == [2]  # 4 m away: heard, and the own echo is not
        me.move(-30.0, 0.0)  # 34 m away: the block moved off
        time.sleep(0.3)
        me.poll(300.0)
        you.publish(payload(2, 4.0, 0.0, t=300.0), (4.0, 0.0, 5.0))
        time.sleep(0.5)
        assert [s for s in me.sense(None, now=300.0) if s.t == 300.0] == []
        assert me.drops.total == 0


def test_a_5x5_block_moves_five_rings_at_a_time() -> None:
    bus = FakeBus()
    store = ProximityStore(KEYS, 1, radius=9.5, span=2).attach(bus)  # 5 m cells, 0.5 m hysteresis
    assert store.move(2.5, 2.5) and store.cell == (0, 0) and len(bus.live) == 25
    assert not store.move(5.4, 2.5)  # within the hysteresis
    assert store.move(5.6, 2.5) and store.cell == (1, 0)
    assert len(bus.declared) == 30 and len(bus.closed) == 5 and len(bus.live) == 25
    assert set(bus.closed) == {KEYS.near_cell((-2, b)) for b in range(-2, 3)}
