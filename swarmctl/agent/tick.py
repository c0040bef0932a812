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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from swarmctl.bus.codec import AgentCommand, Command, ModeCommand, StateFlags
from swarmctl.control import (
    AgentRow,
    Limits,
    ModeSchedule,
    coefficients,
    command,
    stale_neighbours,
)

# the control loop's flags as plain ints: an IntFlag | or & costs microseconds on a cold tick
AIRBORNE, HOLD, STALE, SPEED_CLIPPED, FENCE_CLIPPED, OVERLOADED = (
    int(StateFlags.AIRBORNE), int(StateFlags.HOLD), int(StateFlags.STALE),
    int(StateFlags.SPEED_CLIPPED), int(StateFlags.FENCE_CLIPPED), int(StateFlags.OVERLOADED))

LANDING_FLAGS = AIRBORNE | int(StateFlags.LANDING)
GCS_LOST = int(StateFlags.GCS_LOST)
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

    def __post_init__(self) -> None:
        zero = initial_mode(self.dimension, self.initial)
        self.schedule = ModeSchedule(zero)
        self.coeffs = self._coefficients(zero)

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
        out = command(own, others, self.coeffs, self.dimension, self._limits(inp.now),
                      self.period, hold=hold)
        self.ticks += 1
        self.speed_clips += out.speed_clipped
        self.fence_clips += out.fence_clipped
        self.stale_ticks += bool(stale)
        flags = AIRBORNE | self.overload_flag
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
                        mode.seq, False, ages, events)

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
