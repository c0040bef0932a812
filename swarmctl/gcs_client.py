"""Talking to a running ground station from another process (launcher, `swarmctl mode/land/status`).

Requests go to the GCS's queryable `swarm/<name>/gcs/request` (a bounded `session.get`); the reply
says whether the GCS accepted it and why not. If the GCS is unreachable, `broadcast_land` tells
every agent directly on `swarm/<name>/cmd` — when this client may command them.

On a secured bus (docs/security.md) the client's session is the operator's (``security``): it
reads and asks the GCS, and the access policy drops anything it would publish on `cmd`. Only
the ground station commands the agents; a holder of the GCS's own credential (the launcher, or
the run's owner on its host) passes it as ``commander``: the direct LAND/HOLD then go out on a
second session as the GCS's user, with a Zenoh id of its own (the run's id of the GCS belongs to
the GCS process, and a live or restarting GCS must never be displaced).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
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
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.security import SessionSecurity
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
    secured: bool = False  # the bus enforces the access policy: only the GCS may command
    commander: SessionSecurity | None = None  # the GCS's credential, for direct commands
    _command_bus: Bus | None = None
    command_error: str = ""  # why the direct command session could not open

    @classmethod
    def open(cls, swarm: str, endpoints: tuple[str, ...], timeout: float = 3.0,
             mode: str = "client", security: SessionSecurity | None = None,
             commander: SessionSecurity | None = None) -> GcsClient:
        """``security``: this client's identity (the operator's); ``commander``: the GCS's, if
        the caller holds it (see the module docstring)."""
        bus = connect(BusConfig(mode=mode, connect=tuple(endpoints), connect_timeout=5.0),
                      what="the ground station's client", security=security)
        return cls(SwarmKeys(swarm), bus, timeout, secured=security is not None,
                   commander=commander)

    def __enter__(self) -> GcsClient:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        if self._command_bus is not None:
            self._command_bus.close()
            self._command_bus = None
        self.bus.close()

    @property
    def may_command(self) -> bool:
        """Whether a direct command to the agents would be obeyed (not dropped by the bus)."""
        return not self.secured or self.commander is not None

    def _commanding_bus(self) -> Bus | None:
        if not self.secured:
            return self.bus
        if self.commander is None:
            return None
        if self._command_bus is None:
            creds = self.commander.credentials
            own_id = replace(self.commander, credentials=replace(creds, zid=None)) \
                if creds is not None else self.commander
            self._command_bus = connect(self.bus.config, what="the ground station's commands",
                                        security=own_id)
        return self._command_bus

    def broadcast(self, command: Command, repeat: int = 3) -> bool:
        """``command`` to every agent directly on `swarm/<name>/cmd`, a few times (LAND and HOLD
        are idempotent; a session just opened may lose its first message while its routes
        settle); False if this client may not command (the bus would drop it)."""
        try:
            bus = self._commanding_bus()
        except BusError as exc:  # never raise from an emergency path: say why it could not
            self.command_error = str(exc)
            return False
        if bus is None:
            return False
        for k in range(repeat):
            if k:
                time.sleep(0.05)
            bus.put(self.keys.cmd_all, encode(AgentCommand(1, time.time(), command, 0)))
        return True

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
            if self.broadcast(Command.HOLD):
                return f"{exc}; sent HOLD to every agent directly"
            return f"{exc}; this identity may not command the agents directly"

    def broadcast_land(self) -> bool:
        """LAND to every agent directly; False if this client may not command them."""
        return self.broadcast(Command.LAND)
