"""Sessions on loopback: hub + gossiping peers deliver; unreachable endpoints fail loudly."""

from __future__ import annotations

import json
import threading
import time

import pytest

from swarmctl.bus.codec import AgentState, encode
from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.neighbours import subscribe_neighbours
from swarmctl.bus.presence import AgentPresence
from swarmctl.bus.session import open_bus
from tests.helpers import free_tcp_port


def test_peers_with_a_hub_form_a_mesh_and_see_presence() -> None:
    hub_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = BusConfig(mode="peer", listen=(hub_ep,))
    peer = BusConfig(mode="peer", connect=(hub_ep,))
    keys = SwarmKeys("unit")
    with open_bus(hub), open_bus(peer) as a, open_bus(peer) as b:
        token = a.token(keys.alive_agent(7))
        presence = AgentPresence(b, keys)
        ns = subscribe_neighbours(b, keys, [7])
        try:
            assert presence.wait_for([7], 10) == frozenset()
            deadline = time.monotonic() + 10
            while (ns.slots[0] is None or not ns.drops.total) and time.monotonic() < deadline:
                a.put(keys.state(7), encode(AgentState(7, 1, time.time(), (1, 2, 3), (0, 0, 0))))
                a.put(keys.state(7), b"\x00junk")
                time.sleep(0.05)
            assert ns.slots[0] is not None and ns.slots[0][0].position == (1.0, 2.0, 3.0)
            assert ns.drops.total >= 1
            token.close()
            deadline = time.monotonic() + 10
            while 7 in presence.alive and time.monotonic() < deadline:
                time.sleep(0.05)
            assert 7 not in presence.alive
        finally:
            presence.close()


def test_peer_with_unreachable_endpoint_raises() -> None:
    cfg = BusConfig(mode="peer", connect=(f"tcp/127.0.0.1:{free_tcp_port()}",), connect_timeout=0.5)
    with pytest.raises(BusError, match="no Zenoh router or peer reachable"):
        with open_bus(cfg):
            pass


def test_client_without_router_raises() -> None:
    cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{free_tcp_port()}",),
                    connect_timeout=0.5)
    with pytest.raises(BusError):
        with open_bus(cfg):
            pass


@pytest.mark.parametrize("raw, match", [
    ({"mode": "mesh"}, "bus.mode: unknown value 'mesh'; use one of: peer, client, router"),
    ({"mode": "client"}, "bus.connect: mode 'client' needs the router's endpoint"),
    ({"connect": ["127.0.0.1:7447"]}, r"bus.connect\[0\]: .* is not a Zenoh locator; write e.g."),
    ({"listen": 7447}, r"bus.listen\[0\]: expected text, got int 7447; .*endpoints"),
    ({"conect": []}, "bus.conect: unknown field; did you mean `connect`"),
    ({"connect_timeout": 0}, r"bus.connect_timeout: must be > 0, got 0"),
])
def test_bad_bus_configs_name_the_field(raw, match) -> None:
    with pytest.raises(BusError, match=match):
        BusConfig.from_dict(raw)


def test_bus_config_round_trip_and_default_listen() -> None:
    cfg = BusConfig.from_dict({"mode": "peer", "connect": "tcp/127.0.0.1:1"})
    assert cfg.listen_endpoints == ("tcp/127.0.0.1:0",)
    assert BusConfig.from_dict(cfg.to_dict()) == BusConfig(
        "peer", ("tcp/127.0.0.1:1",), ("tcp/127.0.0.1:0",))


def test_router_and_clients_deliver_and_gcs_presence() -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = SwarmKeys("unit")
    client = BusConfig(mode="client", connect=(ep,))
    with open_bus(BusConfig(mode="router", listen=(ep,))), open_bus(client) as gcs, \
            open_bus(client) as agent:
        assert client.listen_endpoints == ()
        assert not agent.present(keys.alive_gcs, timeout=0.3)
        token = gcs.token(keys.alive_gcs)
        ns = subscribe_neighbours(agent, keys, [3])
        try:
            deadline = time.monotonic() + 10
            while ns.slots[0] is None and time.monotonic() < deadline:
                gcs.put(keys.state(3), encode(AgentState(3, 1, time.time(), (0, 0, 1), (0, 0, 0))))
                time.sleep(0.05)
            assert ns.slots[0] is not None
            assert agent.present(keys.alive_gcs, timeout=2.0)
        finally:
            token.close()


def test_polled_neighbours_fill_only_when_drained_and_wait_fresh_polls() -> None:
    hub_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = SwarmKeys("unit")
    with open_bus(BusConfig(mode="peer", listen=(hub_ep,))) as a, \
            open_bus(BusConfig(mode="peer", connect=(hub_ep,))) as b:
        ns = subscribe_neighbours(b, keys, [4, 9], polled=True)
        try:
            t = time.time()

            def send(seq: int, t_sample: float, x: float) -> None:
                a.put(keys.state(4), encode(AgentState(4, seq, t_sample, (x, 0, 0), (0, 0, 0))))
                a.put(keys.state(9), b"\x00junk")
                a.put(keys.state(9), encode(AgentState(9, seq, t_sample, (0, 9, 0), (0, 0, 0))))

            send(1, t, 1.0)
            time.sleep(0.2)
            assert ns.slots == [None, None]  # no callback fills the slots: only a drain does
            deadline = time.monotonic() + 10
            while not ns.all_fresh(t) and time.monotonic() < deadline:
                ns.poll()
                if not ns.all_fresh(t):
                    send(1, t, 1.0)
                    time.sleep(0.05)
            assert ns.slots[0][0].position == (1.0, 0.0, 0.0)
            assert ns.slots[1][0].position == (0.0, 9.0, 0.0)
            assert ns.drops.total >= 1
            # a state sampled later arrives while wait_fresh sleeps: it is found by polling
            later = t + 1.0
            polls_before = ns.polls
            timer = threading.Timer(0.05, send, (2, later, 2.0))
            timer.start()
            assert ns.wait_fresh(later, 5.0)
            timer.join()
            assert ns.slots[0][0].position == (2.0, 0.0, 0.0) and ns.polls > polls_before
            # nothing sampled later yet: a bounded wait returns False after about its timeout
            start = time.monotonic()
            assert not ns.wait_fresh(later + 1.0, 0.05)
            assert 0.04 <= time.monotonic() - start < 1.0
        finally:
            pass


def test_lowlatency_peers_deliver_to_each_other_and_to_an_ordinary_router() -> None:
    router_ep, peer_ep = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    keys = SwarmKeys("unit")
    fast = dict(mode="peer", gossip=False, lowlatency=True)
    assert BusConfig.from_dict(BusConfig(**fast).to_dict()) == BusConfig(**fast)
    with pytest.raises(BusError, match=r"bus.lowlatency: expected true or false, got the text"):
        BusConfig.from_dict({"lowlatency": "yes"})
    # the field reaches Zenoh's config (it once did not: the transport stayed ordinary)
    setting = lambda cfg, key: json.loads(cfg.zenoh_config().get_json(key))
    assert setting(BusConfig(**fast), "transport/unicast/lowlatency") is True
    assert setting(BusConfig(**fast), "transport/unicast/qos/enabled") is False
    assert setting(BusConfig(mode="peer"), "transport/unicast/lowlatency") is False
    with open_bus(BusConfig(mode="router", listen=(router_ep,))) as router, \
            open_bus(BusConfig(listen=(peer_ep,), connect=(router_ep,), **fast)) as a, \
            open_bus(BusConfig(listen=(), connect=(router_ep, peer_ep), **fast)) as b:
        at_b = subscribe_neighbours(b, keys, [1], polled=True)
        at_router = subscribe_neighbours(router, keys, [1], polled=True)
        at_a = subscribe_neighbours(a, keys, [2], polled=True)  # the other way: router -> peer
        try:
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not (
                    at_b.slots[0] and at_router.slots[0] and at_a.slots[0]):
                a.put(keys.state(1), encode(AgentState(1, 1, time.time(), (1, 2, 3), (0, 0, 0))))
                router.put(keys.state(2), encode(AgentState(2, 1, time.time(), (4, 5, 6),
                                                            (0, 0, 0))))
                time.sleep(0.05)
                for ns in (at_a, at_b, at_router):
                    ns.poll()
            assert at_b.slots[0] is not None and at_router.slots[0] is not None
            assert at_a.slots[0] is not None
            assert at_b.slots[0][0].position == (1.0, 2.0, 3.0)
            assert at_a.slots[0][0].position == (4.0, 5.0, 6.0)
        finally:
            pass



class _Ring:
    """A stand-in ring subscriber: its state for a tick arrives after `every` empty drains."""

    def __init__(self, nid: int) -> None:
        self.nid, self.every = nid, 1
        self.next_tick(0.0)

    def next_tick(self, t: float) -> None:
        self.t, self.empty, self.given = t, 0, False

    def take(self):
        if self.given or self.empty < self.every:
            self.empty += 1
            return None
        self.given = True
        return "key", encode(AgentState(self.nid, 1, self.t, (0, 0, 0), (0, 0, 0)))


def test_first_look_delay_shrinks_while_early_looks_rarely_miss() -> None:
    from swarmctl.bus.neighbours import NeighbourStates

    ns = NeighbourStates([5])
    ring = _Ring(5)
    ns.add_ring(0, ring)
    ns.expect = 0.004

    def ticks(first: int, last: int) -> None:
        for tick in range(first, last + 1):
            ring.next_tick(float(tick))
            assert ns.wait_fresh(float(tick), 1.0)

    ring.every = 1  # there at the first look after the sleep: look earlier and earlier
    ticks(1, 10)
    assert ns.expect == pytest.approx(0.004 * 0.9 ** 10) and ns.misses == 0.0
    ring.every = 3  # the first look after the sleep misses: the delay grows again
    before = ns.expect
    ticks(11, 30)
    assert ns.expect > before and ns.misses > 0.3
    ring.every = 1  # first looks succeed again, but misses were frequent: no shrinking yet
    held = ns.expect
    ticks(31, 33)
    assert ns.expect == held

