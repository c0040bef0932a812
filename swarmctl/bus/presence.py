"""Presence through Zenoh liveliness tokens (``swarm/<name>/alive/...``).

A token disappears when its session closes or its process dies, so presence needs no heartbeats.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

from swarmctl.bus.keys import SwarmKeys


class AgentPresence:
    """The set of agent ids whose liveliness token is currently alive (history included), on a
    swarmctl.bus.session.Bus; ``changed`` is set on every change."""

    def __init__(self, bus, keys: SwarmKeys) -> None:
        self._alive: set[int] = set()
        self._lock = threading.Lock()
        self.changed = threading.Event()

        def on_change(key: str, alive: bool) -> None:
            aid = keys.agent_of(key)
            if aid is None:
                return
            with self._lock:
                if alive:
                    self._alive.add(aid)
                else:
                    self._alive.discard(aid)
            self.changed.set()

        self._watch = bus.watch_presence(keys.alive_agents, on_change)

    @property
    def alive(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._alive)

    def wait_for(self, ids: Iterable[int], timeout: float) -> frozenset[int]:
        """Wait (bounded) until every id in ``ids`` is alive; return the ids still missing."""
        wanted = frozenset(ids)
        deadline = time.monotonic() + timeout
        while True:
            missing = wanted - self.alive
            remaining = deadline - time.monotonic()
            if not missing or remaining <= 0:
                return missing
            self.changed.clear()
            self.changed.wait(min(remaining, 0.2))

    def close(self) -> None:
        self._watch.close()
