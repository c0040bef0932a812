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
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.session import BusConfig
from swarmctl.errors import SwarmctlError


class GcsUnreachable(SwarmctlError):
    """No ground station answered."""


@dataclass
class GcsClient:
    keys: SwarmKeys
    session: Any
    _ctx: Any
    timeout: float = 3.0
    seq: int = 0

    @classmethod
    def open(cls, swarm: str, connect: tuple[str, ...], timeout: float = 3.0,
             mode: str = "client") -> GcsClient:
        from swarmctl.bus.session import open_session

        ctx = open_session(BusConfig(mode=mode, connect=tuple(connect), connect_timeout=5.0),
                           what="the ground station")
        session = ctx.__enter__()
        return cls(SwarmKeys(swarm), session, ctx, timeout)

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.__exit__(None, None, None)
            self._ctx = None

    def request(self, kind: RequestKind, name: str = "",
                params: dict[str, float] | None = None) -> Reply:
        """One request; GcsUnreachable if no (valid) reply within the timeout."""
        self.seq += 1
        req = Request(self.seq, time.time(), kind, name,
                      tuple((k, float(v)) for k, v in (params or {}).items()))
        deadline = time.monotonic() + self.timeout
        while True:
            replies = self.session.get(self.keys.gcs_request, payload=encode(req),
                                       timeout=max(0.2, deadline - time.monotonic()))
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    return decode_reply(r.ok.payload)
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
            self.session.put(self.keys.cmd_all, encode(AgentCommand(1, time.time(),
                                                                    Command.HOLD, 0)))
            return f"{exc}; sent HOLD to every agent directly"

    def broadcast_land(self) -> None:
        self.session.put(self.keys.cmd_all, encode(AgentCommand(1, time.time(), Command.LAND, 0)))
