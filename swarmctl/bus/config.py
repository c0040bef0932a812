"""Zenoh session settings of one process: mode, endpoints, link options, runtime threads.

Runs never depend on multicast: scouting multicast is off and endpoints are explicit.

* ``peer`` with a hub: the hub (e.g. the GCS or the launcher) listens on a fixed endpoint; every
  other peer connects to it **and** listens on ``tcp/127.0.0.1:0`` with gossip on, so the peer mesh
  forms (with ``listen: []`` a peer would silently see only the hub's data).
* ``client`` to a ``router``: the router listens, clients connect (one extra hop, always delivers).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarmctl.bus.errors import BusError

MODES = ("peer", "client", "router")
_PROTOCOLS = ("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/", "ws/")
DEFAULT_PEER_LISTEN = ("tcp/127.0.0.1:0",)


def check_endpoint(ep: object, where: str) -> str:
    if not isinstance(ep, str) or not ep.startswith(_PROTOCOLS) or ":" not in ep:
        raise BusError(
            f"{where}: endpoint {ep!r} is not a Zenoh locator; write e.g. 'tcp/127.0.0.1:7447'"
        )
    return ep


@dataclass(frozen=True)
class BusConfig:
    """Where this process's Zenoh session listens and connects.

    ``listen`` defaults to ``tcp/127.0.0.1:0`` for peers (needed for the gossip mesh) and to nothing
    for clients. ``connect_timeout`` bounds the connectivity check when a session opens.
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
            check_endpoint(ep, "bus.connect")
        for ep in self.listen or ():
            check_endpoint(ep, "bus.listen")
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
            return tuple(check_endpoint(ep, f"{where}.{name}") for ep in value)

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


# One Zenoh worker thread for everything (rx, tx, accept and timers handed over to it): an agent
# moves a few hundred samples a second, and Zenoh's default runtimes (6-7 threads) cost a thread
# wake-up per hop; on a crowded host those wake-ups decide whether the swarm keeps its rate
# (docs/performance.md). Zenoh reads it from the environment at start-up, so the launcher passes
# it to each agent process.
SMALL_RUNTIME = ("(rx: (handover: app), tx: (handover: app), acc: (handover: app), "
                 "net: (handover: app), app: (worker_threads: 1))")


def small_runtime_env() -> dict[str, str]:
    """Environment for a process that should run Zenoh on one worker thread; a ZENOH_RUNTIME
    already set by the user wins."""
    return {} if "ZENOH_RUNTIME" in os.environ else {"ZENOH_RUNTIME": SMALL_RUNTIME}
