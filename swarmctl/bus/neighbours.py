"""Latest-value store of the neighbours' states: one subscriber per neighbour key, nothing else.

Zenoh delivers samples on its own threads; each callback decodes, checks the sender, keeps only the
newest state and wakes the control loop. Malformed, foreign or mis-addressed payloads are counted in
``drops`` and ignored (callback exceptions would be printed and swallowed by Zenoh otherwise).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

from swarmctl.bus.codec import AgentState, DecodeError, DropCounter, decode_state
from swarmctl.bus.keys import SwarmKeys


class NeighbourStates:
    """Newest AgentState of each neighbour, with its local receive time.

    ``slots[j]`` is ``None`` or ``(state, rx_perf, rx_wall)``: ``rx_perf`` from
    ``time.perf_counter()`` (latency), ``rx_wall`` from ``time.time()`` (age on the shared
    clock). Replacing a list item is atomic under the GIL, so the control loop reads slots
    without a lock.
    """

    def __init__(self, ids: Sequence[int]) -> None:
        self.ids: tuple[int, ...] = tuple(ids)
        self.index = {nid: j for j, nid in enumerate(self.ids)}
        self.slots: list[tuple[AgentState, float, float] | None] = [None] * len(self.ids)
        self.received = [0] * len(self.ids)
        self.drops = DropCounter()
        # set when every neighbour has a state with t >= need_t: the control loop sets need_t
        # for its tick and sleeps on `complete`, so it wakes once per tick, not once per state
        self.complete = threading.Event()
        self.need_t = float("-inf")
        self._subscribers: list = []

    def offer(self, j: int, payload: object) -> None:
        """Decode one payload that arrived on neighbour j's key; keep it if it is newer."""
        try:
            state = decode_state(payload)
        except DecodeError as exc:
            self.drops.drop(str(exc))
            return
        except Exception as exc:  # never let a payload kill the callback thread silently
            self.drops.drop(f"decoder crashed: {exc!r}")
            return
        if state.id != self.ids[j]:
            self.drops.drop(f"state of agent {state.id} on the key of agent {self.ids[j]}")
            return
        current = self.slots[j]
        if current is not None and state.t < current[0].t:
            return  # out of order: keep the newest
        self.slots[j] = (state, time.perf_counter(), time.time())
        self.received[j] += 1
        if state.t >= self.need_t and self.all_fresh(self.need_t):
            self.complete.set()

    def all_fresh(self, t_min: float) -> bool:
        """Whether every neighbour's newest state was sampled at or after t_min."""
        for slot in self.slots:
            if slot is None or slot[0].t < t_min:
                return False
        return True

    def wait_fresh(self, t_min: float, timeout: float) -> bool:
        """Wait (bounded) until every neighbour has a state sampled at or after t_min."""
        self.need_t = t_min
        self.complete.clear()
        if self.all_fresh(t_min):
            return True
        return self.complete.wait(timeout) if timeout > 0 else False

    def subscribe(self, session, keys: SwarmKeys) -> NeighbourStates:
        for j, nid in enumerate(self.ids):
            self._subscribers.append(
                session.declare_subscriber(keys.state(nid), lambda s, j=j: self.offer(j, s.payload))
            )
        return self

    def close(self) -> None:
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception:  # session already closed
                pass
        self._subscribers.clear()


def subscribe_neighbours(session, keys: SwarmKeys, ids: Sequence[int]) -> NeighbourStates:
    """Subscribe to exactly the state keys of ``ids`` (never the whole swarm)."""
    return NeighbourStates(ids).subscribe(session, keys)
