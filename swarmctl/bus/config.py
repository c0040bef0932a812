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
from typing import Any

from swarmctl.bus.errors import BusError
from swarmctl.schema import invalid, load, setting, settings, to_dict

MODES = ("peer", "client", "router")
_PROTOCOLS = ("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/", "ws/")
DEFAULT_PEER_LISTEN = ("tcp/127.0.0.1:0",)


def check_endpoint(ep: object, where: str) -> str:
    """`ep` if it is a Zenoh locator (e.g. 'tcp/127.0.0.1:7447'), else BusError naming `where`."""
    if not isinstance(ep, str) or not ep.startswith(_PROTOCOLS) or ":" not in ep:
        raise BusError(
            f"{where}: endpoint {ep!r} is not a Zenoh locator; write e.g. 'tcp/127.0.0.1:7447'"
        )
    return ep


def _check_endpoints(endpoints: tuple[str, ...]) -> None:
    for k, ep in enumerate(endpoints):
        if not ep.startswith(_PROTOCOLS) or ":" not in ep:
            raise invalid(f"[{k}]", f"endpoint {ep!r} is not a Zenoh locator",
                          "write e.g. 'tcp/127.0.0.1:7447'")


@settings
class BusConfig:
    """Where this process's Zenoh session listens and connects.

    ``listen`` defaults to ``tcp/127.0.0.1:0`` for peers (needed for the gossip mesh) and to nothing
    for clients. ``connect_timeout`` bounds the connectivity check when a session opens.
    ``lowlatency``: Zenoh's low-latency transport on links where both ends ask for it (a
    ``put`` writes to the socket on the caller's thread instead of waking Zenoh's TX thread;
    no QoS priorities, which swarmctl does not use); a link to a session without it falls back
    to the ordinary transport. The launcher sets it on the agents' neighbour links.
    """

    mode: str = setting("peer", choices=MODES, doc="Zenoh session mode")
    connect: tuple[str, ...] = setting((), lone=True, check=_check_endpoints,
                                       doc="endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: tuple[str, ...] | None = setting(
        None, lone=True, check=_check_endpoints,
        doc="endpoints to listen on; null: tcp/127.0.0.1:0 for a peer, none for a client")
    connect_timeout: float = setting(5.0, gt=0, units="s",
                                     doc="bounded connectivity check when the session opens")
    gossip: bool = setting(True, doc="peers tell each other about peers (the gossip mesh)")
    lowlatency: bool = setting(False, doc="Zenoh's low-latency transport on links where both "
                                           "ends ask for it")

    def __post_init__(self) -> None:
        if self.listen is None:  # normalise, so equal configs compare equal after a round trip
            default = DEFAULT_PEER_LISTEN if self.mode == "peer" else ()
            object.__setattr__(self, "listen", default)
        if self.mode == "client" and not self.connect:
            raise invalid("connect", "mode 'client' needs the router's endpoint(s)",
                          "add e.g. connect: [tcp/127.0.0.1:7447]")

    @property
    def listen_endpoints(self) -> tuple[str, ...]:
        if self.listen is not None:
            return self.listen
        return DEFAULT_PEER_LISTEN if self.mode == "peer" else ()

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], where: str = "bus") -> BusConfig:
        """Validate a ``bus`` mapping; errors name ``where`` and the field."""
        return load(cls, raw, path=where, error=BusError)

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
