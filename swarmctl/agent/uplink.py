"""The agent's side of the swarm bus: its session(s), publishers, neighbour rings, proximity
cells, the mode and command inboxes, and the count of malformed payloads it dropped.

The runtime (swarmctl/agent/runtime.py) owns the lifecycle; this module owns what the agent says
on the bus and what it hears there. Callbacks only decode and queue: the control loop drains the
inboxes on its own thread, so the controller is never touched by a Zenoh thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections import deque

from swarmctl.agent.records import EventLog, Throttled
from swarmctl.agent.settings import AgentSettings
from swarmctl.bus.codec import DecodeError, decode_command, decode_mode
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.neighbours import NeighbourStates
from swarmctl.bus.policy import agent_identity
from swarmctl.bus.proximity import ProximityStore
from swarmctl.bus.security import SessionSecurity
from swarmctl.bus.session import Bus, connect


class Uplink:
    """What agent ``settings.id`` publishes and subscribes to; open with ``open(closing)``."""

    def __init__(self, settings: AgentSettings, log: EventLog, flood: Throttled) -> None:
        self.s = settings
        self.keys = SwarmKeys(settings.swarm)
        self.log, self.flood = log, flood
        self.mode_inbox: deque = deque()
        self.cmd_inbox: deque = deque()
        self.drops = 0  # malformed mode/command payloads (neighbour drops are counted apart)
        self.bus: Bus | None = None
        self.neighbours: NeighbourStates | None = None
        av = settings.avoidance
        # the vehicles around this one (collision avoidance), by spatial cell
        self.proximity = ProximityStore(self.keys, settings.id, av.radius(settings.max_speed),
                                        max_ahead=1.0) if av.on else None

    def open(self, closing: contextlib.ExitStack) -> float:
        """Open the session, the publishers, subscriptions and liveliness token, then the
        proximity keys; returns the seconds the session took to open."""
        t0 = time.perf_counter()
        security = self._security()
        self.bus = bus = connect(self.s.bus, what=f"agent {self.s.id}", security=security)
        closing.callback(bus.close)
        opened = time.perf_counter() - t0
        keys, i = self.keys, self.s.id
        self.state_pub = bus.publisher(keys.state(i), express=True)
        self.status_pub = bus.publisher(keys.status(i))
        self.pose_pub = bus.publisher(keys.pose(i))
        # polled rings: no Python thread wakes per neighbour sample (docs/bus.md)
        self.neighbours = NeighbourStates(self.s.row.neighbours).subscribe(bus, keys, polled=True)
        bus.subscribe(keys.mode, self._on_mode)
        bus.subscribe(keys.cmd_all, self._on_command)
        bus.subscribe(keys.agent_cmd(i), self._on_command)
        bus.token(keys.alive_agent(i))
        self.log(f"bus {self.s.bus.mode} open in {opened * 1e3:.1f} ms, "
                 f"neighbours {list(self.s.row.neighbours)}, "
                 + (f"authenticated as {security.identity}" if security else "NO authentication"))
        self._open_proximity(closing)
        return opened

    def _security(self, second_session: bool = False) -> SessionSecurity | None:
        """This agent's SessionSecurity (identity agent-<id>, docs/security.md), or None. A
        second session of the same identity gets its own Zenoh id: a fixed id is this agent's
        main session's, and Zenoh refuses a second session with it."""
        if self.s.credentials is None:
            return None
        sec = SessionSecurity.load(agent_identity(self.s.id), self.s.credentials)
        if second_session and sec.credentials is not None:
            sec = dataclasses.replace(sec, credentials=dataclasses.replace(sec.credentials,
                                                                           zid=None))
        return sec

    def _open_proximity(self, closing: contextlib.ExitStack) -> None:
        """The proximity keys' session: the agent's own, or (peer mesh) a client of the
        router: in the mesh an agent links only to its graph neighbours and the router does
        not forward between peers, so states of other nearby vehicles come through a client
        session (docs/flight-safety.md)."""
        if self.proximity is None:
            return
        cfg = self.s.avoidance.bus
        bus = self.bus
        if cfg is not None:
            bus = connect(cfg, what=f"agent {self.s.id} (proximity keys)",
                          security=self._security(second_session=True))
            closing.callback(bus.close)
        self.proximity.attach(bus)
        self.log(f"collision avoidance on: d_safe {self.s.avoidance.d_safe:g} m, sensing "
                 f"radius {self.proximity.radius:.1f} m (cells of "
                 f"{self.proximity.cell_size:.1f} m), "
                 f"{'own session' if cfg is None else 'client session ' + str(list(cfg.connect))}")

    def _on_mode(self, _key: str, payload: bytes) -> None:
        self._queue(self.mode_inbox, decode_mode, payload, "mode")

    def _on_command(self, _key: str, payload: bytes) -> None:
        self._queue(self.cmd_inbox, decode_command, payload, "command")

    def _queue(self, inbox: deque, decode, payload: bytes, what: str) -> None:
        """Decode on the Zenoh thread and queue for the control loop; count what is malformed."""
        try:
            inbox.append(decode(payload))
        except DecodeError as exc:
            self.drops += 1
            self.flood(f"bad {what}", f"dropped a malformed {what} payload: {exc}")

    def query_current_mode(self) -> None:
        """Ask the GCS for the mode in force and queue its answer (none is normal: the swarm
        may start before its GCS)."""
        try:
            replies = self.bus.query(self.keys.mode, timeout=self.s.mode_query_timeout)
        except Exception as exc:
            self.log(f"no current mode available ({exc!r}); starting with "
                     f"{self.s.initial_command!r}")
            return
        for payload in replies:
            try:
                mode = decode_mode(payload)
            except DecodeError as exc:
                self.drops += 1
                self.log(f"dropped a malformed current-mode reply: {exc}")
                continue
            self.mode_inbox.append(mode)
            self.log(f"current mode from the GCS: {mode.name!r} seq {mode.seq}")

    def publish_state(self, payload: bytes, position, pose: bool, near: bool) -> None:
        """An encoded state to the neighbours; also on the pose key (the GCS) and the
        proximity cells when asked."""
        self.state_pub.put(payload)
        if pose:
            self.pose_pub.put(payload)
        if near and self.proximity is not None:
            self.proximity.publish(payload, position)

    def publish_status(self, payload: bytes) -> None:
        if self.bus is not None:
            self.status_pub.put(payload)

    def dropped(self) -> int:
        """Malformed or refused payloads of every kind this agent dropped."""
        drops = self.drops + (self.proximity.drops.total if self.proximity else 0)
        return drops + (self.neighbours.drops.total if self.neighbours else 0)
