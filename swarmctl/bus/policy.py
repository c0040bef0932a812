"""Who may do what on the swarm's bus: the access policy, written once as data (docs/security.md).

Identities are the names every session authenticates with (Zenoh usrpwd user names, or the
common names of TLS certificates):

    gcs          the ground station: the only identity that commands the swarm
    agent-<i>    agent i: publishes only its own state, pose and status (also on the
                 proximity key of its cell), hears the vehicles near it
    operator     `swarmctl status/mode/land` and the launcher: reads, and asks the GCS
    router       a Zenoh router between hosts: relays the swarm's traffic (fully trusted)

:data:`GRANTS` maps each role to what it may do, as key templates (``{root}`` is
``swarm/<name>``, ``{i}`` the agent's id, ``{j}`` each of its neighbours). Everything not granted
is denied. From that one table come the Zenoh ``access_control`` configs of every session that
accepts links (:func:`zenoh_acl`) and the table in docs/bus.md (:func:`markdown_table`).

Where access control is enforced: a Zenoh ACL applies per link, on each session holding it, and
matches the *remote* end by what it proved. A user/password proves the session that **opens** a
link to the one that **accepts** it, never the other way round, so the links a session opened
itself (to the hub, to lower-id neighbours) are matched by the remote's Zenoh id instead, fixed
per run (:func:`zenoh_acl`). With TLS certificates both ends are proved (``subjects="tls"``).
"""

from __future__ import annotations

import enum
import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys, check_swarm_name

GCS = "gcs"
OPERATOR = "operator"
ROUTER = "router"
_AGENT = re.compile(r"^agent-([1-9][0-9]{0,4})$")


def agent_identity(agent_id: int) -> str:
    return f"agent-{int(agent_id)}"


def agent_of_identity(identity: str) -> int | None:
    m = _AGENT.match(identity)
    return int(m.group(1)) if m else None


class Action(enum.Enum):
    """What an identity may do on a key expression, and the Zenoh messages that carry it."""

    PUBLISH = "publish"      # put samples
    SUBSCRIBE = "subscribe"  # declare a subscriber and receive the samples
    QUERY = "query"          # send a query (session.get) and receive the replies
    ANSWER = "answer"        # declare a queryable, receive the queries and reply
    TOKEN = "token"          # declare a liveliness token (presence)
    WATCH = "watch"          # subscribe to / query liveliness tokens


# Zenoh ACL message names for each action: (sent by the holder = ingress at the acceptor,
# received by the holder = egress from the acceptor)
_MESSAGES: dict[Action, tuple[tuple[str, ...], tuple[str, ...]]] = {
    Action.PUBLISH: (("put",), ()),
    Action.SUBSCRIBE: (("declare_subscriber",), ("put",)),
    Action.QUERY: (("query",), ("reply",)),
    Action.ANSWER: (("declare_queryable", "reply"), ("query",)),
    Action.TOKEN: (("liveliness_token",), ()),
    Action.WATCH: (("declare_liveliness_subscriber", "liveliness_query"), ("liveliness_token",)),
}
# Routing metadata every authenticated identity must receive to be able to publish or query at
# all (who subscribes, who answers, who watches presence); it carries no samples.
_METADATA = ("declare_subscriber", "declare_queryable", "declare_liveliness_subscriber",
             "liveliness_query")

# The policy. Roles: "gcs", "agent" (formatted per agent id), "operator", "router".
GRANTS: dict[str, dict[Action, tuple[str, ...]]] = {
    GCS: {
        Action.PUBLISH: ("{root}/mode", "{root}/cmd", "{root}/agent/*/cmd"),
        Action.ANSWER: ("{root}/mode", "{root}/gcs/request"),
        Action.SUBSCRIBE: ("{root}/**",),
        Action.TOKEN: ("{root}/alive/gcs",),
        Action.WATCH: ("{root}/alive/**",),
    },
    "agent": {
        Action.PUBLISH: ("{root}/agent/{i}/state", "{root}/agent/{i}/pose",
                         "{root}/agent/{i}/status", "{root}/near/*/*/{i}"),
        Action.SUBSCRIBE: ("{root}/mode", "{root}/cmd", "{root}/agent/{i}/cmd",
                           "{root}/agent/{j}/state", "{root}/near/**"),
        Action.QUERY: ("{root}/mode",),
        Action.TOKEN: ("{root}/alive/agent/{i}",),
        Action.WATCH: ("{root}/alive/agent/*", "{root}/alive/gcs"),
    },
    OPERATOR: {
        Action.SUBSCRIBE: ("{root}/agent/*/state", "{root}/agent/*/pose",
                           "{root}/agent/*/status"),
        Action.QUERY: ("{root}/gcs/request",),
        Action.WATCH: ("{root}/alive/**",),
    },
    ROUTER: {action: ("{root}/**",) for action in Action},
}
# Only with Policy(operator_may_land=True): the operator may put on swarm/<name>/cmd. Off by
# default and in `swarmctl run`: `cmd` also carries FLY and EXIT, which an ACL cannot tell from
# LAND, so only the GCS commands (docs/security.md, "Landing without a ground station").
OPERATOR_EMERGENCY = {Action.PUBLISH: ("{root}/cmd",)}


@dataclass(frozen=True)
class Grant:
    action: Action
    keys: tuple[str, ...]


def includes(outer: str, inner: str) -> bool:
    """Whether key expression ``outer`` matches every key ``inner`` matches (Zenoh's
    ``KeyExpr.includes``) for canonical expressions built of verbatim chunks, ``*`` and ``**``.

    This is the test Zenoh's ACL applies: a rule covers a message only if the rule's key
    expression includes the message's (a rule ``a/*/x`` does not cover a subscriber on ``a/**``).
    """
    a, b = outer.split("/"), inner.split("/")
    memo: dict[tuple[int, int], bool] = {}

    def inc(i: int, j: int) -> bool:
        if (i, j) in memo:
            return memo[i, j]
        if i == len(a):
            r = j == len(b)
        elif a[i] == "**":
            r = inc(i + 1, j) or (j < len(b) and inc(i, j + 1))
        elif j == len(b) or b[j] == "**":
            r = False
        elif a[i] == "*":
            r = inc(i + 1, j + 1)
        else:
            r = a[i] == b[j] and inc(i + 1, j + 1)
        memo[i, j] = r
        return r

    return inc(0, 0)


@dataclass(frozen=True)
class Policy:
    """The access policy of one swarm: its agents and (optionally) their neighbour lists.

    With ``neighbours`` (agent id -> neighbour ids) an agent may subscribe only to its
    neighbours' states; without, to every agent's state.
    """

    swarm: str
    agents: tuple[int, ...]
    neighbours: tuple[tuple[int, tuple[int, ...]], ...] | None = None
    operator_may_land: bool = False

    def __post_init__(self) -> None:
        check_swarm_name(self.swarm)
        ids = tuple(int(i) for i in self.agents)
        if not ids or len(set(ids)) != len(ids) or min(ids) < 1 or max(ids) > 65535:
            raise BusError(f"policy: agent ids {list(self.agents)!r} must be distinct integers "
                           "in 1..65535")
        object.__setattr__(self, "agents", tuple(sorted(ids)))
        if self.neighbours is not None:
            raw = dict(self.neighbours)
            unknown = {j for nb in raw.values() for j in nb} | set(raw)
            unknown -= set(ids)
            if unknown:
                raise BusError(f"policy: neighbour ids {sorted(unknown)} are not agents of "
                               f"swarm {self.swarm!r}")
            object.__setattr__(self, "neighbours", tuple(
                (i, tuple(sorted(set(raw.get(i, ()))))) for i in self.agents))

    @classmethod
    def for_swarm(cls, swarm: str, agents: Iterable[int],
                  neighbours: Mapping[int, Iterable[int]] | None = None,
                  operator_may_land: bool = False) -> Policy:
        nb = None if neighbours is None else tuple(
            (int(i), tuple(int(j) for j in js)) for i, js in neighbours.items())
        return cls(swarm, tuple(agents), nb, operator_may_land)

    @property
    def keys(self) -> SwarmKeys:
        return SwarmKeys(self.swarm)

    @property
    def identities(self) -> tuple[str, ...]:
        return (GCS, *(agent_identity(i) for i in self.agents), OPERATOR, ROUTER)

    def neighbours_of(self, agent_id: int) -> tuple[int, ...] | None:
        if self.neighbours is None:
            return None
        return dict(self.neighbours)[agent_id]

    def _check(self, identity: str) -> None:
        if identity not in self.identities:
            raise BusError(
                f"policy: unknown identity {identity!r} for swarm {self.swarm!r}; known: gcs, "
                f"operator, router, agent-<i> for i in {list(self.agents)}")

    def grants(self, identity: str) -> tuple[Grant, ...]:
        """What ``identity`` may do, as concrete key expressions of this swarm."""
        self._check(identity)
        aid = agent_of_identity(identity)
        table = dict(GRANTS["agent" if aid is not None else identity])
        if identity == OPERATOR and self.operator_may_land:
            for action, keys in OPERATOR_EMERGENCY.items():
                table[action] = table.get(action, ()) + keys
        root = self.keys.root
        nb = self.neighbours_of(aid) if aid is not None else None
        js = ["*"] if nb is None else [str(j) for j in nb]  # {j}: each neighbour of agent i
        out = []
        for action, templates in table.items():
            keys = [t.format(root=root, i=aid, j=j) for t in templates
                    for j in (js if "{j}" in t else [None])]
            out.append(Grant(action, tuple(dict.fromkeys(keys))))
        return tuple(out)

    def allows(self, identity: str, action: Action, key: str) -> bool:
        """Whether ``identity`` may ``action`` on (every key of) ``key``."""
        return any(g.action is action and any(includes(k, key) for k in g.keys)
                   for g in self.grants(identity))


@dataclass(frozen=True)
class Topology:
    """Which identities open links to which (the acceptor checks the opener), and which
    acceptors relay traffic between their remotes (a Zenoh router does, a peer does not).

    ``accepts[a]``: identities that may open a link to ``a``; ``relays[a]``: identities whose
    traffic ``a`` forwards to the others it is linked with.
    """

    accepts: Mapping[str, frozenset[str]]
    relays: Mapping[str, frozenset[str]] = field(default_factory=dict)

    def connects_to(self, identity: str) -> frozenset[str]:
        return frozenset(a for a, openers in self.accepts.items() if identity in openers)

    @classmethod
    def neighbour_mesh(cls, policy: Policy) -> Topology:
        """The GCS is a router every other session connects to; agent i also accepts links from
        its neighbours with higher ids (it connects to the lower ones). The router relays for
        its clients (the operator's tools), not between agent peers."""
        if policy.neighbours is None:
            raise BusError("Topology.neighbour_mesh needs the policy's neighbour lists")
        agents = [agent_identity(i) for i in policy.agents]
        accepts = {GCS: frozenset(agents + [OPERATOR])}
        for i, nb in policy.neighbours:
            accepts[agent_identity(i)] = frozenset(agent_identity(j) for j in nb if j > i)
        return cls(accepts, {GCS: frozenset({OPERATOR})})

    @classmethod
    def router_mesh(cls, policy: Policy, mesh: bool = True) -> Topology:
        """The launcher's: the swarm's router process (``swarmctl router``, identity
        ``router``) accepts everyone, the GCS and the tools as clients and the agents as
        peers, and relays between them (it outlives a crashed GCS); with ``mesh`` (bus mode
        peer) agent i also accepts links from its neighbours with higher ids (it connects to
        the lower ones), without ``mesh`` (bus mode client) the agents are clients too."""
        everyone = frozenset(i for i in policy.identities if i != ROUTER)
        accepts: dict[str, frozenset[str]] = {ROUTER: everyone}
        if mesh:
            if policy.neighbours is None:
                raise BusError("Topology.router_mesh needs the policy's neighbour lists")
            for i, nb in policy.neighbours:
                accepts[agent_identity(i)] = frozenset(agent_identity(j) for j in nb if j > i)
        return cls(accepts, {ROUTER: everyone})

    @classmethod
    def hub(cls, policy: Policy) -> Topology:
        """The GCS is a router; agents and tools are its clients (every sample goes through)."""
        others = frozenset([agent_identity(i) for i in policy.agents] + [OPERATOR])
        return cls({GCS: others}, {GCS: others})

    @classmethod
    def external_router(cls, policy: Policy) -> Topology:
        """A router (zenohd or `router` identity) with everyone, the GCS included, as clients."""
        everyone = frozenset(i for i in policy.identities if i != ROUTER)
        return cls({ROUTER: everyone}, {ROUTER: everyone})


def _pairs(grants: Iterable[Grant], side: int) -> set[tuple[str, str]]:
    """(message, key) pairs: side 0 what the holder sends, 1 what it receives."""
    return {(m, k) for g in grants for m in _MESSAGES[g.action][side] for k in g.keys}


def _sent_by(policy: Policy, topology: Topology, acceptor: str) -> set[tuple[str, str]]:
    """What may arrive from ``acceptor`` on a link to it: its own sends and what it relays."""
    out = _pairs(policy.grants(acceptor), 0)
    for other in topology.relays.get(acceptor, ()):
        out |= _pairs(policy.grants(other), 0)
    return out


def _received_by(policy: Policy, topology: Topology, acceptor: str) -> set[tuple[str, str]]:
    out = _pairs(policy.grants(acceptor), 1)
    for other in topology.relays.get(acceptor, ()):
        out |= _pairs(policy.grants(other), 1)
    return out


def zenoh_acl(policy: Policy, topology: Topology, identity: str, subjects: str = "usernames",
              zids: Mapping[str, str] | None = None) -> dict | None:
    """The ``access_control`` config of ``identity``'s session, or None if it accepts no links
    (a client: it only talks to acceptors, and they check it).

    Every remote is one ACL subject with exactly its rights (all else denied):

    * ``subjects="usernames"`` (user/password): a session that opened a link *to* this one is
      matched by its proved user name; a session this one opened a link to (the hub, a
      lower-id neighbour: it proved nothing) by its Zenoh id, which the launcher fixes per run
      (``zids``: identity -> zid, see credentials.py). Zenoh refuses a second session with a
      zid it is already linked to, so once this session's own links are up nobody can pose as
      one of them; only before (a start-up race) could a session holding another identity's
      password claim such a zid. TLS closes that gap.
    * ``subjects="tls"``: every remote by the common name of its certificate (proved both ways).
    """
    if subjects not in ("usernames", "tls"):
        raise BusError(f"zenoh_acl: subjects {subjects!r} must be 'usernames' or 'tls'")
    policy._check(identity)
    if identity not in topology.accepts:
        return None
    openers = sorted(topology.accepts[identity])
    acceptors = sorted(topology.connects_to(identity))
    if subjects == "usernames" and acceptors:
        missing = [a for a in acceptors if not (zids or {}).get(a)]
        if missing:
            raise BusError(f"zenoh_acl: {identity} links to {missing} and needs their Zenoh ids "
                           "(zids) to check those links")
    meta = {(m, f"{policy.keys.root}/**") for m in _METADATA}
    rules: dict[tuple, str] = {}
    subj: list[dict] = []
    policies: list[dict] = []

    def add(remote: str, match: dict, sent: set, received: set) -> None:
        subj.append({"id": remote, **match})
        ids = []
        for flow, pairs in (("ingress", sent), ("egress", received | meta)):
            by_msg: dict[str, list[str]] = {}
            for m, k in sorted(pairs):
                by_msg.setdefault(m, []).append(k)
            for m, ks in by_msg.items():
                sig = (flow, m, tuple(_minimal(ks)))
                if sig not in rules:
                    rules[sig] = f"r{len(rules) + 1}"
                ids.append(rules[sig])
        policies.append({"id": f"p-{remote}", "rules": ids, "subjects": [remote]})

    for remote in openers:  # it opened the link: it sends what it may, receives what it may
        match = ({"usernames": [remote]} if subjects == "usernames"
                 else {"cert_common_names": [remote]})
        add(remote, match, _pairs(policy.grants(remote), 0), _pairs(policy.grants(remote), 1))
    for remote in acceptors:  # this session opened the link: it carries what remote relays too
        if remote in openers:
            continue
        match = ({"zids": [str(zids[remote])]} if subjects == "usernames"
                 else {"cert_common_names": [remote]})
        add(remote, match, _sent_by(policy, topology, remote),
            _received_by(policy, topology, remote))
    rule_list = [{"id": rid, "permission": "allow", "flows": [flow], "messages": [m],
                  "key_exprs": list(ks)} for (flow, m, ks), rid in rules.items()]
    return {"enabled": True, "default_permission": "deny", "rules": rule_list,
            "subjects": subj, "policies": policies}


def _minimal(keys: Iterable[str]) -> list[str]:
    """The keys not included by another one of the list (fewer, faster ACL matches)."""
    ks = sorted(set(keys))
    return [k for k in ks if not any(o != k and includes(o, k) for o in ks)]


def zenoh_acl_json(policy: Policy, topology: Topology, identity: str,
                   subjects: str = "usernames",
                   zids: Mapping[str, str] | None = None) -> str | None:
    acl = zenoh_acl(policy, topology, identity, subjects, zids)
    return None if acl is None else json.dumps(acl, indent=1)


_COLUMNS = (Action.PUBLISH, Action.SUBSCRIBE, Action.QUERY, Action.ANSWER, Action.TOKEN,
            Action.WATCH)


def markdown_table(operator_may_land: bool = False) -> str:
    """The policy as a Markdown table (docs/bus.md, docs/security.md): one row per role."""
    fmt = dict(root="swarm/<name>", i="<i>", j="<j>")
    head = "| identity | " + " | ".join(a.value for a in _COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(_COLUMNS) + 1)]
    names = {GCS: "`gcs` (ground station)", "agent": "`agent-<i>`",
             OPERATOR: "`operator` (status/mode/land, launcher)", ROUTER: "`router` (relay)"}
    for role, table in GRANTS.items():
        table = dict(table)
        if role == OPERATOR and operator_may_land:
            for action, keys in OPERATOR_EMERGENCY.items():
                table[action] = table.get(action, ()) + keys
        cells = []
        for action in _COLUMNS:
            keys = [t.format(**fmt) for t in table.get(action, ())]
            cells.append("<br>".join(f"`{k}`" for k in keys) if keys else "—")
        lines.append(f"| {names[role]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
