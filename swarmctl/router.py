"""The swarm's Zenoh router as its own process (``swarmctl router``).

Every process of a run reaches every other through it (the agents also link to their neighbours
directly), so it must outlive any one of them: the ground station can crash or restart and
``swarmctl land`` still reaches every agent. It routes only; it holds no swarm state.

With ``credentials`` (identity ``router``, docs/security.md) it authenticates every session
that links to it against its dictionary and enforces the access policy on each link (its
``access_control``): the one place where the GCS, the agents and the tools are all checked.

It stops on SIGTERM/SIGINT. On SIGHUP (its launcher died: the launcher's children get one) it
keeps routing while any agent or ground station of the swarm is still present, so they can land
and report, and exits once they have all gone for ``linger`` s (bounded by ``orphan_limit``).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

from swarmctl.bus.config import BusConfig
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.presence import AgentPresence
from swarmctl.bus.security import SessionSecurity
from swarmctl.bus.session import open_bus
from swarmctl.threads import hangup_with_parent


class Router:
    """One router session for swarm `swarm`, listening on `listen`."""

    def __init__(self, swarm: str, listen: tuple[str, ...], status_every: float = 10.0,
                 linger: float = 3.0, orphan_limit: float = 300.0,
                 security: SessionSecurity | None = None) -> None:
        self.keys = SwarmKeys(swarm)
        self.config = BusConfig(mode="router", listen=listen)
        self.security = security
        self.status_every, self.linger, self.orphan_limit = status_every, linger, orphan_limit
        self.stop = threading.Event()
        self.orphaned_at: float | None = None

    def _on_signal(self, signum, _frame) -> None:
        if signum == signal.SIGHUP:
            if self.orphaned_at is None:
                self.orphaned_at = time.monotonic()
                print("router: launcher gone (SIGHUP): routing until the swarm has left",
                      flush=True)
        else:
            self.stop.set()

    def run(self, ready_file: Path | None = None) -> int:
        for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(signum, self._on_signal)
        hangup_with_parent()
        with open_bus(self.config, check=False, what="the swarm's router",
                      security=self.security) as bus:
            bus.token(self.keys.alive_router)
            presence = AgentPresence(bus, self.keys)
            ready = {"listen": list(self.config.listen_endpoints), "pid": os.getpid(),
                     "identity": self.security.identity if self.security else None}
            if ready_file is not None:
                ready_file.write_text(json.dumps(ready) + "\n")
            print(f"ROUTER READY {json.dumps(ready)}", flush=True)
            self._serve(bus, presence)
        return 0

    def _serve(self, bus, presence: AgentPresence) -> None:
        next_status = time.monotonic() + self.status_every
        empty_since: float | None = None
        while not self.stop.wait(0.2):
            now = time.monotonic()
            if now >= next_status:
                next_status = now + self.status_every
                seen = bus.remotes()
                print(f"router: {len(seen.peers)} peer(s), {len(seen.routers)} router(s), "
                      f"agents present {len(presence.alive)}", flush=True)
            if self.orphaned_at is None:
                continue
            anyone = presence.alive or bus.present(self.keys.alive_gcs, timeout=0.2)
            empty_since = None if anyone else (empty_since or now)
            if empty_since is not None and now - empty_since >= self.linger:
                print("router: the swarm has left; exiting", flush=True)
                return
            if now - self.orphaned_at >= self.orphan_limit:
                print(f"router: still {sorted(presence.alive)} present after "
                      f"{self.orphan_limit:g} s without a launcher; exiting", flush=True)
                return
