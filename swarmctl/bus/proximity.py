"""Who is near: the proximity subscription of collision avoidance, by spatial cell.

The safety filter needs the positions of every vehicle within its sensing radius R, graph
neighbours or not. Subscribing to every agent's state would cost each agent N - 1 messages per
tick; subscribing by place costs only the vehicles actually around it. The horizontal plane
of the swarm frame is cut into square cells of side S, and

* every airborne agent puts its state on the key of the cell it is in,
  ``swarm/<name>/near/<cx>/<cy>/<id>`` with ``cx = floor(x / S)``, ``cy = floor(y / S)``
  (swarmctl/bus/keys.py); the key changes as it flies, nothing is declared per cell;
* every agent subscribes to the 3 x 3 block of cells around its *subscription cell* (one ring
  per cell, ``near/<cx>/<cy>/*``) and moves the block when it has left that cell by more than
  ``hysteresis x S`` (so a vehicle hovering on a cell edge does not re-subscribe every tick):
  three rings are undeclared and three declared per move, the other six stay.

Coverage: the agent is at most ``hysteresis x S`` outside its subscription cell, so every point
within ``(1 - hysteresis) S`` of it lies in the block, and a vehicle's key names the cell of its
actual position: with ``S = R / (1 - hysteresis)`` every vehicle within R is heard. With
``span = 2`` the block is 5 x 5 cells of ``S = R / (2 - hysteresis)`` (same argument, two cells
each side): it hears the vehicles in 6.9 R^2 instead of 11.1 R^2, for 25 rings and moves twice as
often (five rings out, five in). Cells are
horizontal columns in 2D and 3D (3D formations are shallow: a vertical split would add rings and
save few messages). Cost per agent: the vehicles in its block times their publication rate
(the agent decides its own rate: swarmctl/agent/runtime.py).

Publication ticks (:meth:`ProximityStore.due`): an agent that may wait q ticks between two
proximity states puts them on the ticks whose index (shared clock / tick period) is a multiple
of q, never later than q ticks after its previous one. The agents' ticks are aligned on the
shared clock, so every agent with the same q (all those whose nearest non-neighbour is far:
``near_period``) puts in the same tick, and the router forwards a cell's states to each
subscriber together: fewer, fuller TCP segments, fewer wake-ups at the receivers and the router.

Received states are kept newest-per-id; the own echo is skipped, and payloads that are not
states, states whose id is not the key's (a forged or misrouted key), and states sampled more
than ``max_ahead`` s in the future are counted in ``drops`` and ignored. A vehicle not heard for
``forget_after`` s is forgotten (it left the block, landed or stopped). The store reads no
clock: the caller passes the shared-clock time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from swarmctl.bus.codec import AgentState, DecodeError, DropCounter, decode_state
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys

Cell = tuple[int, int]


def cell_of(x: float, y: float, size: float) -> Cell:
    """The cell (floor(x / size), floor(y / size)) of a horizontal position."""
    return math.floor(x / size), math.floor(y / size)


def block(cell: Cell, span: int = 1) -> list[Cell]:
    """The (2 span + 1)^2 cells around `cell`, itself included (row by row)."""
    cx, cy = cell
    steps = range(-span, span + 1)
    return [(cx + a, cy + b) for b in steps for a in steps]


class ProximityStore:
    """The states of the vehicles around one agent, through a bus port (swarmctl.bus.session.Bus
    or anything with ``ring(key, depth)`` and ``put(key, payload)``).

    ``radius``: the sensing radius R [m] every vehicle within which is heard (module docstring).
    """

    def __init__(self, keys: SwarmKeys, own_id: int, radius: float, hysteresis: float = 0.1,
                 depth: int = 64, forget_after: float = 10.0, max_ahead: float = 1.0,
                 span: int = 1) -> None:
        if not (math.isfinite(radius) and radius > 0):
            raise BusError(f"proximity: sensing radius must be > 0 m, got {radius!r}")
        if not 0 <= hysteresis < 0.5:
            raise BusError(f"proximity: hysteresis must be in [0, 0.5), got {hysteresis!r}")
        self.keys, self.own_id, self.radius = keys, int(own_id), float(radius)
        if span not in (1, 2):
            raise BusError(f"proximity: span must be 1 (3 x 3 cells) or 2 (5 x 5), got {span!r}")
        self.hysteresis, self.span = hysteresis, span
        self.cell_size = self.radius / (span - hysteresis)
        self.depth, self.forget_after, self.max_ahead = depth, forget_after, max_ahead
        self.states: dict[int, AgentState] = {}
        self.drops = DropCounter()
        self.cell: Cell | None = None  # the subscription cell (centre of the block)
        self.rings: dict[Cell, object] = {}
        self.moves = 0  # subscription moves (cost accounting)
        self.received = 0  # states taken from the rings, own echo excluded
        self.published = 0
        self._bus = None
        self._last_tick: int | None = None  # tick index of the last own proximity state

    # ---------------------------------------------------------------- subscription
    def attach(self, bus) -> ProximityStore:
        """Use `bus` from now on (its session closes whatever rings are left)."""
        self._bus = bus
        return self

    def wants_move(self, x: float, y: float) -> Cell | None:
        """The new subscription cell if (x, y) is more than the hysteresis outside the current
        one (or there is none yet), else None."""
        cell = cell_of(x, y, self.cell_size)
        if self.cell is None:
            return cell
        if cell == self.cell:
            return None
        s, h = self.cell_size, self.hysteresis * self.cell_size
        cx, cy = self.cell
        inside = (cx * s - h <= x <= (cx + 1) * s + h) and (cy * s - h <= y <= (cy + 1) * s + h)
        return None if inside else cell

    def move(self, x: float, y: float) -> bool:
        """Keep the block around (x, y): subscribe to the cells it gains, undeclare the cells
        it loses. True when it moved."""
        cell = self.wants_move(x, y)
        if cell is None:
            return False
        if self._bus is None:
            raise BusError("proximity: attach(bus) before moving the subscription")
        wanted = set(block(cell, self.span))
        for old in [c for c in self.rings if c not in wanted]:
            self.rings.pop(old).close()
        for c in block(cell, self.span):
            if c not in self.rings:
                self.rings[c] = self._bus.ring(self.keys.near_cell(c), self.depth)
        self.cell = cell
        self.moves += 1
        return True

    def close(self) -> None:
        """Undeclare every ring (the store can be attached and moved again)."""
        for ring in self.rings.values():
            ring.close()
        self.rings.clear()
        self.cell = None

    # ---------------------------------------------------------------- publication
    def due(self, t: float, period: float, tick: float) -> bool:
        """Whether the own state goes on the proximity keys in the tick sampled at `t` (shared
        clock, ticks `tick` s apart and aligned to k x tick), when it may wait at most `period`
        s (Avoid.publish_period, tick-aligned: half a tick early). With q = ceil(period / tick -
        1/2) ticks (at least 1), it is due on the first tick whose index is a multiple of q
        after the previous publication: at most q ticks after it, as a plain "q ticks since the
        last" rule, and on the same ticks as every other agent with the same q (module
        docstring). True also marks the tick as published."""
        n = round(t / tick)
        q = max(1, math.ceil(period / tick - 0.5))
        last = self._last_tick
        if last is not None and n // q <= last // q:
            return False
        self._last_tick = n
        return True

    def publish(self, payload: bytes, position: Iterable[float]) -> str:
        """Put the own state (an encoded AgentState) on the key of the cell `position` is in;
        returns the key."""
        x, y = tuple(position)[:2]
        key = self.keys.near(cell_of(x, y, self.cell_size), self.own_id)
        self._bus.put(key, payload)
        self.published += 1
        return key

    # ---------------------------------------------------------------- reception
    def offer(self, key: str, payload: bytes, now: float) -> None:
        """One message from a ring: keep it if it is a newer state of the key's agent."""
        tail = key.rpartition("/")[2]
        if tail == str(self.own_id):
            return  # the own echo (the session hears its own puts)
        try:
            state = decode_state(payload)
        except DecodeError as exc:
            self.drops.drop(f"proximity: {exc}")
            return
        where = self.keys.near_of(key)
        if where is None or where[1] != state.id:
            self.drops.drop(f"proximity: state of agent {state.id} on the key {key}")
            return
        if state.t > now + self.max_ahead:
            self.drops.drop(f"proximity: state of agent {state.id} sampled more than "
                            f"{self.max_ahead:g} s in the future of this clock")
            return
        self.received += 1
        current = self.states.get(state.id)
        if current is None or state.t >= current.t:
            self.states[state.id] = state

    def poll(self, now: float) -> int:
        """Drain every ring into the store; returns the messages taken."""
        taken = 0
        for ring in self.rings.values():
            while (msg := ring.take()) is not None:
                self.offer(msg[0], msg[1], now)
                taken += 1
        return taken

    def nearby(self, now: float) -> list[AgentState]:
        """The newest state of every vehicle heard within ``forget_after`` s (others are
        forgotten)."""
        horizon = now - self.forget_after
        old = [i for i, st in self.states.items() if st.t < horizon]
        for i in old:
            del self.states[i]
        return list(self.states.values())

    def sense(self, position: Iterable[float] | None, now: float) -> list[AgentState]:
        """One tick's look around: move the block with the own `position` (if known), drain
        the rings, return :meth:`nearby`."""
        if position is not None:
            x, y = tuple(position)[:2]
            self.move(x, y)
        self.poll(now)
        return self.nearby(now)
