"""Talking to a running ground station from another process (launcher, `swarmctl mode/land/status`).

Requests go to the GCS's queryable `swarm/<name>/gcs/request` (a bounded `session.get`); the reply
says whether the GCS accepted it and why not. If the GCS is unreachable, `broadcast_land` tells
every agent directly on `swarm/<name>/cmd`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

from swarmctl.bus.codec import (
    AgentCommand,
    Command,
    DecodeError,
    Reply,
    Request,
    RequestKind,
    decode_reply,
    encode,
)
from swarmctl.bus.config import BusConfig
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.session import Bus, connect
from swarmctl.errors import SwarmctlError


class GcsUnreachable(SwarmctlError):
    """No ground station answered."""


@dataclass
class GcsClient:
    """A client session on the swarm's bus that talks to its GCS; close it (or use ``with``)."""

    keys: SwarmKeys
    bus: Bus
    timeout: float = 3.0
    seq: int = 0

    @classmethod
    def open(cls, swarm: str, endpoints: tuple[str, ...], timeout: float = 3.0,
             mode: str = "client") -> GcsClient:
        bus = connect(BusConfig(mode=mode, connect=tuple(endpoints), connect_timeout=5.0),
                      what="the ground station's client")
        return cls(SwarmKeys(swarm), bus, timeout)

    def __enter__(self) -> GcsClient:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        self.bus.close()

    def request(self, kind: RequestKind, name: str = "",
                params: dict[str, float] | None = None) -> Reply:
        """One request; GcsUnreachable if no (valid) reply within the timeout."""
        self.seq += 1
        req = Request(self.seq, time.time(), kind, name,
                      tuple((k, float(v)) for k, v in (params or {}).items()))
        deadline = time.monotonic() + self.timeout
        while True:
            replies = self.bus.query(self.keys.gcs_request, encode(req),
                                     timeout=max(0.2, deadline - time.monotonic()))
            for payload in replies:
                try:
                    return decode_reply(payload)
                except DecodeError:
                    continue
            if time.monotonic() >= deadline:
                raise GcsUnreachable(
                    f"no ground station of swarm {self.keys.name!r} answered within "
                    f"{self.timeout:g} s; is the run still going (check its run.json / logs)?")
            time.sleep(0.1)

    def ping(self) -> dict[str, Any] | None:
        try:
            reply = self.request(RequestKind.PING)
        except GcsUnreachable:
            return None
        try:
            return json.loads(reply.message)
        except json.JSONDecodeError:
            return None

    def request_land(self) -> bool:
        try:
            return self.request(RequestKind.LAND).ok
        except GcsUnreachable:
            return False

    def request_hold(self) -> str:
        try:
            r = self.request(RequestKind.HOLD)
            return r.message if r.ok else f"refused: {r.message}"
        except GcsUnreachable as exc:
            self.bus.put(self.keys.cmd_all, encode(AgentCommand(1, time.time(), Command.HOLD, 0)))
            return f"{exc}; sent HOLD to every agent directly"

    def broadcast_land(self) -> None:
        self.bus.put(self.keys.cmd_all, encode(AgentCommand(1, time.time(), Command.LAND, 0)))
