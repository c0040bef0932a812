"""One agent process: bus + vehicle link + control law (``swarmctl agent SETTINGS.json``).

Phases: connect bus and vehicle -> wait for the neighbours' liveliness tokens (bounded) -> take off
-> fly (swarmctl/agent/loop.py) -> land on command -> exit. The agent receives only its own row of
the design (never the swarm's matrices); see docs/agent.md. Everything opened here is closed by
one ExitStack, newest first, whatever way the run ends.

Asked to stop (SIGTERM, SIGINT, SIGHUP, or its launcher gone: the agent asks the kernel for a
SIGHUP when its parent dies), an agent whose vehicle is off the ground lands it and waits for the
touch-down (bounded by land_timeout) before it exits; further stop requests while landing are
ignored. If it must exit with its vehicle still airborne it says so in its log and summary.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from swarmctl.agent import flight
from swarmctl.agent.flight import fmt
from swarmctl.agent.loop import ControlLoop, LoopStats, SystemClock
from swarmctl.agent.records import (
    EventLog,
    Throttled,
    TickLog,
    ms,
    percentile,
    process_age,
    status_notes,
)
from swarmctl.agent.scheduling import RealtimeLevels, lower_priority
from swarmctl.agent.settings import AgentError, AgentSettings
from swarmctl.agent.tick import AIRBORNE, LANDING_FLAGS, Avoid, Controller
from swarmctl.agent.uplink import Uplink
from swarmctl.bus.codec import (
    LINK_DROP_KINDS,
    AgentStatus,
    Command,
    Phase,
    encode_status,
    pack_state,
)
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.presence import AgentPresence
from swarmctl.errors import SwarmctlError
from swarmctl.link.vehicle import Vehicle
from swarmctl.threads import hangup_with_parent


class _Stop(Exception):
    """Raised inside bounded waits when SIGTERM/SIGINT asked the agent to stop."""


def run_agent(settings: AgentSettings) -> int:
    """Run one agent until it has landed or is told to stop; returns the exit code."""
    if settings.clock_offset:
        offset_wall_clock(settings.clock_offset)
    runtime = new_runtime(settings)
    prepare_process(settings.nice, runtime.log)
    install_stop_signals([runtime.stop])
    return runtime.run()


def new_runtime(settings: AgentSettings, fly: Callable[[ControlLoop], str] | None = None,
                stop: threading.Event | None = None) -> AgentRuntime:
    """Agent ``settings.id``'s runtime, its records opened; ``fly`` runs its flight loop (None:
    on the calling thread, ``ControlLoop.run``; a pod: the pod's shared loop); ``stop``, set,
    asks it to land and exit (None: its own event)."""
    try:
        return AgentRuntime(settings, fly, stop)
    except OSError as exc:
        raise AgentError(f"agent {settings.id}: cannot write its records in run_dir "
                         f"{settings.run_dir!r}: {exc.strerror}; pass a writable --run-dir"
                         ) from exc


def prepare_process(nice: int, log: Callable[[str], None]) -> None:
    """What an agent's process sets once, for every agent it runs: the GIL's switch interval,
    the SIGHUP when its launcher dies, its niceness."""
    sys.setswitchinterval(0.0005)  # Zenoh callbacks wait for the GIL otherwise (~5 ms)
    hangup_with_parent()
    if nice:  # leave the shared emulator / GCS their CPU on a crowded host
        log(f"priority lowered: {lower_priority(nice)}")


def install_stop_signals(stops: Sequence[threading.Event]) -> None:
    """SIGTERM, SIGINT and SIGHUP ask every agent of this process to stop (land, then exit).
    Call on the main thread."""
    def handler(signum, frame) -> None:
        for stop in stops:
            stop.set()

    for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(signum, handler)


def offset_wall_clock(offset: float) -> None:
    """Shift every wall-clock reading of this process (``time.time``) by ``offset`` s: a host
    whose clock is off (settings.clock_offset, for tests). Process-wide on purpose: the tick
    alignment, the stamps, the telemetry's arrival times and the log all read ``time.time`` and
    must agree with one another, as they do on a host whose clock is wrong."""
    real = time.time
    time.time = lambda: real() + offset


class AgentRuntime:
    """The agent's lifecycle; the control law is ``self.ctl``, the tick loop ``ControlLoop``."""

    def __init__(self, settings: AgentSettings,
                 fly: Callable[[ControlLoop], str] | None = None,
                 stop: threading.Event | None = None) -> None:
        s = self.s = settings
        self._fly_loop = fly or ControlLoop.run
        self.keys = SwarmKeys(s.swarm)
        self.run_dir = Path(s.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.log = EventLog(self.run_dir / f"agent-{s.id}.log", s.id)
        self.flood = Throttled(self.log)  # lines about garbage on the bus, rate-limited
        if (self.run_dir / f"agent-{s.id}.csv").is_file():
            self.log("restart: this agent ran here before; its records are appended to")
        self.stop = stop or threading.Event()
        self.phase = Phase.CONNECTING
        self.up = Uplink(s, self.log, self.flood)
        self.proximity = self.up.proximity
        av = s.avoidance
        avoid = Avoid(av.barrier(s.max_speed), av.lead, av.report_after,
                      av.near_period) if av.on else None
        self.ctl = Controller(s.row, s.h, s.dimension, s.control_period, s.stale_after,
                              s.limits(), Command.FLY if s.initial_command == "fly"
                              else Command.HOLD, gcs_lost_after=s.gcs_lost_after,
                              gcs_land_after=s.gcs_land_after,
                              reacquire_speed=s.reacquire_speed, avoid=avoid)
        self.realtime = RealtimeLevels(round(1.0 / s.control_period), self.log, s.nice)
        self.loop: ControlLoop | None = None
        self.seq = self.status_seq = 0
        self.vehicle: Vehicle | None = None
        self._next_status = 0.0
        self._last_pose = float("-inf")
        self.startup: dict[str, float | None] = {}

    # ---------------------------------------------------------------- lifecycle
    def run(self) -> int:
        """The lifecycle (the process is prepared: ``run_agent``); returns the exit code."""
        self.startup["process_age_at_run"] = process_age()
        self.startup["cpu_at_run"] = time.process_time()  # the interpreter and the imports
        with contextlib.ExitStack() as closing:
            closing.callback(self.log.close)  # the log outlives everything else
            try:
                self._fly_mission(closing)
            except _Stop:
                self.log(f"stop requested (signal) during {self.phase.name}")
                self._land_if_airborne()
            except SwarmctlError as exc:
                self.phase = Phase.FAILED
                self.log(f"error: {exc}")
                raise
            except Exception as exc:
                self.phase = Phase.FAILED
                self.log(f"crash: {exc!r}")
                raise
            finally:
                self._finish()  # before the bus and the link close
        return 0

    def _fly_mission(self, closing: contextlib.ExitStack) -> None:
        t0 = time.perf_counter()
        self.startup["session_open"] = self.up.open(closing)
        self._status()
        self._connect_vehicle(closing)
        self.up.query_current_mode()
        self._drain_inboxes()
        self.startup["ready"] = time.perf_counter() - t0
        self.startup["cpu_at_ready"] = time.process_time()
        self._wait_neighbours()
        self.startup["neighbours"] = time.perf_counter() - t0
        if self.s.realtime:  # flight on: the control tick must not queue behind others
            self.realtime.start(self.s.realtime)
        self._takeoff()
        self.startup["airborne"] = time.perf_counter() - t0
        self.startup["cpu_at_airborne"] = time.process_time()
        records = closing.enter_context(contextlib.closing(
            TickLog(self.run_dir / f"agent-{self.s.id}.csv", self.s.row.neighbours)))
        ended = self._fly(records)
        if ended == "stop":
            self.log("stop requested (signal): landing before exit")
        elif self.ctl.land_reason:
            self.log(f"failsafe: {self.ctl.land_reason}")
        self._land()

    def _land_if_airborne(self) -> None:
        """After a stop request outside the flight loop: land if off the ground, else stop."""
        v = self.vehicle
        if v is None or v.position is None or (v.on_ground() and not v.armed):
            self.phase = Phase.STOPPED
            return
        try:
            self._land()
        except SwarmctlError as exc:
            self.phase = Phase.FAILED
            self.log(f"error while landing after the stop request: {exc}")

    def _check_stop(self) -> None:
        if self.stop.is_set() and self.phase != Phase.LANDING:
            raise _Stop()

    def _finish(self) -> None:
        """Last status, summary file, log line (runs before the bus and link close)."""
        with contextlib.suppress(Exception):
            self._status()
        self.flood.flush()
        summary = self.summary()
        if summary["vehicle"] == "airborne":
            self.log(f"EXIT WITH THE VEHICLE AIRBORNE at {fmt(self.vehicle.position)} "
                     f"(phase {self.phase.name}): nobody controls it now")
        with contextlib.suppress(OSError):
            (self.run_dir / f"agent-{self.s.id}.summary.json").write_text(
                json.dumps(summary, indent=1) + "\n")
        self.log(f"exit: phase {summary['phase']}, {summary['ticks']} ticks, latency p50/p99 "
                 f"{ms(summary['latency_p50'])}/{ms(summary['latency_p99'])} ms, "
                 f"{summary['overruns']} overruns, {summary['dropped']} dropped payloads, "
                 "vehicle link refused " + (", ".join(
                     f"{n} {k}" for k, n in summary["vehicle_link_drops"].items() if n)
                     or "nothing"))

    # ---------------------------------------------------------------- bus
    def _drain_inboxes(self) -> None:
        now = time.time()
        while self.up.mode_inbox:
            said = self.ctl.offer_mode(self.up.mode_inbox.popleft(), now)
            if said and said.startswith("dropped"):
                self.flood("dropped mode", said)
            elif said:
                self.log(said)
        while self.up.cmd_inbox:
            said = self.ctl.offer_command(self.up.cmd_inbox.popleft())
            if said:
                self.log(said)

    def _wait_neighbours(self) -> None:
        self.phase = Phase.WAITING_NEIGHBOURS
        presence = AgentPresence(self.up.bus, self.keys)
        try:
            start = time.monotonic()
            deadline = start + self.s.neighbour_wait
            next_report = start + 5.0
            missing = frozenset(self.s.row.neighbours)
            while missing and time.monotonic() < deadline:
                self._check_stop()
                missing = presence.wait_for(self.s.row.neighbours, 0.25)
                self.ctl.stale_now = tuple(sorted(missing))  # reported in the status meanwhile
                self._maybe_status()
                if missing and time.monotonic() >= next_report:
                    next_report += 5.0
                    self.log(f"still waiting for neighbour(s) {sorted(missing)} "
                             f"({time.monotonic() - start:.0f} s of {self.s.neighbour_wait:g})")
            self.ctl.stale_now = ()
            if missing:
                raise AgentError(
                    f"agent {self.s.id}: neighbour(s) {sorted(missing)} not present on swarm "
                    f"{self.s.swarm!r} after {self.s.neighbour_wait:g} s; start those agents on "
                    "the same bus (or raise neighbour_wait)")
            self.log("all neighbours present")
        finally:
            presence.close()

    def _publish_state(self, t: float, pose: bool | None = None) -> None:
        """Own state to the neighbours; every pose_period also on the pose key (the GCS).
        `pose` None: when pose_period has passed; in flight the loop passes tick-aligned
        decisions, so every agent's pose is sampled on the same tick (consistent shape error)."""
        v = self.vehicle
        p = v.position
        if p is None:
            return
        # a frozen position with a fresh stamp would make the neighbours fly around a ghost:
        # once the telemetry is late, the state carries the telemetry's own time, so the
        # neighbours see it go stale when the position does, and hold
        if t - v.position_time > self.s.stale_after / 2:
            t = v.position_time
        self.seq += 1
        payload = pack_state(self.s.id, self.seq, t, p, v.velocity, self.ctl.flags)
        if pose is None:
            pose = t - self._last_pose >= self.s.pose_period
        if pose:
            self._last_pose = t
        ctl = self.ctl
        # as often as the nearest non-neighbour needs it, on ticks shared with the others
        near = self.proximity is not None and bool(ctl.flags & AIRBORNE) and self.proximity.due(
            t, ctl.avoid.publish_period(ctl.near_gap), self.s.control_period)
        self.up.publish_state(payload, p, pose, near)

    # ---------------------------------------------------------------- status
    def _maybe_status(self) -> bool:
        if time.monotonic() < self._next_status:
            return False
        self._status()
        return True

    def _status(self) -> None:
        self._next_status = time.monotonic() + self.s.status_period
        if self.up.bus is None:
            return
        ctl, stats = self.ctl, self._stats()
        self.status_seq += 1
        phase = self.phase
        if phase in (Phase.FLYING, Phase.HOLD):
            phase = (Phase.VEHICLE_LOST if ctl.own_stale else
                     Phase.HOLD if ctl.holding else Phase.FLYING)
        status = AgentStatus(
            self.s.id, self.status_seq, time.time(), phase, ctl.schedule.active.seq,
            ctl.ticks, ctl.speed_clips, ctl.fence_clips, ctl.stale_ticks, self.dropped(),
            stats.overruns, stats.latency_last, stats.latency_window, ctl.stale_now,
            "; ".join(status_notes(ctl, self.phase, self.vehicle, self.s.stale_after)),
            ctl.avoid_ticks, ctl.nearest, self._link_drops())
        stats.latency_window = 0.0
        self.up.publish_status(encode_status(status))

    def _stats(self) -> LoopStats:
        return self.loop.stats if self.loop is not None else LoopStats()

    def _vehicle_state(self) -> str:
        v = self.vehicle
        if v is None or v.position is None:
            return "unknown"
        return "landed" if v.on_ground() else "airborne"

    def _link_drops(self) -> tuple[int, ...]:
        """What the vehicle link refused so far, in the status's order (LINK_DROP_KINDS)."""
        counts = self.vehicle.link_counters() if self.vehicle is not None else {}
        return tuple(int(counts.get(k, 0)) for k in LINK_DROP_KINDS)

    def dropped(self) -> int:
        return self.up.dropped() + self.ctl.foreign_modes + self.ctl.implausible_modes

    # ---------------------------------------------------------------- vehicle
    def _connect_vehicle(self, closing: contextlib.ExitStack) -> None:
        self.vehicle = flight.connect(self.s, self.log)
        closing.callback(self.vehicle.close)

    def _during_wait(self) -> None:
        self._check_stop()
        self._publish_state(time.time())
        self._drain_inboxes()
        self._maybe_status()

    def _takeoff(self) -> None:
        self.phase = Phase.TAKEOFF
        self.ctl.flags = AIRBORNE
        flight.take_off(self.vehicle, self.s, self._during_wait, self.log)

    def _fly(self, records: TickLog) -> str:
        s = self.s
        self.phase = Phase.FLYING
        self.log(f"flying: period {s.control_period:g} s, mode "
                 f"{self.ctl.schedule.active.name!r}")
        self.loop = ControlLoop(
            controller=self.ctl, clock=SystemClock(), vehicle=self.vehicle,
            neighbours=self.up.neighbours, publish=self._publish_state,
            drain=self._drain_inboxes, status=self._maybe_status, stopped=self.stop.is_set,
            log=self.log, records=records, realtime=self.realtime,
            pose_every=max(1, round(s.pose_period / s.control_period)),
            proximity=self.proximity)
        return self._fly_loop(self.loop)

    def _land(self) -> None:
        self.phase = Phase.LANDING
        self.ctl.flags = LANDING_FLAGS
        self._status()
        flight.land(self.vehicle, self.s, self._during_wait, self.log)
        self.phase = Phase.LANDED
        self.ctl.flags = 0
        self._status()

    # ---------------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        stats, ctl, nb = self._stats(), self.ctl, self.up.neighbours
        lat, late = stats.latencies, stats.lateness
        return {
            "id": self.s.id,
            "phase": self.phase.name,
            "ticks": ctl.ticks,
            "overruns": stats.overruns,
            "speed_clips": ctl.speed_clips,
            "fence_clips": ctl.fence_clips,
            "stale_ticks": ctl.stale_ticks,
            "dropped": self.dropped(),
            "drop_reasons": dict(nb.drops.reasons) if nb else {},
            "neighbour_states_missed": nb.missed if nb else 0,
            "neighbour_polls": nb.polls if nb else 0,  # sleeps in the neighbour waits
            "latency_p50": percentile(lat, 0.5),
            "latency_p99": percentile(lat, 0.99),
            "latency_max": max(lat) if lat else None,
            "lateness_p50": percentile(late, 0.5),
            "lateness_p99": percentile(late, 0.99),
            "setpoints_sent": self.vehicle.setpoints_sent if self.vehicle else 0,
            # frames/datagrams the vehicle link refused, by kind (bus/codec.py LINK_DROP_KINDS)
            "vehicle_link_drops": dict(zip(LINK_DROP_KINDS, self._link_drops(), strict=True)),
            "avoidance": None if self.proximity is None else {
                "ticks": ctl.avoid_ticks, "infeasible": ctl.avoid_infeasible,
                "stalls": ctl.avoid_stalls, "near_published": self.proximity.published,
                "near_received": self.proximity.received, "near_moves": self.proximity.moves,
                "near_drops": dict(self.proximity.drops.reasons)},
            "vehicle": self._vehicle_state(),
            "startup": self.startup,
        }
