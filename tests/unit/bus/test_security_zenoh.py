"""Authentication and access control with real Zenoh sessions on loopback (user/password).

A GCS router (the hub) with the run's credentials and the policy's ACL; agents 3, 4, 5 as peers
of the neighbour mesh (3-5 and 4-5 linked directly); the operator as a client. A forbidden put
is always followed by an allowed "canary" on the same link: once the canary arrives, the
forbidden one would have too (one link delivers in order).
"""

from __future__ import annotations

import dataclasses
import json
import time

import pytest

from swarmctl.bus.credentials import create_run_credentials
from swarmctl.bus.errors import SecurityError
from swarmctl.bus.policy import Policy, Topology
from swarmctl.bus.security import SessionSecurity
from tests.helpers import free_tcp_port
from tests.unit.bus.secure_sessions import Inbox, deliver, open_as, replies

pytestmark = pytest.mark.timeout(120)
NAME = "sec"
ROOT = f"swarm/{NAME}"


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    d = tmp_path_factory.mktemp("security") / "zenoh"
    policy = Policy.for_swarm(NAME, [3, 4, 5], {3: [5], 4: [5], 5: [3, 4]})
    files = create_run_credentials(d, policy, Topology.neighbour_mesh(policy))
    sec = {ident: SessionSecurity.load(ident, path) for ident, path in files.items()}
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    ep = {i: f"tcp/127.0.0.1:{free_tcp_port()}" for i in (3, 4, 5)}
    opened = []

    def keep(s):
        opened.append(s)
        return s

    gcs = keep(open_as("router", sec["gcs"], listen=[hub]))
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


def foreign(sec: SessionSecurity, **changes) -> SessionSecurity:
    """Another session holding ``sec``'s password: with its own Zenoh id (the run's id of the
    identity is taken by its process; Zenoh refuses a second session with it)."""
    return dataclasses.replace(sec, credentials=dataclasses.replace(
        sec.credentials, **{"zid": None, **changes}))


def _timed_refusal(fn) -> tuple[float, str]:
    t0 = time.monotonic()
    with pytest.raises(SecurityError) as err:
        fn()
    return time.monotonic() - t0, str(err.value)


def test_a_client_without_credentials_is_refused_at_open_quickly(swarm) -> None:
    elapsed, msg = _timed_refusal(lambda: open_as(
        "client", None, connect=[swarm["hub"]], hint=str(swarm["files"]["operator"])))
    assert elapsed < 2.0
    assert "no credentials" in msg and str(swarm["files"]["operator"]) in msg


def test_a_wrong_password_is_refused_quickly_naming_identity_and_file(swarm) -> None:
    op = swarm["sec"]["operator"]
    wrong = foreign(op, password="not-the-password-0123456789")
    elapsed, msg = _timed_refusal(lambda: open_as("client", wrong, connect=[swarm["hub"]]))
    assert elapsed < 2.0
    assert "identity 'operator'" in msg and str(op.credentials.path) in msg
    assert "refused the handshake" in msg and "fix:" in msg


def test_a_peer_with_a_wrong_password_is_refused_within_its_connect_timeout(swarm) -> None:
    wrong = foreign(swarm["sec"]["agent-3"], password="not-the-password-0123456789")
    elapsed, msg = _timed_refusal(lambda: open_as(
        "peer", wrong, listen=["tcp/127.0.0.1:0"], connect=[swarm["hub"]], timeout=1.0))
    assert elapsed < 3.0 and "identity 'agent-3'" in msg


def test_nothing_listening_is_told_apart_from_a_refusal(swarm) -> None:
    _, msg = _timed_refusal(lambda: open_as(
        "client", swarm["sec"]["operator"], connect=[f"tcp/127.0.0.1:{free_tcp_port()}"]))
    assert "nothing accepts connections" in msg


def test_agent3_cannot_put_mode_nor_agent5_state_at_the_gcs(swarm) -> None:
    inbox = Inbox(swarm["gcs"], f"{ROOT}/**")
    a3 = open_as("client", foreign(swarm["sec"]["agent-3"]), connect=[swarm["hub"]])
    try:
        assert deliver(a3, f"{ROOT}/agent/3/state", b"a3-own", inbox)
        a3.put(f"{ROOT}/mode", b"a3-mode")
        a3.put(f"{ROOT}/agent/5/state", b"a3-fake5")
        a3.put(f"{ROOT}/cmd", b"a3-land")
        a3.put(f"{ROOT}/agent/3/state", b"a3-canary")
        assert inbox.wait_for(b"a3-canary")
        assert not {b"a3-mode", b"a3-fake5", b"a3-land"} & inbox.payloads()
    finally:
        a3.close()
        inbox.close()


def test_only_the_operator_may_query_gcs_request(swarm) -> None:
    op = open_as("client", swarm["sec"]["operator"], connect=[swarm["hub"]])
    a3 = open_as("client", foreign(swarm["sec"]["agent-3"]), connect=[swarm["hub"]])
    try:
        assert replies(op, f"{ROOT}/gcs/request") == [b"gcs-ok"]
        assert replies(a3, f"{ROOT}/gcs/request") == []
        assert replies(a3, f"{ROOT}/mode") == [b"mode-now"]  # agents may ask the current mode
    finally:
        a3.close()
        op.close()


def test_the_operator_may_not_publish_commands(swarm) -> None:
    inbox = Inbox(swarm["gcs"], f"{ROOT}/**")
    op = open_as("client", swarm["sec"]["operator"], connect=[swarm["hub"]])
    try:
        op.put(f"{ROOT}/mode", b"op-mode")
        op.put(f"{ROOT}/cmd", b"op-land")
        # the canary: a request on the same link, answered by the same session after the puts
        assert replies(op, f"{ROOT}/gcs/request") == [b"gcs-ok"]
        # subscriber callbacks run on their own thread: give a delivered put time to show
        assert not inbox.wait_for(b"op-land", 0.3)
        assert not {b"op-mode", b"op-land"} & inbox.payloads()
    finally:
        op.close()
        inbox.close()


def test_the_gcs_publishes_mode_and_commands_to_the_agents(swarm) -> None:
    inbox = Inbox(swarm["agents"][3], f"{ROOT}/mode", f"{ROOT}/agent/3/cmd")
    try:
        assert deliver(swarm["gcs"], f"{ROOT}/mode", b"gcs-mode", inbox)
        assert deliver(swarm["gcs"], f"{ROOT}/agent/3/cmd", b"gcs-land-3", inbox)
    finally:
        inbox.close()


def test_peer_mesh_each_agent_enforces_its_acl_on_the_direct_link(swarm) -> None:
    """Agent 5 opened the link to agent 3: agent 3 checks it by agent 5's user name, agent 5
    checks agent 3 by agent 3's (run-fixed) Zenoh id. Neither may speak for the GCS or for
    agent 4 (a neighbour of 5, not of 3)."""
    a3, a5 = swarm["agents"][3], swarm["agents"][5]
    at3 = Inbox(a3, f"{ROOT}/mode", f"{ROOT}/agent/5/state", f"{ROOT}/agent/4/state")
    at5 = Inbox(a5, f"{ROOT}/mode", f"{ROOT}/agent/3/state", f"{ROOT}/agent/4/state")
    try:
        assert deliver(a5, f"{ROOT}/agent/5/state", b"5-own", at3)
        assert deliver(a3, f"{ROOT}/agent/3/state", b"3-own", at5)
        for src, tag in ((a5, b"5"), (a3, b"3")):
            src.put(f"{ROOT}/mode", tag + b"-mode")
            src.put(f"{ROOT}/agent/4/state", tag + b"-fake4")
        a5.put(f"{ROOT}/agent/5/state", b"5-canary")
        a3.put(f"{ROOT}/agent/3/state", b"3-canary")
        assert at3.wait_for(b"5-canary") and at5.wait_for(b"3-canary")
        # a session's own puts reach its own subscribers; nothing of the other's does
        assert not {b"5-mode", b"5-fake4"} & at3.payloads()
        assert not {b"3-mode", b"3-fake4"} & at5.payloads()
    finally:
        at3.close()
        at5.close()


def test_only_neighbours_may_link_to_an_agent(swarm) -> None:
    """Agent 3 accepts only agent 5 (its higher-id neighbour): agent 4's valid credentials and
    the operator's are refused at its port."""
    for ident in ("agent-4", "operator"):
        sec = foreign(swarm["sec"][ident])
        with pytest.raises(SecurityError, match=f"identity '{ident}'"):
            open_as("client", sec, connect=[swarm["ep"][3]], timeout=1.0)


def test_nobody_can_pose_as_the_hub_once_an_agent_is_linked_to_it(swarm) -> None:
    """Agent 3 checks its link to the hub by the hub's Zenoh id; a session holding agent 5's
    password that claims that id is refused (Zenoh keeps one session per id)."""
    impostor = foreign(swarm["sec"]["agent-5"], zid=swarm["sec"]["gcs"].credentials.zid)
    with pytest.raises(SecurityError):
        open_as("peer", impostor, listen=[], connect=[swarm["ep"][3]], timeout=1.0)


def test_a_second_session_of_a_running_agent_is_refused(swarm) -> None:
    """Its run-fixed Zenoh id is taken while agent 3 is linked: no duplicate agent 3."""
    with pytest.raises(SecurityError, match="identity 'agent-3'"):
        open_as("client", swarm["sec"]["agent-3"], connect=[swarm["hub"]])


def test_the_generated_acl_is_what_the_sessions_enforce(swarm) -> None:
    acl = json.loads((swarm["dir"] / "agent-3.acl.json").read_text())
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["agent-5"] == {"id": "agent-5", "usernames": ["agent-5"]}
    assert subjects["gcs"] == {"id": "gcs", "zids": [swarm["sec"]["gcs"].credentials.zid]}
    assert acl["default_permission"] == "deny" and set(subjects) == {"agent-5", "gcs"}


def test_an_external_router_checks_everyone_the_gcs_included(tmp_path) -> None:
    """`bus.mode: client` with a router: the GCS is one of its clients; the router relays the
    GCS's mode to the agents and the operator's requests to the GCS, and nothing forbidden."""
    policy = Policy.for_swarm(NAME, [1, 2])
    files = create_run_credentials(tmp_path / "z", policy, Topology.external_router(policy))
    sec = {ident: SessionSecurity.load(ident, p) for ident, p in files.items()}
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_as("router", sec["router"], listen=[ep])
    gcs = open_as("client", sec["gcs"], connect=[ep])
    a1 = open_as("client", sec["agent-1"], connect=[ep])
    a2 = open_as("client", sec["agent-2"], connect=[ep])
    op = open_as("client", sec["operator"], connect=[ep])
    q = gcs.declare_queryable(f"{ROOT}/gcs/request",
                              lambda query: query.reply(f"{ROOT}/gcs/request", b"relayed-ok"))
    at1 = Inbox(a1, f"{ROOT}/mode", f"{ROOT}/agent/2/state")
    at_gcs = Inbox(gcs, f"{ROOT}/**")
    try:
        assert deliver(gcs, f"{ROOT}/mode", b"gcs-mode", at1)
        assert deliver(a2, f"{ROOT}/agent/2/state", b"2-state", at1)  # through the router
        op.put(f"{ROOT}/cmd", b"op-land")  # then a request on the same link: the canary
        deadline = time.monotonic() + 10
        while replies(op, f"{ROOT}/gcs/request") != [b"relayed-ok"]:
            assert time.monotonic() < deadline, "the operator's request never reached the GCS"
        assert replies(a2, f"{ROOT}/gcs/request") == []
        a2.put(f"{ROOT}/mode", b"2-mode")
        assert deliver(a2, f"{ROOT}/agent/2/status", b"2-canary", at_gcs)
        assert not {b"2-mode", b"op-land"} & (at1.payloads() | at_gcs.payloads())
    finally:
        at1.close()
        at_gcs.close()
        q.undeclare()
        for s in (op, a2, a1, gcs, router):
            s.close()
