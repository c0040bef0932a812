"""A pod: K agents in one process (``swarmctl pod S1.json S2.json ...``; opt-in for big
simulations: ``control.agents_per_process``, ``swarmctl run --pod K``).

Each member keeps what makes it an agent: its own settings file, bus session(s) and identity,
vehicle link, records and lifecycle (connect, take-off, landing: a thread each). What they share
is the flight: one control loop on the main thread, one wake-up per tick for all of them. On a
host with many more agents than cores, a process per agent pays on every tick a wake-up, the
cold caches of its own interpreter and its own Zenoh runtime threads; a pod pays them once for K.
The default stays one process per agent, as on real drones, where each has its own computer.

The shared tick runs every member's first half (telemetry, GCS messages, own state out) before
any member's second half (neighbour wait, step, setpoint, record), as the PublishFirst levels
order separate agent processes, so the members' states are out before any member waits. A member
joins the loop once its take-off is done and leaves it when its flight ends (land command,
failsafe, stop request). A member that crashes is started again (it takes over its vehicle in
flight), up to AGENT_RESTARTS times, as the launcher does for an agent process; a stop request
(SIGTERM, SIGINT, SIGHUP, the launcher gone) lands every member.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from swarmctl.agent.loop import Clock, ControlLoop, SystemClock
from swarmctl.agent.scheduling import RealtimeLevels
from swarmctl.agent.settings import AGENT_RESTARTS, AgentError, AgentSettings
from swarmctl.control import tick_index


@dataclass
class _Member:
    loop: ControlLoop
    done: threading.Event = field(default_factory=threading.Event)
    ended: str = ""
    error: BaseException | None = None


class SharedLoop:
    """The pod's control loop: members' ``ControlLoop``s ticked together on the main thread.

    ``fly(loop)`` (a member's thread) blocks until that member's flight ends and returns why
    ('land', 'exit', 'stop'), or raises what its tick raised; ``run(alive)`` (the main thread)
    ticks until ``alive()`` is false and no member flies."""

    # s: the sleeps while no member's neighbours are in grow by `first_step` up to `max_step`
    # (a state found up to max_step late; a pod's wake-up is shared by its members)
    first_step, max_step = 0.0005, 0.002

    def __init__(self, period: float, realtime: RealtimeLevels, clock: Clock | None = None,
                 idle_wait: float = 0.05) -> None:
        self.period = period
        self.realtime = realtime
        self.clock = clock or SystemClock()
        self.idle_wait = idle_wait
        self.members: list[_Member] = []
        self.ticks = self.wakeups = 0
        self._joining: list[_Member] = []
        self._lock = threading.Lock()
        self._wake = threading.Event()

    def fly(self, loop: ControlLoop) -> str:
        if loop.controller.period != self.period:
            raise AgentError(f"pod: a member's control period {loop.controller.period:g} s is "
                             f"not the pod's {self.period:g} s; put agents of one rate in a pod")
        member = _Member(loop)
        with self._lock:
            self._joining.append(member)
        self._wake.set()
        member.done.wait()
        if member.error is not None:
            raise member.error
        return member.ended

    def run(self, alive: Callable[[], bool]) -> None:
        P, clock = self.period, self.clock
        k: int | None = None
        while True:
            self._admit()
            if not self.members:
                if not alive():
                    return
                self._wake.wait(self.idle_wait)
                self._wake.clear()
                k = None  # the next member starts on the next tick, not on missed ones
                continue
            if k is None:
                k = tick_index(clock.time(), P) + 1
            t_k = k * P
            delay = t_k - clock.time()
            if delay > 0:
                clock.sleep(delay)
            start = clock.time()
            self.wakeups += 1
            late = start - t_k
            self.realtime.tick_started(k, late, P, itertools.chain.from_iterable(
                m.loop.neighbours.slots for m in self.members))
            flag = self.realtime.overload_flag
            if not all([m.loop.started(late, flag) for m in self.members]):
                k = tick_index(start, P)
                continue
            self.tick(k, t_k, late)
            k += 1

    def tick(self, k: int, t_k: float, late: float) -> None:
        """Every member's first half, then the second halves in the order the members'
        neighbour states complete, then every member's status and records (``settle``);
        members whose flight ended leave."""
        flying = []
        for m in self.members:
            if m.loop.stopped():
                self._end(m, "stop")
            elif not self._half(m, m.loop.begin, k, t_k):
                flying.append(m)
        self.realtime.computing()
        self._finish_when_ready(flying, k, t_k, late)
        for m in flying:
            if not m.done.is_set():
                self._half(m, m.loop.settle)
        self.realtime.publishing()
        self.ticks += 1
        self.members = [m for m in self.members if not m.done.is_set()]

    def _finish_when_ready(self, pending: list[_Member], k: int, t_k: float,
                           late: float) -> None:
        """Second halves: each member as soon as its neighbours' states are in, so none
        waits behind a member whose neighbours are late, the ready ones in the order their
        newest states came in (the state-to-setpoint time stays short); sleeping only when no
        member is ready, until half a period after t_k, when the rest decide with what they
        have (a stale neighbour holds them)."""
        clock = self.clock
        deadline = t_k + self.period / 2
        step = self.first_step
        while pending:
            ready, waiting = [], []
            for m in pending:
                (ready if m.loop.ready(t_k) else waiting).append(m)
            # oldest newest-state first: the member whose states came in earliest has waited
            # longest, so its setpoint goes first (the longest state-to-setpoint time shrinks)
            ready.sort(key=lambda m: m.loop.newest_state())
            for m in ready:
                self._half(m, m.loop.finish, k, t_k, late, clock.time() - t_k)
            if len(waiting) == len(pending):  # nobody was ready
                left = deadline - clock.time()
                if left <= 0:
                    for m in waiting:
                        self._half(m, m.loop.finish, k, t_k, late, clock.time() - t_k)
                    return
                clock.sleep(min(step, left))
                self.wakeups += 1
                step = min(step + self.first_step, self.max_step)
            pending = waiting

    def _half(self, m: _Member, half: Callable[..., str | None], *args) -> bool:
        """Run one half tick of member m; True when its flight ended (or its tick raised)."""
        try:
            ended = half(*args)
        except Exception as exc:  # the member's thread raises it, as its own loop would
            m.error = exc
            ended = "error"
        if ended:
            self._end(m, ended)
            return True
        return False

    def _end(self, m: _Member, why: str) -> None:
        m.ended = why
        m.done.set()

    def _admit(self) -> None:
        if not self._joining:
            return
        with self._lock:
            joining, self._joining = self._joining, []
        self.members.extend(joining)


def check_pod(settings: Sequence[AgentSettings]) -> None:
    """A pod's members must be distinct agents of one swarm, on one rate and one clock."""
    if not settings:
        raise AgentError("pod: no agent settings given; pass one settings file per member")
    first = settings[0]
    ids = [s.id for s in settings]
    if len(set(ids)) != len(ids):
        raise AgentError(f"pod: agent ids {ids} repeat; give each member once")
    for s in settings[1:]:
        for what, a, b in (("swarm", s.swarm, first.swarm),
                           ("control_period", s.control_period, first.control_period),
                           ("clock_offset", s.clock_offset, first.clock_offset)):
            if a != b:
                raise AgentError(f"pod: agent {s.id}'s {what} {a!r} differs from agent "
                                 f"{first.id}'s {b!r}; a pod's members share them")


def run_pod(settings: Sequence[AgentSettings], out=None) -> int:
    """Run the members until every one has landed (or gave up); returns 0 if all ended
    cleanly, else 1. Pod-level events go to ``out`` (stdout: the launcher's logs/pod-N.log)."""
    from swarmctl.agent.runtime import (
        install_stop_signals,
        new_runtime,
        offset_wall_clock,
        prepare_process,
    )

    check_pod(settings)
    first = settings[0]
    ids = [s.id for s in settings]
    say = _printer(out or sys.stdout, f"pod {ids[0]}-{ids[-1]}")
    if first.clock_offset:
        offset_wall_clock(first.clock_offset)
    prepare_process(max(s.nice for s in settings), say)
    stop = threading.Event()
    install_stop_signals([stop])
    realtime = RealtimeLevels(round(1.0 / first.control_period), say, first.nice)
    shared = SharedLoop(first.control_period, realtime)
    codes: dict[int, int] = {}

    def member(s: AgentSettings) -> None:
        # the pod's loop holds real time for all (the members' own levels stay idle)
        s = replace(s, realtime=0)
        for attempt in range(AGENT_RESTARTS + 1):
            try:
                codes[s.id] = new_runtime(s, shared.fly, stop).run()
                return
            except Exception as exc:  # the runtime logged it in agent-<id>.log
                codes[s.id] = 1
                if stop.is_set() or attempt == AGENT_RESTARTS:
                    say(f"agent {s.id} ended with an error ({exc}); not restarting it")
                    return
                say(f"agent {s.id} crashed ({exc!r}): starting it again to take over its "
                    f"vehicle ({attempt + 1} of {AGENT_RESTARTS})")

    threads = [threading.Thread(target=member, args=(s,), name=f"agent-{s.id}", daemon=True)
               for s in settings]
    say(f"{len(settings)} agents {ids}, one control loop at "
        f"{1.0 / first.control_period:g} Hz")
    if first.realtime:
        realtime.start(first.realtime)
    for t in threads:
        t.start()
    shared.run(alive=lambda: any(t.is_alive() for t in threads))
    for t in threads:
        t.join()
    failed = sorted(i for i, c in codes.items() if c)
    say(f"exit: {shared.ticks} shared ticks, "
        f"{'every agent ended cleanly' if not failed else f'agents {failed} failed'}")
    return 1 if failed or len(codes) < len(settings) else 0


def _printer(out, who: str) -> Callable[[str], None]:
    def say(text: str) -> None:
        now = time.time()
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now))
        print(f"{stamp}.{int(now % 1 * 1000):03d}Z {who}: {text}", file=out, flush=True)

    return say
