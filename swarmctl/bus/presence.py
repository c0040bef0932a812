"""Presence through Zenoh liveliness tokens (``swarm/<name>/alive/...``).

A token disappears when its session closes or its process dies, so presence needs no heartbeats.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

from swarmctl.bus.keys import SwarmKeys


def declare_alive(session, key: str):
    """Declare this process's liveliness token; undeclare it (or close the session) to leave."""
    return session.liveliness().declare_token(key)


class AgentPresence:
    """The set of agent ids whose liveliness token is currently alive (history included)."""

    def __init__(self, session, keys: SwarmKeys) -> None:
        import zenoh

        self._keys = keys
        self._alive: set[int] = set()
        self._lock = threading.Lock()
        self.changed = threading.Event()

        def on_sample(sample) -> None:
            aid = keys.agent_of(str(sample.key_expr))
            if aid is None:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add(aid)
                else:
                    self._alive.discard(aid)
            self.changed.set()

        self._sub = session.liveliness().declare_subscriber(
            keys.alive_agents, on_sample, history=True
        )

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
        try:
            self._sub.undeclare()
        except Exception:
            pass


def gcs_alive(session, keys: SwarmKeys, timeout: float = 1.0) -> bool:
    """Whether a ground station's liveliness token is present (a bounded liveliness query)."""
    replies = session.liveliness().get(keys.alive_gcs, timeout=timeout)
    return any(reply.ok is not None for reply in replies)
