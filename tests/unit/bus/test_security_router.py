"""The launcher's topology with real Zenoh sessions on loopback (user/password):
`Topology.router_mesh`: the swarm's router process (identity `router`) accepts everyone and
relays; the GCS and the operator are its clients; agents 3, 4, 5 are peers linked to it and,
directly, along the formation's edges 3-5 and 4-5 (as `swarmctl run` lays them out).

A forbidden put is always followed by an allowed "canary" on the same link: once the canary
arrives, the forbidden one would have too (one link delivers in order).
"""

from __future__ import annotations

import dataclasses
import time

import pytest

from swarmctl.bus.credentials import create_run_credentials
from swarmctl.bus.errors import BusError, SecurityError
from swarmctl.bus.policy import Policy, Topology, zenoh_acl
from swarmctl.bus.security import SessionSecurity
from tests.helpers import free_tcp_port
from tests.unit.bus.secure_sessions import Inbox, deliver, open_as, replies

pytestmark = pytest.mark.timeout(120)
NAME = "rsec"
ROOT = f"swarm/{NAME}"


def foreign(sec: SessionSecurity, **changes) -> SessionSecurity:
    """Another session holding ``sec``'s password, with its own Zenoh id."""
    return dataclasses.replace(sec, credentials=dataclasses.replace(
        sec.credentials, **{"zid": None, **changes}))


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    d = tmp_path_factory.mktemp("security") / "zenoh"
    policy = Policy.for_swarm(NAME, [3, 4, 5], {3: [5], 4: [5], 5: [3, 4]})
    files = create_run_credentials(d, policy, Topology.router_mesh(policy))
    sec = {ident: SessionSecurity.load(ident, path) for ident, path in files.items()}
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    ep = {i: f"tcp/127.0.0.1:{free_tcp_port()}" for i in (3, 4, 5)}
    opened = []

    def keep(s):
        opened.append(s)
        return s

    keep(open_as("router", sec["router"], listen=[hub]))
    gcs = keep(open_as("client", sec["gcs"], connect=[hub]))
    queryables = [gcs.declare_queryable(f"{ROOT}/gcs/request",
                                        lambda q: q.reply(f"{ROOT}/gcs/request", b"gcs-ok")),
                  gcs.declare_queryable(f"{ROOT}/mode",
                                        lambda q: q.reply(f"{ROOT}/mode", b"mode-now"))]
    agents = {3: keep(open_as("peer", sec["agent-3"], listen=[ep[3]], connect=[hub])),
              4: keep(open_as("peer", sec["agent-4"], listen=[ep[4]], connect=[hub]))}
    agents[5] = keep(open_as("peer", sec["agent-5"], listen=[ep[5]],
                             connect=[hub, ep[3], ep[4]]))
    deadline = time.monotonic() + 10
    while len(list(agents[5].info.peers_zid())) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(list(agents[5].info.peers_zid())) == 2, "agent 5 did not link to 3 and 4"
    yield dict(sec=sec, files=files, hub=hub, ep=ep, gcs=gcs, agents=agents, dir=d)
    for q in queryables:
        q.undeclare()
    for s in reversed(opened):
        s.close()


def test_the_router_mesh_topology() -> None:
    policy = Policy.for_swarm(NAME, [1, 2, 3], {1: [2, 3], 2: [1], 3: [1]})
    top = Topology.router_mesh(policy)
    assert top.accepts["router"] == {"gcs", "operator", "agent-1", "agent-2", "agent-3"}
    assert top.accepts["agent-1"] == {"agent-2", "agent-3"} and top.accepts["agent-3"] == set()
    assert top.connects_to("agent-3") == {"router", "agent-1"}
    assert "gcs" not in top.accepts  # a client: it is checked by the router
    assert zenoh_acl(policy, top, "gcs") is None
    clients = Topology.router_mesh(policy, mesh=False)
    assert set(clients.accepts) == {"router"}
    with pytest.raises(BusError, match="neighbour lists"):
        Topology.router_mesh(Policy.for_swarm(NAME, [1, 2]))


def test_the_gcs_mode_and_commands_reach_the_agents_through_the_router(swarm) -> None:
    inbox = Inbox(swarm["agents"][3], f"{ROOT}/mode", f"{ROOT}/cmd", f"{ROOT}/agent/3/cmd")
    try:
        assert deliver(swarm["gcs"], f"{ROOT}/mode", b"gcs-mode", inbox)
        assert deliver(swarm["gcs"], f"{ROOT}/cmd", b"gcs-land", inbox)
        assert deliver(swarm["gcs"], f"{ROOT}/agent/3/cmd", b"gcs-land-3", inbox)
    finally:
        inbox.close()


def test_agents_ask_the_gcs_for_the_mode_and_the_operator_asks_for_requests(swarm) -> None:
    assert replies(swarm["agents"][3], f"{ROOT}/mode", timeout=3.0) == [b"mode-now"]
    op = open_as("client", swarm["sec"]["operator"], connect=[swarm["hub"]])
    try:
        assert replies(op, f"{ROOT}/gcs/request", timeout=3.0) == [b"gcs-ok"]
        assert replies(swarm["agents"][4], f"{ROOT}/gcs/request") == []
    finally:
        op.close()


def test_the_gcs_hears_poses_and_states_through_the_router(swarm) -> None:
    inbox = Inbox(swarm["gcs"], f"{ROOT}/agent/*/pose", f"{ROOT}/agent/*/state")
    try:
        assert deliver(swarm["agents"][4], f"{ROOT}/agent/4/pose", b"4-pose", inbox)
    finally:
        inbox.close()


def test_neither_operator_nor_agent_may_command_through_the_router(swarm) -> None:
    at3 = Inbox(swarm["agents"][3], f"{ROOT}/mode", f"{ROOT}/cmd", f"{ROOT}/agent/5/state")
    at_gcs = Inbox(swarm["gcs"], f"{ROOT}/**")
    op = open_as("client", swarm["sec"]["operator"], connect=[swarm["hub"]])
    a4 = open_as("client", foreign(swarm["sec"]["agent-4"]), connect=[swarm["hub"]])
    try:
        for who, tag in ((op, b"op"), (a4, b"a4")):
            who.put(f"{ROOT}/mode", tag + b"-mode")
            who.put(f"{ROOT}/cmd", tag + b"-land")
            who.put(f"{ROOT}/agent/5/state", tag + b"-fake5")
        assert replies(op, f"{ROOT}/gcs/request", timeout=3.0) == [b"gcs-ok"]  # op's canary
        assert deliver(a4, f"{ROOT}/agent/4/status", b"a4-canary", at_gcs)
        # a canary of the GCS's own on the router's link to agent 3 (the forbidden puts went
        # that way first)
        assert deliver(swarm["gcs"], f"{ROOT}/cmd", b"gcs-canary", at3)
        bad = {t + s for t in (b"op", b"a4") for s in (b"-mode", b"-land", b"-fake5")}
        assert not bad & (at3.payloads() | at_gcs.payloads())
    finally:
        a4.close()
        op.close()
        at3.close()
        at_gcs.close()


def test_neighbour_states_go_directly_and_are_checked_there(swarm) -> None:
    a3, a5 = swarm["agents"][3], swarm["agents"][5]
    at3 = Inbox(a3, f"{ROOT}/mode", f"{ROOT}/agent/5/state", f"{ROOT}/agent/4/state")
    try:
        assert deliver(a5, f"{ROOT}/agent/5/state", b"5-own", at3)
        a5.put(f"{ROOT}/mode", b"5-mode")
        a5.put(f"{ROOT}/agent/4/state", b"5-fake4")
        a5.put(f"{ROOT}/agent/5/state", b"5-canary")
        assert at3.wait_for(b"5-canary")
        assert not {b"5-mode", b"5-fake4"} & at3.payloads()
    finally:
        at3.close()


def test_no_session_without_credentials_and_no_foreign_link_to_an_agent(swarm) -> None:
    with pytest.raises(SecurityError, match="no credentials"):
        open_as("client", None, connect=[swarm["hub"]], timeout=1.0)
    with pytest.raises(SecurityError, match="identity 'operator'"):
        open_as("client", foreign(swarm["sec"]["operator"]), connect=[swarm["ep"][3]],
                timeout=1.0)


def test_the_tools_refuse_clearly_without_the_operators_file(swarm) -> None:
    """`swarmctl status/mode/land --connect EP --swarm NAME` on a secured swarm: without
    --credentials the refusal says which file to pass; with it the client opens."""
    import argparse

    from swarmctl.commands._target import open_client

    args = argparse.Namespace(run=None, connect=swarm["hub"], swarm=NAME, credentials=None,
                              timeout=1.0)
    with pytest.raises(SecurityError, match=r"no credentials.*--credentials FILE"):
        open_client(args)
    args.credentials = str(swarm["files"]["operator"])
    client = open_client(args)
    try:
        assert client.secured and not client.may_command
        assert client.broadcast_land() is False  # the operator never commands the agents
    finally:
        client.close()
    args.credentials = str(swarm["files"]["agent-3"])
    with pytest.raises(SecurityError, match="not 'operator'"):
        open_client(args)
