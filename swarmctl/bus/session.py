"""Zenoh session configuration and the session-open helper.

Runs never depend on multicast: scouting multicast is off and endpoints are explicit.

* ``peer`` with a hub: the hub (e.g. the GCS or the launcher) listens on a fixed endpoint; every
  other peer connects to it **and** listens on ``tcp/127.0.0.1:0`` with gossip on, so the peer mesh
  forms (with ``listen: []`` a peer would silently see only the hub's data).
* ``client`` to a ``router``: the router listens, clients connect (one extra hop, always delivers).
  Across hosts run ``zenohd`` (or ``swarmctl``'s router session) on ``tcp/<host>:7447``.

A peer whose connect endpoint is unreachable opens *without error* and retries silently, so
:func:`open_session` checks that at least one remote session is reachable before returning.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from swarmctl.bus.errors import BusError

MODES = ("peer", "client", "router")
_PROTOCOLS = ("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/", "ws/")
DEFAULT_PEER_LISTEN = ("tcp/127.0.0.1:0",)


def _check_endpoint(ep: object, where: str) -> str:
    if not isinstance(ep, str) or not ep.startswith(_PROTOCOLS) or ":" not in ep:
        raise BusError(
            f"{where}: endpoint {ep!r} is not a Zenoh locator; write e.g. 'tcp/127.0.0.1:7447'"
        )
    return ep


@dataclass(frozen=True)
class BusConfig:
    """Where this process's Zenoh session listens and connects.

    ``listen`` defaults to ``tcp/127.0.0.1:0`` for peers (needed for the gossip mesh) and to nothing
    for clients. ``connect_timeout`` bounds the connectivity check of :func:`open_session`.
    ``lowlatency``: Zenoh's low-latency transport on links where both ends ask for it (a
    ``put`` writes to the socket on the caller's thread instead of waking Zenoh's TX thread;
    no QoS priorities, which swarmctl does not use); a link to a session without it falls back
    to the ordinary transport. The launcher sets it on the agents' neighbour links.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] | None = None
    connect_timeout: float = 5.0
    gossip: bool = True
    lowlatency: bool = False

    def __post_init__(self) -> None:
        if self.listen is None:  # normalise, so equal configs compare equal after a round trip
            default = DEFAULT_PEER_LISTEN if self.mode == "peer" else ()
            object.__setattr__(self, "listen", default)
        if self.mode not in MODES:
            raise BusError(f"bus.mode {self.mode!r} is not one of {', '.join(MODES)}")
        for ep in self.connect:
            _check_endpoint(ep, "bus.connect")
        for ep in self.listen or ():
            _check_endpoint(ep, "bus.listen")
        if self.mode == "client" and not self.connect:
            raise BusError("bus.mode 'client' needs bus.connect: the router's endpoint(s)")
        if not self.connect_timeout > 0:
            raise BusError(f"bus.connect_timeout must be > 0 s, got {self.connect_timeout!r}")

    @property
    def listen_endpoints(self) -> tuple[str, ...]:
        if self.listen is not None:
            return self.listen
        return DEFAULT_PEER_LISTEN if self.mode == "peer" else ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "connect": list(self.connect),
            "listen": list(self.listen_endpoints),
            "connect_timeout": self.connect_timeout,
            "gossip": self.gossip,
            "lowlatency": self.lowlatency,
        }

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], where: str = "bus") -> BusConfig:
        if not isinstance(raw, Mapping):
            raise BusError(f"{where} must be an object with mode/connect/listen")
        unknown = set(raw) - {"mode", "connect", "listen", "connect_timeout", "gossip",
                              "lowlatency"}
        if unknown:
            raise BusError(f"{where}: unknown field(s) {sorted(unknown)}; allowed: mode, connect, "
                           "listen, connect_timeout, gossip, lowlatency")
        if not isinstance(raw.get("lowlatency", False), bool):
            raise BusError(f"{where}.lowlatency must be true or false, got "
                           f"{raw['lowlatency']!r}")

        def endpoints(name: str) -> tuple[str, ...] | None:
            value = raw.get(name)
            if value is None:
                return None
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list):
                raise BusError(
                    f"{where}.{name} must be a list of endpoints like 'tcp/127.0.0.1:7447'"
                )
            return tuple(_check_endpoint(ep, f"{where}.{name}") for ep in value)

        try:
            return cls(
                mode=str(raw.get("mode", "peer")),
                connect=endpoints("connect") or (),
                listen=endpoints("listen"),
                connect_timeout=float(raw.get("connect_timeout", 5.0)),
                gossip=bool(raw.get("gossip", True)),
                lowlatency=raw.get("lowlatency", False),
            )
        except (TypeError, ValueError) as exc:
            raise BusError(f"{where}: {exc}") from exc
        except BusError as exc:
            raise BusError(f"{where}: {exc}") from None

    def zenoh_config(self):  # -> zenoh.Config
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen_endpoints)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.mode != "client":
            conf.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        if self.lowlatency:
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")
        return conf


@dataclass
class Remotes:
    """Who this session sees (zenoh ids as strings)."""

    routers: list[str] = field(default_factory=list)
    peers: list[str] = field(default_factory=list)


def remotes(session) -> Remotes:
    info = session.info
    return Remotes([str(z) for z in info.routers_zid()], [str(z) for z in info.peers_zid()])


def wait_connected(session, timeout: float, what: str = "the bus") -> Remotes:
    """Wait (bounded) until the session sees at least one router or peer; BusError otherwise."""
    deadline = time.monotonic() + timeout
    while True:
        seen = remotes(session)
        if seen.routers or seen.peers:
            return seen
        if time.monotonic() >= deadline:
            raise BusError(
                f"no Zenoh router or peer reachable for {what} after {timeout:g} s; check that the "
                "hub/router is running and that bus.connect points at its listen endpoint"
            )
        time.sleep(0.01)


@contextlib.contextmanager
def open_session(config: BusConfig, check: bool = True, what: str = "the bus") -> Iterator[Any]:
    """``with open_session(cfg) as s:`` opens a session and always closes it (exit-hang gotcha).

    With ``check`` and connect endpoints, it waits up to ``connect_timeout`` for a remote session.
    """
    import zenoh

    try:
        session = zenoh.open(config.zenoh_config())
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot open a Zenoh {config.mode} session (connect={list(config.connect)}, "
            f"listen={list(config.listen_endpoints)}): {exc}; check the endpoints and that the "
            "router is running / the listen port is free"
        ) from exc
    try:
        if check and config.connect:
            wait_connected(session, config.connect_timeout, what)
        yield session
    finally:
        session.close()
