"""The ground station process: owns the current mode, runs the mission, watches health, records.

Bus (docs/bus.md): the GCS hosts the run's Zenoh hub (a peer listening on the launcher's port, or a
router), publishes `ModeCommand`s on `swarm/<name>/mode` (re-published every second and answered by
a queryable for late joiners), answers `Request`s on `swarm/<name>/gcs/request` (mode switches,
land, hold, get-mode, ping with a JSON summary), and listens to every agent's state, status and
liveliness token. Every control-relevant change gets a new `seq` and an aligned activation time
(swarmctl/modes.py) so that all agents switch on the same tick.

Each GCS period (10 Hz) it builds an Observation (alive, airborne, shape error of the latest
positions, formation size, the fitted affine image's principal scales, lost agents), steps the
MissionRunner (swarmctl/mission.py) and acts on the transitions. Records go to <run_dir>/gcs/
(see swarmctl/runrecord.py).

Mode `pose` (docs/flight-safety.md) is a closed loop of the GCS, not a fixed field: from the
image (A, b) fitted to the latest positions it computes, every POSE_PERIOD s, the field that
steers the image towards the target (swarmctl/formation/pose.py) and publishes it as an
ordinary mode change with its activation time; each field passes the mode book's stability
check. A reflected target or a degenerate image is refused with the reason; the phase ends
within tolerance.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarmctl.avoidance import HELD_NOTE
from swarmctl.bus.codec import (
    AgentState,
    AgentStatus,
    Command,
    DecodeError,
    DropCounter,
    ModeCommand,
    Phase,
    Reply,
    RequestKind,
    decode_request,
    decode_state,
    decode_status,
    encode,
)
from swarmctl.bus.config import BusConfig
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.session import open_bus
from swarmctl.clockwatch import ClockWatch
from swarmctl.config.swarm import Mission, SwarmConfig
from swarmctl.errors import SwarmctlError
from swarmctl.formation.document import Design
from swarmctl.formation.errors import FormationError
from swarmctl.formation.motion import AffineField
from swarmctl.formation.pose import PoseError
from swarmctl.formation.shape import AffineImage, affine_image, formation_size, shape_error
from swarmctl.mission import FLY, HOLD, LAND, MissionRunner, Observation, Transition
from swarmctl.modes import (
    FORM,
    POSE,
    POSE_PERIOD,
    ModeBook,
    ModeError,
    PoseRefused,
    activation_time,
    flown_h,
)
from swarmctl.runrecord import RunRecorder, update_run_json
from swarmctl.threads import hangup_with_parent

AIRBORNE_PHASES = (Phase.FLYING, Phase.HOLD, Phase.VEHICLE_LOST)
MAX_STATE_AHEAD = 1.0  # s a state's stamp may lie ahead of this clock (skew tolerance)
STALL = 1.0  # s between two GCS periods that means this process itself was not running
DONE_PHASES = (Phase.LANDED, Phase.STOPPED, Phase.FAILED)
_COMMANDS = {FLY: Command.FLY, HOLD: Command.HOLD, LAND: Command.LAND}


class GcsError(SwarmctlError):
    """A ground-station problem the user can fix (design file, bus endpoint, mission)."""


@dataclass
class AgentView:
    """What the GCS knows about one agent."""

    id: int
    state: AgentState | None = None
    state_rx: float = 0.0
    status: AgentStatus | None = None
    status_rx: float = 0.0
    alive: bool = False
    seen_alive: bool = False
    lost: bool = False
    stale_reported: frozenset[int] = frozenset()
    held_reported: bool = False  # its status says collision avoidance holds it still
    vehicle_lost_since: float | None = None
    was_airborne: bool = False
    clock: ClockWatch | None = None  # its clock's offset from the GCS's (its statuses' stamps)


@dataclass
class GcsOptions:
    run_dir: Path
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    bus_mode: str = "peer"  # peer hub | router | client
    period: float = 0.1
    lost_after: float = 3.0  # s without a status of a once-alive agent -> lost
    record_states: bool = True
    exit_when_done: bool = True
    credentials: Path | None = None  # its Zenoh credential file (identity gcs); None: open bus


@dataclass
class GroundStation:
    """The GCS of one swarm. `run()` blocks until the mission is over or SIGTERM/SIGINT."""

    config: SwarmConfig
    design: Design
    mission: Mission
    options: GcsOptions
    book: ModeBook = field(init=False)
    keys: SwarmKeys = field(init=False)
    agents: dict[int, AgentView] = field(init=False)
    mode: ModeCommand = field(init=False)
    drops: DropCounter = field(default_factory=DropCounter)

    def __post_init__(self) -> None:
        self.book = ModeBook(self.design, self.config.kappa, h=flown_h(self.config, self.design))
        self.keys = SwarmKeys(self.config.name)
        n = self.design.n
        self.agents = {i: AgentView(i) for i in range(1, n + 1)}
        self.reference = np.asarray(self.design.reference, dtype=float)
        self.m = self.design.dimension
        self.period = 1.0 / self.config.control.rate_hz
        self.runner = MissionRunner(self.mission)
        self.lock = threading.RLock()
        self.stop = threading.Event()
        self.requests: queue.Queue = queue.Queue()
        self.restarted = RunRecorder.has_events(self.options.run_dir)
        self.recorder = RunRecorder(self.options.run_dir)
        zero = tuple(tuple(0.0 for _ in range(self.m)) for _ in range(self.m))
        # Modes are ordered by (epoch, seq) on the agents: a restarted GCS is obeyed at once.
        self.epoch = int(time.time())
        # Until the mission starts: the zero field, fly (agents acquire the shape after take-off);
        # a restarted GCS holds the swarm where it is (the mission it ran is not resumed).
        self.mode = ModeCommand(0, time.time(), 0.0, FORM,
                                Command.HOLD if self.restarted else Command.FLY, zero,
                                tuple(0.0 for _ in range(self.m)), self.epoch)
        self.mode_field = AffineField.zero(self.m)
        self.phase_kappa: float | None = None
        self.last_publish = 0.0
        self.bus = None
        self.final_reason = ""
        self.manual = False  # an operator took over: the mission no longer advances
        self.landing = False
        self.landed = 0
        self.last_obs: Observation | None = None
        self.last_tick = time.time()
        self.orphaned = False
        # Bus traffic the GCS saw, by message kind (states are also sampled into states.csv).
        self._rings: list = []  # (Ring, handler), drained each period
        self.traffic = {"state": 0, "status": 0, "request": 0, "mode_query": 0, "alive": 0}
        self.image: AffineImage | None = None  # the image fitted to the latest positions
        self.degenerate_reported = False
        self.pose = None  # the PoseController of an active `pose` mode
        self.pose_next = 0.0  # monotonic time of its next field
        self.pose_done = False
        self.pose_deviation = None

    # ------------------------------------------------------------------ mode changes
    def switch(self, name: str, params: dict[str, float] | None = None, command: str = FLY,
               kappa: float | None = None, reason: str = "") -> ModeCommand:
        """Resolve and publish a new mode; ModeError leaves the current mode untouched."""
        with self.lock:
            if command == FLY and name == POSE:
                f = self._start_pose(params or {})
            elif command == FLY:
                f = self.book.resolve(name, params, kappa)
                self.pose = None
            else:  # hold / land keep the mode and its field for the record; agents ignore it
                f, name = self.mode_field, self.mode.name
            return self._send(name, f, command, params, reason)

    def _send(self, name: str, f: AffineField, command: str, params: dict | None,
              reason: str) -> ModeCommand:
        """Publish the field `f` as mode `name` (a new seq) with an aligned activation time."""
        with self.lock:
            now = time.time()
            at = activation_time(now, self.period, self.config.control.activation_margin)
            T, t = f.T.tolist(), f.t.tolist()
            self.mode = ModeCommand(self.mode.seq + 1, now, at, name, _COMMANDS[command],
                                    tuple(map(tuple, T)), tuple(t), self.epoch)
            self.mode_field = f
            self._publish_mode()
            self.recorder.event("mode", seq=self.mode.seq, name=name, command=command,
                                params=params or {}, activate_at=at, issued=now,
                                field_T=T, field_t=t, reason=reason)
            return self.mode

    # ------------------------------------------------------------------ pose control
    def _start_pose(self, params: dict[str, float]) -> AffineField:
        """Start pose control towards `params` from the current image: its first field, or
        ModeError (PoseRefused: a reflection, a degenerate image, a bad target)."""
        P, _ = self.positions()
        if P is None:
            raise ModeError("mode 'pose' needs every agent's position; none yet (wait until "
                            "the swarm has taken off)")
        img = affine_image(self.reference, P, self.config.min_scale)
        ctl = self.book.pose_controller(
            params, img.A, img.b, max_speed=0.8 * self.config.vehicles.speed_limit,
            min_scale=self.config.min_scale, period=self.period)
        cmd = self._pose_command(ctl, img)
        self.pose, self.pose_done, self.pose_deviation = ctl, cmd.done, cmd.deviation
        self.pose_next = time.monotonic() + POSE_PERIOD
        self.recorder.event("pose", target_A=ctl.target.A, target_b=ctl.target.centre,
                            params=params, scales=img.scales, A=img.A, b=img.b)
        return AffineField(cmd.T, cmd.t)

    @staticmethod
    def _pose_command(ctl, img: AffineImage):
        try:
            return ctl.step(img.A, img.b)
        except PoseError as exc:
            raise PoseRefused(exc.reason, f"mode 'pose' refused ({exc.reason}): {exc}"
                              ) from None

    def pose_tick(self, now: float) -> None:
        """While mode `pose` flies: a new field from the newest image every POSE_PERIOD s.
        The image turning degenerate (or mirrored) stops it: the swarm holds, with the reason."""
        with self.lock:
            if (self.pose is None or self.mode.name != POSE or self.mode.command != Command.FLY
                    or now < self.pose_next or self.image is None):
                return
            self.pose_next = now + POSE_PERIOD
            try:
                cmd = self._pose_command(self.pose, self.image)
            except PoseRefused as exc:
                self.pose = None
                self.recorder.event("refused", name=POSE, reason=str(exc), pose=exc.reason)
                print(f"GCS: {exc}: holding", flush=True)
                self.switch(POSE, None, HOLD, reason=str(exc))
                return
            self.pose_done, self.pose_deviation = cmd.done, cmd.deviation
            self._send(POSE, AffineField(cmd.T, cmd.t), FLY, None,
                       f"pose control (slowdown {cmd.slowdown:.2f})")

    def _publish_mode(self) -> None:
        if self.bus is not None:
            self.bus.put(self.keys.mode, encode(self.mode))
        self.last_publish = time.monotonic()

    # ------------------------------------------------------------------ bus callbacks
    def on_state(self, key: str, payload: bytes) -> None:
        """A pose (an agent's state, low rate) arrived on `key`."""
        self.traffic["state"] += 1
        try:
            s = decode_state(payload)
        except DecodeError as exc:
            self.drops.drop(str(exc))
            return
        view = self.agents.get(s.id)
        if view is None or self.keys.agent_of(key) != s.id:
            self.drops.drop(f"state of agent {s.id} on key {key}")
            return
        now = time.time()
        if s.t > now + MAX_STATE_AHEAD:  # newest-wins would keep a forged stamp forever
            self.drops.drop(f"state of agent {s.id} sampled more than {MAX_STATE_AHEAD:g} s "
                            "in the future")
            return
        if view.state is None or s.t >= view.state.t:
            view.state, view.state_rx = s, now

    def on_status(self, key: str, payload: bytes) -> None:
        self.traffic["status"] += 1
        try:
            s = decode_status(payload)
        except DecodeError as exc:
            self.drops.drop(str(exc))
            return
        view = self.agents.get(s.id)
        if view is None or self.keys.agent_of(key) != s.id:
            self.drops.drop(f"status of agent {s.id} on key {key}")
            return
        view.status, view.status_rx = s, time.time()
        view.was_airborne |= s.phase in AIRBORNE_PHASES
        self.recorder.status(s)
        self._watch_clock(view, s.t, view.status_rx)

    def _watch_clock(self, view: AgentView, t: float, rx: float) -> None:
        """Report an agent whose clock is off by more than the activation margin: it switches
        modes that much early or late, or after the activation time (swarmctl/clockwatch.py)."""
        margin = self.config.control.activation_margin
        if view.clock is None:
            view.clock = ClockWatch(margin)
        verdict = view.clock.offer(t, rx)
        if verdict is None:
            return
        off = view.clock.offset
        if verdict == "off" and off > 0:  # no delay makes a clock look ahead
            print(f"GCS: agent {view.id}'s clock is {off:.3f} s ahead of this one, more than "
                  f"the activation margin ({margin:g} s): it switches modes {off:.2f} s early; "
                  "synchronise its host's clock (NTP/PTP, docs/multihost.md)", flush=True)
        elif verdict == "off":  # behind, or delayed: either way modes reach it late
            print(f"GCS: agent {view.id}'s statuses arrive {-off:.3f} s later than stamped "
                  f"(its clock is behind this one, or its link delays it), more than the "
                  f"activation margin ({margin:g} s): it switches modes late; check its "
                  "host's clock (NTP/PTP, docs/multihost.md) and its link", flush=True)
        self.recorder.event("clock", agent=view.id, offset=off, margin=margin,
                            off=verdict == "off")

    def on_presence(self, key: str, alive: bool) -> None:
        """An agent's liveliness token appeared (alive) or went away."""
        self.traffic["alive"] += 1
        aid = self.keys.agent_of(key)
        if aid is None or aid not in self.agents:
            return
        view = self.agents[aid]
        if alive:
            view.alive = view.seen_alive = True
            self.recorder.event("alive", agent=aid)
        else:
            view.alive = False
            self.recorder.event("gone", agent=aid)

    def answer_mode_query(self, _payload: bytes | None) -> bytes:
        """The current ModeCommand, for late joiners."""
        self.traffic["mode_query"] += 1
        with self.lock:
            return encode(self.mode)

    def handle_request(self, payload: bytes | None) -> bytes:
        """One operator Request (encoded) -> its Reply (encoded); never raises."""
        self.traffic["request"] += 1
        try:
            req = decode_request(payload if payload is not None else b"")
        except DecodeError as exc:
            self.drops.drop(str(exc))
            return encode(Reply(0, time.time(), False, f"bad request: {exc}"))
        ok, message = True, ""
        try:
            if req.kind in (RequestKind.MODE, RequestKind.HOLD) and self.landing:
                raise ModeError("the swarm is landing; a new mode or hold cannot be set "
                                "(take off again with a new run)")
            if req.kind == RequestKind.MODE:
                self.switch(req.name, dict(req.params), FLY, reason="operator request")
                self._operator_override(req.name)
                message = f"mode {req.name!r} (seq {self.mode.seq}) at {self.mode.activate_at:.2f}"
                message += self.speed_note()
            elif req.kind == RequestKind.LAND:
                self.land("operator request")
                message = "landing every agent"
            elif req.kind == RequestKind.HOLD:
                self.switch(self.mode.name, None, HOLD, reason="operator request")
                self._operator_override("hold")
                message = "holding"
            elif req.kind == RequestKind.GET_MODE:
                message = self.mode.name
            elif req.kind == RequestKind.PING:
                message = json.dumps(self.summary())
        except ModeError as exc:
            ok, message = False, str(exc)
            self.recorder.event("refused", name=req.name, params=dict(req.params), reason=message)
        except Exception as exc:  # a request must never kill the GCS
            ok, message = False, f"GCS error: {exc!r}"
        return encode(Reply(req.seq, time.time(), ok, message, self.mode))

    def _operator_override(self, what: str) -> None:
        """An operator's mode/hold overrides the mission: it stops advancing (until land)."""
        if not self.runner.finished:
            self.recorder.event("phase", previous=self.runner.phase.name if self.runner.phase
                                else None, phase=f"manual-{what}", reason="operator request")
            self.runner.aborted = True
            self.manual = True

    def speed_note(self) -> str:
        """A warning when the new field would exceed the speed limit at the current formation:
        per-agent clipping distorts the shape (a lower kappa scales the whole swarm instead)."""
        P, _ = self.positions()
        if P is None:
            return ""
        v = self.book.predicted_velocities(self.mode_field, P)
        speed = np.linalg.norm(v, axis=1)
        limit = self.config.vehicles.speed_limit
        fast = [i + 1 for i in np.flatnonzero(speed > limit)]
        if not fast:
            return ""
        return (f"; note: agent(s) {', '.join(map(str, fast))} would need up to "
                f"{speed.max():.1f} m/s > the {limit:g} m/s limit at the current size: clipping "
                "distorts the shape; lower kappa")

    def land(self, reason: str) -> None:
        with self.lock:
            if self.mode.command != Command.LAND:
                self.switch(self.mode.name, None, LAND, reason=reason)
            if not self.runner.finished or self.manual:
                self.runner.index = len(self.mission.phases)
                self.runner.aborted = True
            self.landing = True

    # ------------------------------------------------------------------ observation
    def positions(self) -> tuple[np.ndarray | None, list[int]]:
        """Latest positions (n x m, swarm frame) if every agent has reported one."""
        ids = sorted(self.agents)
        states = [self.agents[i].state for i in ids]
        if any(s is None for s in states):
            return None, []
        P = np.array([s.position[: self.m] for s in states], dtype=float)
        return P, ids

    def _report_held(self, v: AgentView, st: AgentStatus) -> None:
        """Events `avoid_held` / `avoid_released` (and a console line) when an agent's status
        starts / stops saying that collision avoidance holds it (almost) still while the
        formation asks it to move: the mission does not end a phase for it (a size or shape
        the vehicles' separation forbids is never reached), the operator decides."""
        held = HELD_NOTE in st.note
        if held == v.held_reported:
            return
        v.held_reported = held
        if held:
            self.recorder.event("avoid_held", agent=v.id, note=st.note)
            print(f"GCS: collision avoidance holds agent {v.id} still: the formation wants its "
                  "vehicles closer than d_safe (change the mode or scale up)", flush=True)
        else:
            self.recorder.event("avoid_released", agent=v.id)

    def observe(self, now: float) -> Observation:
        P, _ = self.positions()
        err = size = None
        self.image = None
        if P is not None:
            err = shape_error(self.reference, P)
            size = float(formation_size(P))
            try:
                self.image = affine_image(self.reference, P, self.config.min_scale)
            except FormationError:
                self.image = None
        alive = airborne = landed = 0
        lost: list[int] = []
        for v in self.agents.values():
            st = v.status
            fresh = st is not None and now - v.status_rx < self.options.lost_after
            if v.alive and fresh:
                alive += 1
            if st is not None and st.phase in AIRBORNE_PHASES and fresh:
                airborne += 1
            done = st is not None and st.phase in DONE_PHASES
            if done or (v.seen_alive and not v.alive and self.landing):
                landed += 1
            why = self._loss(v, now, fresh, done)
            if why and not v.lost:
                v.lost = True
                self.recorder.event("lost", agent=v.id, reason=why)
                print(f"GCS: agent {v.id} lost ({why})", flush=True)
            elif v.lost and not why and fresh and v.alive:
                v.lost = False  # its status resumed: it is back
                self.recorder.event("recovered", agent=v.id)
                print(f"GCS: agent {v.id} back", flush=True)
            if v.lost:
                lost.append(v.id)
            # stale neighbours are a flight event: before take-off they are agents of a later
            # start-up wave that do not exist yet
            if (st is not None and st.phase in AIRBORNE_PHASES
                    and set(st.stale) != set(v.stale_reported)):
                if st.stale:
                    self.recorder.event("stale", agent=v.id, neighbours=list(st.stale))
                v.stale_reported = frozenset(st.stale)
            if st is not None:
                self._report_held(v, st)
        self.landed = landed
        img = self.image
        if img is not None and airborne == len(self.agents) and (
                img.degenerate != self.degenerate_reported):
            self.degenerate_reported = img.degenerate
            self.recorder.event("degenerate" if img.degenerate else "full-dimensional",
                                scales=img.scales, threshold=img.threshold)
            if img.degenerate:
                print(f"GCS: the formation's image is degenerate: smallest principal scale "
                      f"{img.min_scale:.3g} < {img.threshold:g} (a flat image stays flat "
                      "under every affine motion)", flush=True)
        pose_done = self.pose_done and self.pose is not None and self.mode.name == POSE
        return Observation(now, alive, len(self.agents), airborne, err, size, tuple(lost),
                           tuple(float(x) for x in img.scales) if img is not None else (),
                           pose_done)

    def _loss(self, v: AgentView, now: float, fresh: bool, done: bool) -> str | None:
        """Why agent `v` counts as lost now, or None. Silence counts only in flight: while
        processes start on a loaded host statuses can pause for seconds, and a dead process is
        caught by its liveliness token anyway. Landed agents are not lost."""
        st = v.status
        if self.landing:
            return None
        if done:  # down while the mission flies: its own failsafe, or a crash after landing
            return (f"it stopped flying on its own ({st.phase.name})"
                    if v.was_airborne else None)
        if v.seen_alive and not v.alive:
            return "liveliness token gone"
        if st is not None and st.phase in AIRBORNE_PHASES and not fresh:
            return f"no status for {now - v.status_rx:.1f} s"
        if st is not None and st.phase == Phase.VEHICLE_LOST and fresh:
            # a telemetry gap of a moment (a busy host) holds the agent; only a lasting one is
            # the loss of its vehicle
            if v.vehicle_lost_since is None:
                v.vehicle_lost_since = now
            if now - v.vehicle_lost_since >= self.options.lost_after:
                return f"its vehicle link is lost ({now - v.vehicle_lost_since:.1f} s)"
        else:
            v.vehicle_lost_since = None
        return None

    def start_mission(self) -> None:
        """Start the mission; a restarted GCS does not resume one it cannot know the state of:
        it declares it aborted and holds the swarm (operators' commands work as usual)."""
        if not self.restarted:
            self.apply(self.runner.start(time.time()))
            return
        self.runner.aborted = True
        self.manual = True
        reason = ("the ground station restarted in this run: the mission is not resumed; the "
                  "swarm holds until an operator's command (swarmctl mode / land)")
        self.recorder.event("phase", previous=None, phase="manual-hold", reason=reason,
                            abort=True)
        print(f"GCS: {reason}", flush=True)

    def _record_orphaned_end(self) -> None:
        """The launcher died: nobody else will say in run.json how the run ended."""
        down = sorted(i for i, v in self.agents.items()
                      if v.status is not None and v.status.phase in DONE_PHASES)
        up = sorted(set(self.agents) - set(down))
        update_run_json(self.options.run_dir, state="stopped", outcome="launcher-died",
                        reason=("the launcher died; the ground station landed the swarm: "
                                + (f"agents {up} did not report landed" if up else
                                   "every agent reported landed")),
                        ended=time.time())

    def _account_stall(self, now: float) -> None:
        """A GCS that was not running (stopped, starved) for a while must not call the agents
        silent for it: their statuses wait in its rings. Move the receive times on by the
        stall, so silence is measured on time the GCS was actually listening."""
        gap = now - self.last_tick
        self.last_tick = now
        if gap < STALL:
            return
        for v in self.agents.values():
            v.status_rx += gap
        self.recorder.event("stall", seconds=round(gap, 3))
        print(f"GCS: this process did not run for {gap:.1f} s (stopped or starved)", flush=True)

    def summary(self) -> dict[str, Any]:
        now = time.time()
        obs = self.last_obs
        return {
            "swarm": self.config.name,
            "phase": self.runner.phase.name if self.runner.phase else (
                "manual" if self.manual else "done"),
            "mode": self.mode.name, "mode_seq": self.mode.seq,
            "command": Command(self.mode.command).name.lower(),
            "alive": obs.alive if obs else 0, "expected": len(self.agents),
            "airborne": obs.airborne if obs else 0, "landed": self.landed,
            "shape_error": obs.shape_error if obs else None,
            "size": obs.size if obs else None,
            "scales": list(obs.scales) if obs else [],
            "degenerate": bool(obs.scales) and obs.scales[-1] < self.config.min_scale
            if obs else None,
            "pose": None if self.pose is None or self.pose_deviation is None else {
                "centre_m": self.pose_deviation.centre,
                "angle_deg": self.pose_deviation.angle * 180.0 / np.pi,
                "shape": self.pose_deviation.shape, "done": self.pose_done},
            "nearest": self._nearest(now),
            "lost": list(obs.lost) if obs else [],
            "clock_off": {str(v.id): round(v.clock.offset, 3) for v in self.agents.values()
                          if v.clock is not None and v.clock.off},
            "dropped": self.drops.total, "traffic": dict(self.traffic), "t": now,
        }

    def _nearest(self, now: float) -> float | None:
        """The smallest distance any agent senses to another vehicle (fresh statuses), m."""
        d = [v.status.nearest for v in self.agents.values() if v.status is not None
             and now - v.status_rx < self.options.lost_after and np.isfinite(v.status.nearest)]
        return min(d) if d else None

    # ------------------------------------------------------------------ mission actions
    def apply(self, tr: Transition) -> None:
        print(f"GCS: phase {tr.previous} -> {tr.phase}: {tr.reason}", flush=True)
        self.recorder.event("phase", previous=tr.previous, phase=tr.phase, reason=tr.reason,
                            abort=tr.abort)
        if tr.abort:
            if self.mission.on_agent_lost == "land" or self.runner.command() == LAND:
                self.land(tr.reason)
            else:
                self.switch(self.mode.name, None, HOLD, reason=tr.reason)
            return
        phase = self.runner.phase
        if phase is None:
            return
        if phase.action == "mode":
            try:
                self.switch(phase.mode, phase.param_dict, FLY, kappa=phase.kappa,
                            reason=f"phase {phase.name}")
            except ModeError as exc:  # validated before take-off; defensive
                self.recorder.event("refused", name=phase.mode, reason=str(exc))
                self.switch(self.mode.name, None, HOLD, reason=str(exc))
        elif phase.action == "hold":
            self.switch(self.mode.name, None, HOLD, reason=f"phase {phase.name}")
        elif phase.action == "land":
            self.land(f"phase {phase.name}")

    def drain(self) -> int:
        """Hand every pose and status waiting in the rings to their handlers."""
        taken = 0
        for ring, handle in self._rings:
            taken += ring.drain(handle)
        return taken

    def tick(self) -> bool:
        """One GCS period; False once the run is over."""
        self._account_stall(time.time())
        if self.orphaned and not self.landing:
            self.recorder.event("orphaned", reason="the launcher is gone (SIGHUP)")
            print("GCS: the launcher is gone: landing the swarm", flush=True)
            self.land("the launcher is gone")
        self.drain()
        now = time.time()
        obs = self.observe(now)
        self.last_obs = obs
        if self.options.record_states:
            P, ids = self.positions()
            if P is not None:
                self.recorder.states(now, [self.agents[i].state for i in ids])
            if self.image is not None:
                self.recorder.image(now, obs.shape_error, obs.size, self.image)
        self.pose_tick(time.monotonic())
        if not self.runner.finished:
            for tr in self.runner.step(obs):
                self.apply(tr)
        if time.monotonic() - self.last_publish >= 1.0:
            with self.lock:
                self._publish_mode()
        if self._nobody_flying():
            self.recorder.event("landed", reason="every agent landed or gone")
            self.final_reason = "landed"
            return not self.options.exit_when_done
        return True

    def _nobody_flying(self) -> bool:
        """Whether the run is over for the GCS: every agent says it is down, or its process is
        gone — once landing, or in any phase once every agent has been seen (agents that landed
        on their own failsafe leave nothing to command)."""
        # a process gone while the mission flies is down only once its loss has been observed
        # (and acted on: on_agent_lost): its liveliness can drop between this period's
        # observation and this check (a GCS resumed after a stall gets it all at once)
        down = [(v.status is not None and v.status.phase in DONE_PHASES)
                or (v.seen_alive and not v.alive and (self.landing or v.lost))
                for v in self.agents.values()]
        if self.landing:
            return all(down)
        return all(down) and all(v.seen_alive for v in self.agents.values())

    # ------------------------------------------------------------------ process
    def bus_config(self) -> BusConfig:
        o = self.options
        return BusConfig(mode=o.bus_mode, connect=o.connect, listen=o.listen or None)

    def _on_hangup(self, *_args) -> None:
        self.orphaned = True  # acted on in the next period (not inside the signal handler)

    def run(self, ready_file: Path | None = None) -> int:
        """Serve until the mission is over (every agent down) or SIGTERM/SIGINT. On SIGHUP (the
        launcher died) land the swarm, wait for it, record the outcome in run.json, exit."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stop.set())
        signal.signal(signal.SIGHUP, self._on_hangup)
        hangup_with_parent()
        sys.setswitchinterval(0.0005)  # callbacks must not wait behind the main thread
        security = None
        if self.options.credentials is not None:  # docs/security.md: the one commanding identity
            from swarmctl.bus.policy import GCS
            from swarmctl.bus.security import SessionSecurity

            security = SessionSecurity.load(GCS, self.options.credentials)
        with open_bus(self.bus_config(), check=bool(self.options.connect),
                      what="the ground station", security=security) as bus:
            self.bus = bus
            # Poses (the agents' states a few times a second, sampled on common ticks: the
            # full-rate states cost too much in Python) and statuses go into rings drained once
            # per GCS period: no Python thread wakes per sample. A full ring drops its oldest.
            self._rings = [(bus.ring(self.keys.all_poses, 4096), self.on_state),
                           (bus.ring(self.keys.all_status, 4096), self.on_status)]
            bus.watch_presence(self.keys.alive_agents, self.on_presence)
            bus.queryable(self.keys.mode, self.answer_mode_query)
            bus.queryable(self.keys.gcs_request, self.handle_request)
            bus.token(self.keys.alive_gcs)
            try:
                self._publish_mode()
                self.recorder.event("gcs-ready", listen=list(self.options.listen),
                                    connect=list(self.options.connect),
                                    bus_mode=self.options.bus_mode, mission=self.mission.name,
                                    identity=security.identity if security else None)
                if ready_file is not None:
                    ready_file.write_text(json.dumps({"listen": list(self.options.listen),
                                                      "pid": os.getpid()}) + "\n")
                print(f"GCS READY {json.dumps({'listen': list(self.options.listen)})}",
                      flush=True)
                self.start_mission()
                next_t = time.monotonic()
                while not self.stop.is_set():
                    if not self.tick():
                        break
                    next_t += self.options.period
                    self.stop.wait(max(0.0, next_t - time.monotonic()))
                if self.stop.is_set():
                    self.final_reason = self.final_reason or "stopped by signal"
            finally:
                if self.orphaned:
                    self._record_orphaned_end()
                self.recorder.event("gcs-exit", reason=self.final_reason,
                                    summary=self.summary(), dropped=dict(self.drops.reasons))
                self.recorder.close()
                self.bus = None
        return 0

