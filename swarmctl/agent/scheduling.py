"""OS scheduling of one agent process: niceness, the two real-time levels of a tick, and the
overload watch that takes a swarm out of real-time scheduling when the host cannot keep up.

``RealtimeLevels`` is what the control loop talks to; it combines the pieces below. Why the
swarm uses real-time scheduling at all, and what it buys, is in docs/runtime.md.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence

from swarmctl.agent.tick import OVERLOADED
from swarmctl.threads import realtime, renice, thread_ids


def lower_priority(nice: int) -> str:
    """Run this process at niceness `nice` (at least; never raised back); returns what took
    effect, for the log.

    Linux niceness is per thread (so every existing thread gets it; Zenoh's threads created
    later inherit it), and with autogroup scheduling it only ranks threads *inside* one
    session's group, so an agent that leads its own session also lowers its group's nice. Only a
    session leader touches its group: an agent run from a shell must not renice the shell's
    session. The launcher does both right after the fork; this covers agents started otherwise.
    """
    return renice(os.getpid(), nice, group=os.getsid(0) == os.getpid())


class OverloadWatch:
    """Under real-time scheduling, whether the host keeps up: more than `limit` of a window's
    due ticks (`window` of them, 1 s in flight) missed (the loop started over a period late and
    skipped them), in `sustain` windows running, means the real-time agents together want more
    CPU than there is, which starves the ordinary processes (the GCS, the launcher). The agent
    then goes back to ordinary scheduling, for good, and its neighbours follow.

    Missed rather than late ticks, because under round-robin scheduling the agents that wake
    last on each tick are late on every tick, overloaded host or not."""

    def __init__(self, window: int, limit: float = 0.25, sustain: int = 2) -> None:
        self.window, self.limit, self.sustain = max(1, window), limit, max(1, sustain)
        self.due = self.missed = 0
        self.bad_windows = 0  # consecutive windows over the limit

    def tick(self, late: float, period: float) -> str | None:
        """Count one loop start `late` s after its tick (over a period late, the loop skips
        every tick already past); returns why to leave real-time scheduling, at most once a
        window."""
        skipped = int(late // period) + 1 if late > period else 0
        self.due += max(1, skipped)
        self.missed += skipped
        if self.due < self.window:
            return None
        missed, due, self.due, self.missed = self.missed, self.due, 0, 0
        if missed <= self.limit * due:
            self.bad_windows = 0
            return None
        self.bad_windows += 1
        if self.bad_windows < self.sustain:
            return None
        return (f"{missed} of the last {due} ticks missed (started over a period late), over "
                f"{self.limit:.0%} in {self.bad_windows} window"
                f"{'s' if self.bad_windows > 1 else ''} running")


class PublishFirst:
    """Two real-time levels for one tick, under the launcher's SCHED_RR priority p: the main
    thread reads its telemetry and publishes its state at p + 1 (as do its Zenoh threads,
    which deliver the neighbours' states), then waits for the neighbours, commands and sends
    its setpoint at p. All agents wake on the same tick, so on a crowded host every agent
    publishes before any computes: when one polls, its neighbours' states are already in.
    Costs two sched_setparam calls a tick."""

    def __init__(self, priority: int) -> None:
        self.low, self.high = os.sched_param(priority), os.sched_param(priority + 1)
        main = threading.get_native_id()
        for tid in thread_ids(os.getpid()):
            if tid != main:
                os.sched_setscheduler(tid, os.SCHED_RR, self.high)

    def publishing(self) -> None:
        os.sched_setparam(0, self.high)

    def computing(self) -> None:
        os.sched_setparam(0, self.low)


class RealtimeLevels:
    """The control loop's view of real-time scheduling.

    Real time is on from take-off when the settings ask for it (``start``), or from the moment
    someone else (the launcher, once the whole swarm is airborne) puts this process under
    SCHED_RR — looked at once a second. While on, every tick is counted by an OverloadWatch, the
    tick runs on the PublishFirst levels, and the agent leaves real time for good when it is
    overloaded or a neighbour's state says that neighbour left (one agent leaving alone would
    starve under the others, so the flag spreads across the formation graph).
    """

    def __init__(self, ticks_per_second: int, log: Callable[[str], None], nice: int = 0) -> None:
        self.per_second = max(1, ticks_per_second)
        self.log = log
        self.nice = nice
        self.on = False
        self.overload_flag = 0  # OVERLOADED once it left real time
        self.watch: OverloadWatch | None = None
        self.first: PublishFirst | None = None

    def start(self, priority: int) -> None:
        """Ask for SCHED_RR at `priority` now (a standalone agent's settings.realtime)."""
        said = realtime(os.getpid(), priority)
        self.log(f"scheduling: {said}")
        if said.startswith("SCHED_RR"):
            self.engage()

    def engage(self, publish_first: bool = True) -> None:
        """Real time is in effect: watch the ticks (and run them on the PublishFirst levels)."""
        self.on = True
        self.watch = OverloadWatch(self.per_second)
        if not publish_first:
            return
        try:
            self.first = PublishFirst(os.sched_getparam(0).sched_priority)
            self.log(f"publish-first: state out at priority {self.first.high.sched_priority}, "
                     f"command at {self.first.low.sched_priority}")
        except OSError as exc:
            self.first = None
            self.log(f"publish-first levels refused ({exc.strerror}): one real-time level")

    def tick_started(self, k: int, late: float, period: float,
                     neighbours: Sequence[tuple | None]) -> None:
        """Account for the start of tick k, `late` s after its time."""
        if self.watch is None:
            if k % self.per_second == 0 and self._set_from_outside():
                self.engage()
            return
        why = self.watch.tick(late, period) or _overloaded_neighbour(neighbours)
        if why:
            self.leave(k, why)

    def leave(self, k: int, why: str) -> None:
        self.on, self.watch, self.first = False, None, None
        self.overload_flag = OVERLOADED
        self.log(f"tick {k}: leaving real-time scheduling ({why}): "
                 f"{realtime(os.getpid(), 0)}, nice {self.nice}")

    def computing(self) -> None:
        if self.first is not None:
            self.first.computing()

    def publishing(self) -> None:
        if self.first is not None:
            self.first.publishing()

    def _set_from_outside(self) -> bool:
        if self.on or self.overload_flag:
            return False
        try:
            policy = os.sched_getscheduler(0)
        except OSError:
            return False
        if policy not in (os.SCHED_RR, os.SCHED_FIFO):
            return False
        name = "SCHED_RR" if policy == os.SCHED_RR else "SCHED_FIFO"
        self.log(f"scheduling: {name} priority {os.sched_getparam(0).sched_priority} "
                 "(set from outside: the launcher, once the whole swarm is airborne)")
        return True


def _overloaded_neighbour(neighbours: Sequence[tuple | None]) -> str | None:
    for slot in neighbours:
        if slot is not None and slot[0].flags & OVERLOADED:
            return f"neighbour {slot[0].id} left it: the host is overloaded"
    return None
