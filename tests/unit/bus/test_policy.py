"""The access policy as data: its claims, the generated ACLs, the docs table."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.policy import (
    GCS,
    OPERATOR,
    ROUTER,
    Action,
    Policy,
    Topology,
    agent_identity,
    includes,
    markdown_table,
    zenoh_acl,
)

DOCS = Path(__file__).resolve().parents[3] / "docs"
POLICY = Policy.for_swarm("demo", range(1, 9), {i: [j for j in range(1, 9) if j != i and
                                                    abs(i - j) <= 2] for i in range(1, 9)})
K = SwarmKeys("demo")
COMMANDS = [K.mode, K.cmd_all] + [K.agent_cmd(i) for i in range(1, 9)]


def test_the_templates_are_the_swarm_keys() -> None:
    """A renamed key in keys.py must show up here, not as a silently dead rule."""
    g = {gr.action: gr.keys for gr in POLICY.grants("agent-3")}
    assert set(g[Action.PUBLISH]) == {K.state(3), K.pose(3), K.status(3),
                                      f"{K.root}/near/*/*/3"}
    assert set(g[Action.SUBSCRIBE]) == {K.mode, K.cmd_all, K.agent_cmd(3), K.state(1),
                                        K.state(2), K.state(4), K.state(5), K.all_near}
    assert POLICY.allows("agent-3", Action.PUBLISH, K.near((-2, 5), 3))
    assert not POLICY.allows("agent-3", Action.PUBLISH, K.near((-2, 5), 4))
    assert POLICY.allows("agent-3", Action.SUBSCRIBE, K.near_cell((-2, 5)))
    assert g[Action.TOKEN] == (K.alive_agent(3),)
    assert set(g[Action.WATCH]) == {K.alive_agents, K.alive_gcs}
    assert g[Action.QUERY] == (K.mode,)
    gcs = {gr.action: gr.keys for gr in POLICY.grants(GCS)}
    assert set(gcs[Action.ANSWER]) == {K.mode, K.gcs_request}
    assert gcs[Action.TOKEN] == (K.alive_gcs,)
    op = {gr.action: gr.keys for gr in POLICY.grants(OPERATOR)}
    assert set(op[Action.SUBSCRIBE]) == {K.all_states, K.all_poses, K.all_status}


@pytest.mark.parametrize("key", COMMANDS)
def test_only_the_gcs_and_the_relay_may_command(key: str) -> None:
    allowed = {i for i in POLICY.identities if POLICY.allows(i, Action.PUBLISH, key)}
    assert allowed == {GCS, ROUTER}


def test_the_operator_may_land_directly_only_when_the_policy_says_so() -> None:
    assert not POLICY.allows(OPERATOR, Action.PUBLISH, K.cmd_all)
    p = Policy.for_swarm("demo", [1, 2], operator_may_land=True)
    assert p.allows(OPERATOR, Action.PUBLISH, K.cmd_all)
    assert not p.allows(OPERATOR, Action.PUBLISH, K.mode)


@given(st.integers(1, 8), st.integers(1, 8))
def test_an_agent_publishes_only_its_own_keys(i: int, j: int) -> None:
    me = agent_identity(i)
    for key in (K.state(j), K.pose(j), K.status(j)):
        assert POLICY.allows(me, Action.PUBLISH, key) == (i == j)
    assert POLICY.allows(me, Action.TOKEN, K.alive_agent(j)) == (i == j)
    assert not POLICY.allows(me, Action.PUBLISH, K.agent_cmd(j))
    assert not POLICY.allows(me, Action.ANSWER, K.gcs_request)


def test_only_the_operator_and_the_relay_may_query_the_gcs() -> None:
    allowed = {i for i in POLICY.identities if POLICY.allows(i, Action.QUERY, K.gcs_request)}
    assert allowed == {OPERATOR, ROUTER}
    assert {i for i in POLICY.identities if POLICY.allows(i, Action.ANSWER, K.gcs_request)} \
        == {GCS, ROUTER}


def test_without_neighbour_lists_an_agent_may_read_every_state() -> None:
    p = Policy.for_swarm("demo", [1, 2, 3])
    assert p.allows("agent-1", Action.SUBSCRIBE, K.all_states)


_CHUNK = st.sampled_from(["a", "b", "*", "**"])


@given(st.lists(_CHUNK, min_size=1, max_size=5), st.lists(_CHUNK, min_size=1, max_size=5))
def test_includes_agrees_with_zenoh(a: list[str], b: list[str]) -> None:
    zenoh = pytest.importorskip("zenoh")
    ka = str(zenoh.KeyExpr.autocanonize("/".join(a)))
    kb = str(zenoh.KeyExpr.autocanonize("/".join(b)))
    assert includes(ka, kb) == zenoh.KeyExpr(ka).includes(zenoh.KeyExpr(kb))


def _subjects(acl: dict) -> dict[str, dict]:
    return {s["id"]: s for s in acl["subjects"]}


def _rules_of(acl: dict, subject: str) -> list[dict]:
    ids = next(p["rules"] for p in acl["policies"] if p["subjects"] == [subject])
    return [r for r in acl["rules"] if r["id"] in ids]


def test_mesh_acls_match_openers_by_name_and_links_opened_by_zid() -> None:
    zids = {i: f"{n + 1:x}" * 4 for n, i in enumerate(POLICY.identities)}
    topo = Topology.neighbour_mesh(POLICY)
    acl = zenoh_acl(POLICY, topo, "agent-3", zids=zids)
    subj = _subjects(acl)
    assert set(subj) == {"agent-4", "agent-5", "gcs", "agent-1", "agent-2"}
    assert subj["agent-5"] == {"id": "agent-5", "usernames": ["agent-5"]}
    assert subj["gcs"] == {"id": "gcs", "zids": [zids["gcs"]]}
    assert subj["agent-1"] == {"id": "agent-1", "zids": [zids["agent-1"]]}
    assert acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    puts = {k for r in _rules_of(acl, "agent-5") if r["flows"] == ["ingress"]
            and r["messages"] == ["put"] for k in r["key_exprs"]}
    assert puts == {K.state(5), K.pose(5), K.status(5), f"{K.root}/near/*/*/5"}
    gcs_puts = {k for r in _rules_of(acl, "gcs") if r["flows"] == ["ingress"]
                and r["messages"] == ["put"] for k in r["key_exprs"]}
    assert gcs_puts == {K.mode, K.cmd_all, f"{K.root}/agent/*/cmd"}
    hub = zenoh_acl(POLICY, topo, GCS)
    assert set(_subjects(hub)) == {OPERATOR, *(agent_identity(i) for i in range(1, 9))}


def test_links_opened_need_the_acceptors_zids() -> None:
    with pytest.raises(BusError, match=r"links to \['agent-1', 'agent-2', 'gcs'\].*zids"):
        zenoh_acl(POLICY, Topology.neighbour_mesh(POLICY), "agent-3")


def test_tls_acls_match_every_remote_by_certificate_name() -> None:
    acl = zenoh_acl(POLICY, Topology.neighbour_mesh(POLICY), "agent-3", subjects="tls")
    assert {s["id"]: s.get("cert_common_names") for s in acl["subjects"]} == {
        n: [n] for n in ("agent-1", "agent-2", "agent-4", "agent-5", "gcs")}


def test_clients_have_no_acl_and_an_external_router_checks_everyone() -> None:
    topo = Topology.external_router(POLICY)
    assert zenoh_acl(POLICY, topo, "agent-1") is None
    acl = zenoh_acl(POLICY, topo, ROUTER)
    assert set(_subjects(acl)) == set(POLICY.identities) - {ROUTER}


def test_unknown_identities_and_bad_policies_are_refused() -> None:
    with pytest.raises(BusError, match="unknown identity 'agent-9'"):
        POLICY.grants("agent-9")
    with pytest.raises(BusError, match="neighbour ids \\[7\\]"):
        Policy.for_swarm("demo", [1, 2], {1: [7]})
    with pytest.raises(BusError, match="distinct"):
        Policy.for_swarm("demo", [1, 1])


def _doc_table(path: Path) -> str:
    text = path.read_text()
    m = re.search(r"<!-- policy-table -->\n(.*?)<!-- /policy-table -->", text, re.S)
    assert m, f"{path} has no <!-- policy-table --> block"
    return m.group(1)


@pytest.mark.parametrize("doc", ["bus.md", "security.md"])
def test_the_docs_show_the_policy_as_generated(doc: str) -> None:
    assert _doc_table(DOCS / doc) == markdown_table(), (
        f"docs/{doc} is out of date: paste swarmctl.bus.policy.markdown_table() between the "
        "policy-table markers")
