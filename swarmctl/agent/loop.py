"""The agent's control loop: ticks aligned to k * period on the shared clock, around the step
function of swarmctl/agent/tick.py.

Each tick: wake at k * period -> read telemetry and the GCS's messages -> publish the own state
-> wait (bounded: half a period) for every neighbour's state of this tick -> step -> send the
setpoint -> record. A tick that starts over a period late is skipped, not run late (the host was
busy; catching up would send stale decisions), and counted in ``overruns``.

Time comes from an injected ``Clock`` (wall time for tick alignment, stamps and latencies, sleep),
so tests drive the loop with a fake clock, bus and vehicle. A tick reads the clock six times
(before its sleep, start, published, after the neighbour wait, sent) and wakes once for its
start, plus the neighbour wait's sleeps when their states are not in yet.
"""

from __future__ import annotations

import time as _time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from swarmctl.agent.records import TickLog
from swarmctl.agent.scheduling import RealtimeLevels
from swarmctl.agent.tick import Controller, TickInput
from swarmctl.control import tick_index

_ZERO = (0.0, 0.0, 0.0)


class Clock(Protocol):
    def time(self) -> float: ...  # the shared wall clock (tick alignment, stamps, latencies)
    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """The process's clock: wall time (shared with the other hosts via NTP)."""

    def __init__(self) -> None:
        self.time, self.sleep = _time.time, _time.sleep


class VehiclePort(Protocol):
    """What the loop needs of swarmctl.link.vehicle.Vehicle."""

    position: tuple[float, float, float] | None
    position_time: float
    velocity: tuple[float, float, float]

    def poll(self) -> int: ...
    def send_velocity(self, vx: float, vy: float, vz: float) -> bool: ...


class NeighbourPort(Protocol):
    """What the loop needs of swarmctl.bus.neighbours.NeighbourStates."""

    slots: list

    def wait_fresh(self, t_min: float, timeout: float,
                   give_up_before: float = float("-inf")) -> bool: ...


class ProximityPort(Protocol):
    """What the loop needs of swarmctl.bus.proximity.ProximityStore."""

    published: int  # own states put on the proximity keys so far
    received: int  # other vehicles' states taken so far

    def sense(self, position: tuple[float, float, float] | None, now: float) -> list: ...


@dataclass
class LoopStats:
    """The loop's own measurements (the controller counts the control-law events)."""

    overruns: int = 0
    latency_last: float = 0.0
    latency_window: float = 0.0  # max since the last status
    # bounded (an hour at 50 Hz): the exit summary's percentiles without unbounded growth
    latencies: deque = field(default_factory=lambda: deque(maxlen=180_000))
    lateness: deque = field(default_factory=lambda: deque(maxlen=180_000))


@dataclass
class ControlLoop:
    """Runs ticks until the controller stops flying (land / exit / LAND mode) or ``stopped()``.

    ``drain()`` hands the GCS's waiting messages to the controller; ``publish(t, pose)`` sends
    the own state stamped t (also on the pose key when ``pose``); ``status()`` is called every
    tick and decides itself whether a status is due (True: one went out, rows are flushed).
    ``proximity`` (collision avoidance): the other vehicles sensed near, for the step."""

    controller: Controller
    clock: Clock
    vehicle: VehiclePort
    neighbours: NeighbourPort
    publish: Callable[[float, bool], None]
    drain: Callable[[], None]
    status: Callable[[], bool]
    stopped: Callable[[], bool]
    log: Callable[[str], None]
    records: TickLog
    realtime: RealtimeLevels
    pose_every: int = 1
    proximity: ProximityPort | None = None
    stats: LoopStats = field(default_factory=LoopStats)
    _own: tuple[float, float, float] | None = field(default=None, init=False, repr=False)
    _published: float = field(default=0.0, init=False, repr=False)

    def run(self) -> str:
        """Fly; returns why it ended: 'land', 'exit' or 'stop'."""
        P = self.controller.period
        clock = self.clock
        k = tick_index(clock.time(), P)
        while True:
            t_k = k * P
            delay = t_k - clock.time()
            if delay > 0:
                clock.sleep(delay)
            start = clock.time()
            late = start - t_k
            self.realtime.tick_started(k, late, P, self.neighbours.slots)
            if not self.started(late, self.realtime.overload_flag):
                k = tick_index(start, P)
                continue
            if self.stopped():
                return "stop"
            ended = self.tick(k, t_k, late)
            if ended:
                return ended
            k += 1

    def started(self, late: float, overload_flag: int) -> bool:
        """Account for a tick's start `late` s after its time; False: skip it (over a period
        late: counted in ``overruns``)."""
        self.controller.overload_flag = overload_flag
        if late > self.controller.period:
            self.stats.overruns += 1
            return False
        return True

    def tick(self, k: int, t_k: float, late: float) -> str | None:
        """One tick at t_k = k * period; returns why flying ended, or None."""
        ended = self.begin(k, t_k) or self.finish(k, t_k, late, self._published)
        if not ended:
            self.settle()
        return ended

    def begin(self, k: int, t_k: float) -> str | None:
        """The tick's first half: telemetry, the GCS's messages, the own state out; returns
        why flying ended, or None. A pod (swarmctl/agent/pod.py) runs every member's first half
        before any second half, as the PublishFirst levels order separate processes."""
        ctl, v = self.controller, self.vehicle
        v.poll()
        self.drain()
        if ctl.stop_flying:
            return "land" if ctl.land_requested else "exit"
        self._own = v.position
        self.publish(t_k, k % self.pose_every == 0)
        self._published = self.clock.time() - t_k
        return None

    def ready(self, t_k: float) -> bool:
        """Whether every neighbour's state for tick t_k is in (or given up on), without
        waiting: what the neighbour wait of ``finish`` would find now."""
        ctl = self.controller
        return self.neighbours.wait_fresh(t_k - ctl.period / 2, 0.0,
                                          give_up_before=t_k - ctl.stale_after)

    def newest_state(self) -> float:
        """When (wall clock) the newest neighbour state came in; -inf: none yet."""
        return max((sl[2] for sl in self.neighbours.slots if sl is not None),
                   default=float("-inf"))

    def finish(self, k: int, t_k: float, late: float, elapsed: float) -> str | None:
        """The tick's second half, ``elapsed`` s after t_k: wait (until t_k + half a period at
        most) for the neighbours, step, send, record; returns why flying ended, or None."""
        ctl, clock, v = self.controller, self.clock, self.vehicle
        own, published = self._own, self._published
        self.realtime.computing()
        half = ctl.period / 2
        self.neighbours.wait_fresh(t_k - half, half - elapsed,
                                   give_up_before=t_k - ctl.stale_after)
        snapshot = list(self.neighbours.slots)
        now = clock.time()
        nearby = self.proximity.sense(own, now) if self.proximity is not None else ()
        d = ctl.step(TickInput(t_k, k, now, own, v.position_time, snapshot, v.velocity,
                               nearby))
        for event in d.events:
            self.log(event)
        if d.land:
            return "land"
        v.send_velocity(*d.v)
        sent = clock.time() - t_k
        latency = self._latency(t_k + sent, snapshot)
        self.stats.lateness.append(late)
        near = self.proximity
        self.records.add((t_k, k, own or _ZERO, d.v, d.mode_seq, d.hold, d.speed_clipped,
                          d.fence_clipped, latency, late, published, sent, d.ages, d.avoided,
                          d.avoid_infeasible, d.nearest, near.published if near else 0,
                          near.received if near else 0))
        return None

    def settle(self) -> None:
        """After the setpoint: the status when one is due and the records' flush. A pod
        settles every member after all have sent, so no member's setpoint waits for another's
        status and CSV rows."""
        if self.status():
            self.records.flush()  # readers (GCS, tests) see rows within one status period
        self.realtime.publishing()  # the next tick starts at the higher level

    def _latency(self, sent: float, snapshot: list) -> float:
        """Newest neighbour state received -> setpoint sent at ``sent`` (both on the wall
        clock; NaN: no neighbour state yet)."""
        newest = max((sl[2] for sl in snapshot if sl is not None), default=None)
        if newest is None:
            return float("nan")
        latency = sent - newest
        s = self.stats
        s.latency_last = latency
        s.latency_window = max(s.latency_window, latency)
        s.latencies.append(latency)
        return latency
