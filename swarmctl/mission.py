"""Mission execution as pure logic: phases, end conditions and transitions, no clocks or sockets.

A mission (validated by swarmctl/config/swarm.py) is a list of phases. The GCS feeds the runner an
`Observation` of the swarm every status period and gets back the transitions to act on. Keeping the
logic here, with time passed in, lets the tests step it like a clock-driven object.

Phase end conditions (any one ends the phase; the first that holds is the reason):
  elapsed         t - t_start >= elapsed
  converged       shape error e(p) = min_{A,b} ||p - (I(x)A)p* - 1(x)b|| / size(p) <= converged
                  (with min_scale: and the smallest principal scale of that A >= min_scale, so a
                  flat image never counts as the shape reached)
  size_at_least   size(p) >= value   (size = RMS distance of the agents to their centroid, metres)
  size_at_most    size(p) <= value
  timeout         t - t_start >= timeout: the phase ends with reason "timeout"; the mission then
                  continues or aborts according to `on_timeout`
A `pose` phase also ends when the GCS's pose controller is within its tolerance (`pose_done`).
An agent lost (stale or its process gone) aborts to `on_agent_lost` (hold or land) in any phase.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarmctl.config.swarm import POSE, Mission, MissionPhase

# Actions a phase asks the GCS to perform (the `command` of the mode message).
FLY, HOLD, LAND = "fly", "hold", "land"


@dataclass(frozen=True)
class Observation:
    """What the GCS knows about the swarm at time `t` (seconds, GCS clock)."""

    t: float
    alive: int  # agents reporting fresh status
    expected: int  # agents the swarm should have
    airborne: int  # agents at their altitude and flying the formation law
    shape_error: float | None = None  # relative (see module docstring); None before enough data
    size: float | None = None  # metres
    lost: tuple[int, ...] = ()  # agent ids lost (stale or process gone)
    scales: tuple[float, ...] = ()  # principal scales of the fitted image, decreasing
    pose_done: bool = False  # the pose controller of this phase is within tolerance


@dataclass(frozen=True)
class Transition:
    """The mission moved from one phase to the next (or aborted / finished)."""

    t: float
    previous: str | None
    phase: str | None  # None once the mission is over
    reason: str
    abort: bool = False


def end_reason(phase: MissionPhase, started: float, obs: Observation) -> str | None:
    """Why `phase` is over at `obs.t`, or None if it keeps running."""
    until = phase.until
    elapsed = obs.t - started
    if phase.action == "takeoff" and obs.expected and obs.airborne >= obs.expected:
        return f"all {obs.expected} agents airborne after {elapsed:.1f} s"
    if until.converged is not None and obs.shape_error is not None:
        wide = until.min_scale is None or (bool(obs.scales) and obs.scales[-1] >= until.min_scale)
        if obs.shape_error <= until.converged and wide:
            scale = (f", smallest scale {obs.scales[-1]:.2f} >= {until.min_scale:g}"
                     if until.min_scale is not None else "")
            return (
                f"shape converged: error {obs.shape_error:.4f} <= {until.converged:g}{scale} "
                f"after {elapsed:.1f} s"
            )
    if phase.mode == POSE and obs.pose_done:
        return f"pose reached within tolerance after {elapsed:.1f} s"
    if until.size_at_least is not None and obs.size is not None:
        if obs.size >= until.size_at_least:
            return f"size {obs.size:.2f} m >= {until.size_at_least:g} m after {elapsed:.1f} s"
    if until.size_at_most is not None and obs.size is not None:
        if obs.size <= until.size_at_most:
            return f"size {obs.size:.2f} m <= {until.size_at_most:g} m after {elapsed:.1f} s"
    if until.elapsed is not None and elapsed >= until.elapsed:
        return f"elapsed {until.elapsed:g} s"
    if phase.timeout is not None and elapsed >= phase.timeout:
        return "timeout"
    return None


@dataclass
class MissionRunner:
    """Steps a mission through its phases; `step(obs)` returns the transitions taken."""

    mission: Mission
    index: int = -1
    started: float = 0.0
    aborted: bool = False
    history: list[Transition] = field(default_factory=list)

    @property
    def phase(self) -> MissionPhase | None:
        if 0 <= self.index < len(self.mission.phases):
            return self.mission.phases[self.index]
        return None

    @property
    def finished(self) -> bool:
        return self.index >= len(self.mission.phases) or self.aborted

    def start(self, t: float) -> Transition:
        """Enter the first phase."""
        return self._enter(0, t, "mission start")

    def _enter(self, index: int, t: float, reason: str, abort: bool = False) -> Transition:
        previous = self.phase.name if self.phase else None
        self.index = index
        self.started = t
        tr = Transition(t, previous, self.phase.name if self.phase else None, reason, abort)
        self.history.append(tr)
        return tr

    def abort(self, t: float, reason: str) -> Transition:
        """Leave the mission for its abort action (a final hold or land phase, built in)."""
        self.aborted = True
        previous = self.phase.name if self.phase else None
        self.index = len(self.mission.phases)
        tr = Transition(t, previous, f"abort-{self.mission.on_agent_lost}", reason, abort=True)
        self.history.append(tr)
        return tr

    def step(self, obs: Observation) -> list[Transition]:
        """Advance on the observation; at most one phase change per call, aborts first."""
        if self.finished:
            return []
        if obs.lost and self.phase is not None and self.phase.action != "land":
            lost = ", ".join(str(i) for i in obs.lost)
            return [self.abort(obs.t, f"agent(s) {lost} lost")]
        phase = self.phase
        assert phase is not None
        reason = end_reason(phase, self.started, obs)
        if reason is None:
            return []
        if reason == "timeout":
            reason = f"timeout after {phase.timeout:g} s"
            if self.mission.on_timeout == "abort" or phase.action == "takeoff":
                return [self.abort(obs.t, f"phase {phase.name!r}: {reason}")]
        return [self._enter(self.index + 1, obs.t, reason)]

    def command(self) -> str:
        """The overall command the current phase asks for (fly / hold / land)."""
        if self.aborted:
            return HOLD if self.mission.on_agent_lost == "hold" else LAND
        phase = self.phase
        if phase is None:
            return LAND
        return {"takeoff": FLY, "mode": FLY, "hold": HOLD, "land": LAND}[phase.action]
