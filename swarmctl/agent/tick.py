"""One control tick of one agent, as a step function: no clock, no bus, no vehicle.

``Controller.step(TickInput) -> Decision``: from the tick's time, the agent's own telemetry, the
snapshot of its neighbours' newest states and the mode schedule, decide the velocity setpoint, the
state flags and the record; what should be logged comes back as text in ``Decision.events``. The
loop around it (swarmctl/agent/loop.py) owns time, I/O and scheduling.

Hold (zero formation command, altitude kept) whenever a neighbour's newest state is older than
``stale_after`` (or never arrived), the own position is older than that, the GCS asked for HOLD
(a mode command or an agent command), the active mode says so, or no ground station has been
heard for ``gcs_lost_after`` s; after ``gcs_land_after`` s without one, land (what ArduPilot's
FS_GCS_TIMEOUT / PX4's COM_DL_LOSS_T do for a vehicle). The GCS re-publishes its mode every
second: that is its heartbeat. When a forced hold ends, the speed limit ramps up from
``reacquire_speed`` over ``REACQUIRE_RAMP`` s, so a formation that resumes from a disturbed
shape re-acquires it gently instead of at full speed.

Collision avoidance (``Controller.avoid``, docs/flight-safety.md): the formation command (zero
in hold) goes through the agent's safety filter (swarmctl/avoidance.py) before the limits, with
every airborne vehicle the agent senses (its neighbours' states and the proximity store's:
``TickInput.nearby``) as a pairwise constraint. Vehicle lag: for a vehicle that follows its
velocity command through a first-order lag of time constant ``lead``, its *lead point*
``p + lead v`` moves exactly with the command (``d/dt (p + lead v) = u``), so the barrier's
single-integrator guarantee holds for lead points, where a barrier on positions would let
lagging vehicles overshoot d_safe when they brake. A vehicle sliding past another has its lead
point running ahead of it, outward, so per pair the filter keeps the *smaller* of the two
separations above d_safe: between the lead points, or between the current positions (the
offline lagged loop then keeps both within a few millimetres). Other vehicles' states are
extrapolated by their age (``p + age v``, age capped at ``stale_after``). A vehicle that says it
filters too (``AVOID_ON``, fresh) takes half of each pair's constraint; any other takes none (it
is treated as standing still), so this agent takes all of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from swarmctl.avoidance import Barrier, SafetyFilter, fence_constraints
from swarmctl.bus.codec import AgentCommand, Command, ModeCommand, StateFlags
from swarmctl.control import (
    AgentRow,
    Limits,
    ModeSchedule,
    coefficients,
    command,
    formation_velocity,
    stale_neighbours,
)

# the control loop's flags as plain ints: an IntFlag | or & costs microseconds on a cold tick
AIRBORNE, HOLD, STALE, SPEED_CLIPPED, FENCE_CLIPPED, OVERLOADED = (
    int(StateFlags.AIRBORNE), int(StateFlags.HOLD), int(StateFlags.STALE),
    int(StateFlags.SPEED_CLIPPED), int(StateFlags.FENCE_CLIPPED), int(StateFlags.OVERLOADED))

LANDING_FLAGS = AIRBORNE | int(StateFlags.LANDING)
GCS_LOST = int(StateFlags.GCS_LOST)
AVOIDING, AVOID_ON = int(StateFlags.AVOIDING), int(StateFlags.AVOID_ON)
REACQUIRE_RAMP = 5.0  # s from reacquire_speed to the full speed limit after a forced hold

Position = tuple[float, float, float]


class TickInput(NamedTuple):
    """What one tick decides from. ``neighbours[j]`` is None or (AgentState, rx_perf, rx_wall)
    for neighbour ``ids[j]`` (swarmctl.bus.neighbours.NeighbourStates.slots)."""

    t: float  # the tick's time k * period on the shared clock
    k: int
    now: float  # the shared clock once the neighbours' states are in
    own: Position | None
    own_time: float  # shared-clock time of the own position
    neighbours: Sequence[tuple | None]
    own_velocity: Position = (0.0, 0.0, 0.0)  # the vehicle's, from the same telemetry
    # other vehicles sensed near (swarmctl.bus.proximity.ProximityStore.nearby): AgentStates
    # (or anything with id, t, position, velocity, flags); graph neighbours here are ignored
    # (their slot in `neighbours` is the fresher state)
    nearby: Sequence = ()


class Decision(NamedTuple):
    v: Position  # velocity setpoint, swarm frame (ENU)
    flags: int
    hold: bool
    stale: tuple[int, ...]
    speed_clipped: bool
    fence_clipped: bool
    mode_seq: int
    land: bool  # the active mode is LAND: stop flying, land
    ages: list[float | None]  # age of each neighbour's newest state at `now`
    events: list[str]
    avoided: bool = False  # the collision-avoidance filter changed the formation command
    avoid_infeasible: bool = False  # ... and no command kept every pair: the least-violating
    nearest: float = math.inf  # m, the nearest sensed vehicle (extrapolated to `now`)


@dataclass
class Avoid:
    """One agent's collision avoidance: the filter and what the tick needs around it.

    ``lead``: the vehicles' velocity lag [s] (filter on lead points, module docstring);
    ``report_after``: the filter holding the agent (almost) still for longer than this [s] is
    reported (a deadlock the formation will not resolve); ``near_period``: the longest time
    between two own states on the proximity keys (:meth:`publish_period`); ``latency``: what
    a proximity state may take to arrive [s].
    """

    barrier: Barrier
    lead: float = 0.0
    report_after: float = 3.0
    near_period: float = 0.5
    latency: float = 0.02
    filter: SafetyFilter = field(init=False)
    _barriers: dict = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.filter = SafetyFilter(self.barrier)

    def publish_period(self, gap: float) -> float:
        """How long the own state may wait before it goes on the proximity keys again while
        the nearest non-neighbour's lead point is `gap` m away: until the two could close to
        the barrier's relevant distance (lead points move at most at v_max each), less the
        latency, at most ``near_period``. (Graph neighbours get every state anyway.)"""
        b = self.barrier
        return min(self.near_period, max(0.0, (gap - b.relevant_distance()) /
                                         (2.0 * b.max_speed) - self.latency))

    def at_speed(self, max_speed: float) -> None:
        """Fly the speed ball of `max_speed` (the ramped limit after a forced hold)."""
        b = self.filter.barrier
        if b.max_speed != max_speed:
            if max_speed not in self._barriers:
                if len(self._barriers) > 64:
                    self._barriers.clear()
                self._barriers[max_speed] = replace(self.barrier, max_speed=max_speed)
            self.filter.barrier = self._barriers[max_speed]


def initial_mode(dimension: int, cmd: Command) -> ModeCommand:
    """The zero field before any mode arrives: fly it (acquire the shape) or hold."""
    zero = tuple(tuple(0.0 for _ in range(dimension)) for _ in range(dimension))
    return ModeCommand(0, 0.0, 0.0, "form" if cmd == Command.FLY else "hold", cmd, zero,
                       (0.0,) * dimension)


@dataclass
class Controller:
    """The agent's control state between ticks: mode schedule, per-mode coefficients, hold
    requests, counters. ``step`` is the whole tick; ``offer_mode``/``offer_command`` take what
    the GCS sent."""

    row: AgentRow
    h: float
    dimension: int
    period: float
    stale_after: float
    limits: Limits
    initial: Command = Command.FLY
    gcs_lost_after: float = 0.0  # s without a GCS message -> hold (0: no check)
    gcs_land_after: float = 0.0  # s without a GCS message -> land (0: no check)
    reacquire_speed: float = 0.0  # m/s right after a forced hold ends (0: no ramp)
    avoid: Avoid | None = None  # collision avoidance (None: off)
    schedule: ModeSchedule = field(init=False)
    coeffs: tuple[float, ...] = field(init=False)
    hold_override: bool = False
    land_requested: bool = False
    exit_requested: bool = False
    overload_flag: int = 0  # OVERLOADED once the agent left real-time scheduling
    flags: int = 0
    holding: bool = False
    stale_now: tuple[int, ...] = ()
    own_stale: bool = False
    ticks: int = 0
    speed_clips: int = 0
    fence_clips: int = 0
    stale_ticks: int = 0
    foreign_modes: int = 0  # modes of another dimension, dropped
    implausible_modes: int = 0  # modes no working GCS sends (sequence jump, far future), dropped
    gcs_heard: float | None = None  # shared-clock time of the newest GCS message
    gcs_lost: bool = False
    holding_forced: bool = False
    land_reason: str = ""
    forced_hold_ended: float = float("-inf")
    avoid_ticks: int = 0  # ticks whose command the filter changed (they distort the shape)
    avoid_infeasible: int = 0  # ... of which boxed in: the least-violating stop was flown
    nearest: float = math.inf  # m, the nearest sensed vehicle on the last tick
    near_gap: float = math.inf  # m to the nearest non-neighbour's lead point (last tick)
    avoid_stopped_for: float = 0.0  # s the filter has held the agent still (0: it does not)
    avoid_stalls: int = 0  # times that lasted over report_after (reported)

    def __post_init__(self) -> None:
        zero = initial_mode(self.dimension, self.initial)
        self.schedule = ModeSchedule(zero)
        self.coeffs = self._coefficients(zero)
        self._neighbour_ids = frozenset(self.row.neighbours)
        self._stall_reported = False

    def _coefficients(self, mode: ModeCommand) -> tuple[float, ...]:
        return coefficients(self.row, self.h, mode.T, mode.t)

    # ---------------------------------------------------------------- inputs from the GCS
    def offer_mode(self, mode: ModeCommand, now: float) -> str | None:
        """Schedule a mode for its activation tick (`now`: the shared clock); returns what to log
        (None: a duplicate, such as the GCS's periodic re-publication)."""
        if mode.dimension != self.dimension:
            self.foreign_modes += 1
            return (f"ignored mode {mode.name!r} seq {mode.seq}: it is {mode.dimension}D, "
                    f"this formation is {self.dimension}D")
        why = self.schedule.implausible(mode, now)
        if why:
            self.implausible_modes += 1
            return f"dropped mode {mode.name!r} epoch {mode.epoch} seq {mode.seq}: {why}"
        self.gcs_heard = now
        if self.schedule.offer(mode):
            return (f"mode {mode.name!r} seq {mode.seq} ({mode.command.name}) scheduled for "
                    f"t={mode.activate_at:.3f}")
        return None

    def offer_command(self, cmd: AgentCommand) -> str | None:
        """Apply an agent command addressed to this agent (or to all); returns what to log."""
        if cmd.target not in (0, self.row.id):
            return None
        if cmd.command == Command.LAND:
            self.land_requested = True
        elif cmd.command == Command.EXIT:
            self.exit_requested = True
        elif cmd.command == Command.HOLD:
            self.hold_override = True
        elif cmd.command == Command.FLY:
            self.hold_override = False
        return f"command {cmd.command.name} seq {cmd.seq}"

    @property
    def stop_flying(self) -> bool:
        return self.land_requested or self.exit_requested

    # ---------------------------------------------------------------- the tick
    def step(self, inp: TickInput) -> Decision:
        events: list[str] = []
        if self.schedule.at_tick(inp.t):
            mode = self.schedule.active
            self.coeffs = self._coefficients(mode)
            events.append(f"tick {inp.k}: switched to mode {mode.name!r} seq {mode.seq} "
                          f"({mode.command.name}) activate_at={mode.activate_at:.3f}")
        mode = self.schedule.active
        sample_times = [None if sl is None else sl[0].t for sl in inp.neighbours]
        ages = [None if t is None else inp.now - t for t in sample_times]
        if mode.command == Command.LAND:
            self.land_requested = True
            return Decision((0.0, 0.0, 0.0), self.flags, True, self.stale_now, False, False,
                            mode.seq, True, ages, events)
        if self._gcs_check(inp, events):
            return Decision((0.0, 0.0, 0.0), self.flags, True, self.stale_now, False, False,
                            mode.seq, True, ages, events)
        stale = stale_neighbours(self.row.neighbours, sample_times, inp.now, self.stale_after)
        own_stale = inp.own is None or inp.now - inp.own_time > self.stale_after
        self._note_changes(inp.k, stale, own_stale, events)
        forced = bool(stale) or own_stale or self.gcs_lost
        if not forced and self.holding_forced:
            self.forced_hold_ended = inp.now
        self.holding_forced = forced
        hold = forced or self.hold_override or mode.command == Command.HOLD
        own = inp.own if inp.own is not None else (0.0, 0.0, 0.0)
        others = [sl[0].position if sl is not None else own for sl in inp.neighbours]
        limits = self._limits(inp.now)
        avoided = infeasible = False
        if self.avoid is not None and not own_stale:
            m = self.dimension
            u = [0.0] * m if hold else formation_velocity(own, others, self.coeffs, m)
            u, avoided, infeasible = self._avoid(inp, own, u, limits, events)
            out = command(own, others, self.coeffs, m, limits, self.period, hold=hold, u=u)
        else:
            self.nearest, self.near_gap = math.inf, math.inf
            out = command(own, others, self.coeffs, self.dimension, limits, self.period,
                          hold=hold)
        self.ticks += 1
        self.speed_clips += out.speed_clipped
        self.fence_clips += out.fence_clipped
        self.stale_ticks += bool(stale)
        flags = AIRBORNE | self.overload_flag
        if self.avoid is not None:
            flags |= AVOID_ON
            if avoided:
                flags |= AVOIDING
        if self.gcs_lost:
            flags |= GCS_LOST
        if hold:
            flags |= HOLD
        if stale:
            flags |= STALE
        if out.speed_clipped:
            flags |= SPEED_CLIPPED
        if out.fence_clipped:
            flags |= FENCE_CLIPPED
        self.flags, self.holding = flags, hold
        return Decision(out.v, flags, hold, stale, out.speed_clipped, out.fence_clipped,
                        mode.seq, False, ages, events, avoided, infeasible, self.nearest)

    def _avoid(self, inp: TickInput, own: Position, u: list[float], limits: Limits,
               events: list[str]) -> tuple[tuple[float, ...], bool, bool]:
        """The filtered formation command (module docstring), its flags; counts, reports."""
        av = self.avoid
        assert av is not None
        me, points, ids, shares = self._sense(inp, own)
        av.at_speed(limits.max_speed)
        extra = fence_constraints(own, self.dimension, self.period, limits.fence_min,
                                  limits.fence_max, limits.fence_radius) if points else ()
        all_half = all(share == 0.5 for share in shares)
        step = av.filter.step(inp.t, me, u, points, None if all_half else shares, extra)
        res = step.out
        avoided = res.intervened or res.infeasible
        self.avoid_ticks += avoided
        self.avoid_infeasible += res.infeasible
        self.avoid_stopped_for = step.stopped_for
        if step.stopped_for > av.report_after and not self._stall_reported:
            self._stall_reported = True
            self.avoid_stalls += 1
            want = math.sqrt(sum(x * x for x in u))
            events.append(
                f"tick {inp.k}: collision avoidance has held this agent (almost) still for "
                f"{step.stopped_for:.1f} s while its formation command asks {want:.2f} m/s "
                f"(vehicle(s) {sorted(ids[j] for j in res.active)} within "
                f"{av.barrier.d_safe:g} m reach): the formation wants its vehicles closer "
                "than d_safe; change the mode (or scale up the formation)")
        elif not step.stalled and self._stall_reported:
            self._stall_reported = False
            events.append(f"tick {inp.k}: collision avoidance no longer holds this agent")
        return res.v, avoided, res.infeasible

    def _sense(self, inp: TickInput, own: Position) -> tuple[
            tuple[float, float, float], list[tuple[float, float, float]], list[int],
            list[float]]:
        """The own lead point, and for each airborne vehicle sensed (neighbours and nearby
        others) the point the filter keeps away from, its id and its share of the avoidance
        (0.5 when it avoids too: reciprocal). Sets ``nearest`` and ``near_gap``."""
        av = self.avoid
        m, now, lead, cap = self.dimension, inp.now, av.lead, self.stale_after
        own_age = min(cap, max(0.0, now - inp.own_time))
        ov = inp.own_velocity
        ox, oy, oz = (own[0] + own_age * ov[0], own[1] + own_age * ov[1],
                      own[2] + own_age * ov[2])  # where the vehicle is now
        me = (ox + lead * ov[0], oy + lead * ov[1], oz + lead * ov[2])
        points: list[tuple[float, float, float]] = []
        ids: list[int] = []
        shares: list[float] = []
        near2 = far2 = math.inf  # nearest vehicle; nearest non-neighbour's lead point
        nb = self._neighbour_ids
        sensed = [sl[0] for sl in inp.neighbours if sl is not None]
        sensed += [st for st in inp.nearby if st.id not in nb and st.id != self.row.id]
        for st in sensed:
            if not st.flags & AIRBORNE:
                continue  # on the ground (before take-off, landed): nothing to keep away from
            age = now - st.t
            age = cap if age > cap else 0.0 if age < 0.0 else age
            p, v = st.position, st.velocity
            qx, qy, qz = p[0] + age * v[0], p[1] + age * v[1], p[2] + age * v[2]
            lx, ly, lz = qx + lead * v[0], qy + lead * v[1], qz + lead * v[2]
            # separations now (q) and of the lead points (l): the filter keeps the smaller
            ax, ay, az = ox - qx, oy - qy, oz - qz
            bx, by, bz = me[0] - lx, me[1] - ly, me[2] - lz
            d2 = ax * ax + ay * ay + (az * az if m == 3 else 0.0)
            l2 = bx * bx + by * by + (bz * bz if m == 3 else 0.0)
            near2 = min(near2, d2)
            if st.id not in nb and l2 < far2:
                far2 = l2
            if d2 < l2:  # the other as the filter sees it, from the own lead point
                points.append((me[0] - ax, me[1] - ay, me[2] - az))
            else:
                points.append((lx, ly, lz))
            ids.append(st.id)
            shares.append(0.5 if st.flags & AVOID_ON and now - st.t <= cap else 1.0)
        self.nearest = math.sqrt(near2)
        self.near_gap = math.sqrt(far2)
        return me, points, ids, shares

    def _gcs_check(self, inp: TickInput, events: list[str]) -> bool:
        """GCS-loss failsafe; True when the agent must land now."""
        if self.gcs_heard is None:  # the clock starts with the first flying tick
            self.gcs_heard = inp.now
        silent = inp.now - self.gcs_heard
        lost = bool(self.gcs_lost_after) and silent > self.gcs_lost_after
        if lost != self.gcs_lost:
            self.gcs_lost = lost
            events.append(f"tick {inp.k}: no ground station heard for {silent:.1f} s: hold"
                          if lost else f"tick {inp.k}: ground station heard again")
        if self.gcs_land_after and silent > self.gcs_land_after:
            self.land_requested = True
            self.land_reason = f"no ground station heard for {silent:.1f} s"
            events.append(f"tick {inp.k}: {self.land_reason} (gcs_land_after "
                          f"{self.gcs_land_after:g} s): landing")
            return True
        return False

    def _limits(self, now: float) -> Limits:
        """The speed limit, ramped up from reacquire_speed right after a forced hold."""
        since = now - self.forced_hold_ended
        if not self.reacquire_speed or since >= REACQUIRE_RAMP:
            return self.limits
        cap = self.reacquire_speed + (self.limits.max_speed - self.reacquire_speed) * (
            since / REACQUIRE_RAMP)
        return replace(self.limits, max_speed=min(self.limits.max_speed, cap))

    def _note_changes(self, k: int, stale: tuple[int, ...], own_stale: bool,
                      events: list[str]) -> None:
        if own_stale != self.own_stale:
            self.own_stale = own_stale
            events.append(f"tick {k}: own telemetry older than {self.stale_after:g} s (vehicle "
                          "link lost?): hold" if own_stale else
                          f"tick {k}: own telemetry fresh again")
        if stale != self.stale_now:
            events.append(f"tick {k}: stale neighbours {list(stale)}" if stale else
                          f"tick {k}: all neighbours fresh again")
            self.stale_now = stale
