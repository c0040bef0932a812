"""Latest-value store of the neighbours' states: one subscriber per neighbour key, nothing else.

Two ways to receive (``subscribe(..., polled=...)``):

* polled (the agent's default): each subscriber is a ring (``Bus.ring``) that Zenoh's own
  receive thread fills without touching Python; the control loop drains them (``poll``) while it
  waits for the tick's states (``wait_fresh`` sleeps in short, growing steps). No Python thread
  wakes per sample: a callback subscriber costs a thread switch and a GIL hand-over per sample,
  which dominates an agent's CPU in a big swarm (docs/performance.md).
* callbacks: Zenoh calls ``offer`` on a Python thread per subscriber and the callback that
  completes the set wakes the loop once per tick (lowest latency, highest CPU).

Either way each payload is decoded, its sender checked, and only the newest state kept.
Malformed, foreign or mis-addressed payloads, and states sampled further in the future than
``max_ahead`` s (a wrong clock or a forged stamp: newest-wins would keep one forever), are counted
in ``drops`` and ignored. States that never reached the store (lost in transit, or overwritten in
a full ring before the loop drained it) show as gaps in a neighbour's sequence numbers: ``missed``.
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

    def __init__(self, ids: Sequence[int], max_ahead: float = 1.0) -> None:
        self.ids: tuple[int, ...] = tuple(ids)
        self.max_ahead = max_ahead
        self.missed = 0
        self.index = {nid: j for j, nid in enumerate(self.ids)}
        self.slots: list[tuple[AgentState, float, float] | None] = [None] * len(self.ids)
        self.received = [0] * len(self.ids)
        self.drops = DropCounter()
        # set when every neighbour has a state with t >= need_t: the control loop sets need_t
        # for its tick and sleeps on `complete`, so it wakes once per tick, not once per state
        self.complete = threading.Event()
        self.need_t = float("-inf")
        self.give_up_before = float("-inf")
        self._rings: list[tuple[int, object]] = []  # (j, Ring) when polled
        self.polls = 0  # wake-ups spent polling (cost accounting)
        self.expect = 0.001  # s: how long a tick's set usually takes to complete
        self.misses = 0.0  # running share of waits whose first look came too early

    def offer(self, j: int, payload: object, now: float | None = None,
              rx_perf: float | None = None) -> None:
        """Decode one payload that arrived on neighbour j's key; keep it if it is newer.
        ``now`` / ``rx_perf``: when it was taken (time.time(), time.perf_counter(); read here
        when not given — a poll reads them once for everything it drains)."""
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
        if now is None:
            now, rx_perf = time.time(), time.perf_counter()
        if state.t > now + self.max_ahead:
            # one reason text per neighbour, not per value: the reasons stay few under a flood
            self.drops.drop(f"state of agent {state.id} sampled more than {self.max_ahead:g} s "
                            "in the future of this clock")
            return
        current = self.slots[j]
        if current is not None:
            if state.t < current[0].t:
                return  # out of order: keep the newest
            if state.seq > current[0].seq + 1:
                self.missed += state.seq - current[0].seq - 1
        self.slots[j] = (state, rx_perf, now)
        self.received[j] += 1
        if state.t >= self.need_t and self.all_fresh(self.need_t, self.give_up_before):
            self.complete.set()

    def all_fresh(self, t_min: float, give_up_before: float = float("-inf")) -> bool:
        """Whether every neighbour's newest state was sampled at or after t_min, not counting
        neighbours silent since before `give_up_before` (stale: waiting for them is futile)."""
        for slot in self.slots:
            if slot is None:
                if give_up_before == float("-inf"):
                    return False
            elif give_up_before <= slot[0].t < t_min:
                return False
        return True

    def poll(self) -> int:
        """Drain the ring subscribers (polled mode) into the slots; returns the samples taken."""
        taken = 0
        now = rx_perf = None
        for j, ring in self._rings:
            while (msg := ring.take()) is not None:
                if now is None:
                    now, rx_perf = time.time(), time.perf_counter()
                self.offer(j, msg[1], now, rx_perf)
                taken += 1
        return taken

    def wait_fresh(self, t_min: float, timeout: float, give_up_before: float = float("-inf"),
                   min_step: float = 0.001, max_step: float = 0.004) -> bool:
        """Wait (bounded) until every neighbour has a state sampled at or after t_min, except
        those never heard or silent since before `give_up_before` (a stale neighbour holds the
        agent anyway, and waiting for it costs polls every tick while a big swarm takes off).

        Polled mode: the first sleep is the usual time the set takes to complete (`expect`),
        later ones grow from min_step to max_step, so a tick costs one or two wake-ups when
        the neighbours are on time and few more when they are late. `expect` grows when the
        first look misses and shrinks by 10 % when it finds the set complete, as long as under
        10 % of first looks miss: a first look that always succeeds says nothing about how long
        the states waited (a grow-only delay lets them wait most of a period), while in a big
        swarm the states' arrival varies so much that probing earlier mostly misses, and the
        extra looks overload the host (docs/performance.md).
        """
        self.need_t, self.give_up_before = t_min, give_up_before
        self.complete.clear()
        if self._rings:
            self.poll()
        if self.all_fresh(t_min, give_up_before):
            return True
        if timeout <= 0:
            return False
        if not self._rings:
            return self.complete.wait(timeout)
        start = time.monotonic()
        deadline = start + timeout
        # a wake-up is expensive in a crowded host's cold caches: sleep about the usual
        # completion time at once rather than poll early
        step, later = max(min_step, self.expect), min_step
        first = True
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            time.sleep(min(step, left))
            self.polls += 1
            self.poll()
            if self.all_fresh(t_min, give_up_before):
                if first:
                    self.misses *= 0.95
                    # complete at the first look, maybe for a while: look a little earlier
                    # next time, while early looks rarely miss (each miss costs more looks)
                    if self.misses < 0.1:
                        self.expect *= 0.9
                else:
                    self.expect += 0.2 * (time.monotonic() - start - self.expect)
                return True
            if first:
                self.misses = 0.95 * self.misses + 0.05
            first = False
            step, later = later, min(max_step, later * 1.5)

    def add_ring(self, j: int, ring) -> None:
        """Poll ``ring`` (anything with ``take() -> (key, payload) | None``, such as a
        swarmctl.bus.session.Ring) for neighbour ``ids[j]``'s states."""
        self._rings.append((j, ring))

    def subscribe(self, bus, keys: SwarmKeys, polled: bool = False) -> NeighbourStates:
        """Subscribe on ``bus`` (a swarmctl.bus.session.Bus) to exactly the neighbours' state
        keys; the bus undeclares them when it closes."""
        for j, nid in enumerate(self.ids):
            if polled:
                # a few samples deep: a malformed payload cannot hide the good state behind it
                self.add_ring(j, bus.ring(keys.state(nid), 4))
            else:
                bus.subscribe(keys.state(nid), lambda _key, payload, j=j: self.offer(j, payload))
        return self


def subscribe_neighbours(bus, keys: SwarmKeys, ids: Sequence[int],
                         polled: bool = False) -> NeighbourStates:
    """Subscribe to exactly the state keys of ``ids`` (never the whole swarm)."""
    return NeighbourStates(ids).subscribe(bus, keys, polled)
