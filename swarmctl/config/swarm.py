"""Swarm run configs and mission files: YAML in, validated, typed, frozen objects out.

A swarm config says which formation to fly, at what physical scale, with which vehicles, control
rate and bus; a mission is the sequence of phases the GCS executes. Every error is a ConfigError
naming the file, the field and the fix. Nothing here opens a socket or starts a process.

Physical scale: the design is computed on p* as written; the swarm flies `scale` metres per p*
unit, so positions are p = scale (I(x)A) p* + 1(x)b. A field (T, t) designed on p* then moves the
physical formation with v = kappa (T p + scale t): rotations/scalings are scale-free and
translations grow with the scale. `kappa` (1/s) is the overall speed of every mode (a common
scaling keeps S invariant, per-agent clipping does not).
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import Any

from sim.config import Faults
from swarmctl.config import ConfigError, read_yaml
from swarmctl.link.frames import Origin
from swarmctl.schema import internal, invalid, load, setting, settings

FLAVOURS = ("ardupilot", "px4")
ACTIONS = ("takeoff", "mode", "hold", "land")
LOST_ACTIONS = ("hold", "land")
TIMEOUT_ACTIONS = ("continue", "abort")
BUS_MODES = ("peer", "client")

__all__ = ["Bus", "Control", "Mission", "MissionPhase", "Origin", "Safety", "Scatter",
           "SwarmConfig", "Until", "Vehicles", "default_mission", "load_mission", "load_swarm",
           "parse_mission", "parse_swarm"]

POSE = "pose"  # the GCS's closed-loop pose mode (swarmctl/gcs.py), not a field of the design
POSE_TIMEOUT = 60.0  # s: a pose phase ends within tolerance, or after this by default


def _resolve(base: Path, value: Path) -> Path:
    """A path relative to the folder of the file that names it."""
    return value if value.is_absolute() else (base.parent / value).resolve()


# --------------------------------------------------------------------------- mission
@settings
class Until:
    """End conditions of a phase (any one ends it); see swarmctl/mission.py for their meaning."""

    elapsed: float | None = setting(None, gt=0, units="s", doc="time in the phase")
    converged: float | None = setting(None, gt=0, le=1,
                                      doc="relative shape error, the distance to S, at most this")
    size_at_least: float | None = setting(None, gt=0, units="m",
                                          doc="RMS distance of the agents to their centroid")
    size_at_most: float | None = setting(None, gt=0, units="m",
                                         doc="RMS distance of the agents to their centroid")
    min_scale: float | None = setting(None, gt=0, units="m",
                                      doc="with converged: and the image's smallest principal "
                                          "scale (m per p* unit) at least this")

    def __post_init__(self) -> None:
        if self.min_scale is not None and self.converged is None:
            raise invalid("min_scale", "qualifies `converged` (the shape is reached and not "
                          "flat), alone it ends nothing", "add e.g. converged: 0.02")

    def empty(self) -> bool:
        return all(v is None for v in (self.elapsed, self.converged, self.size_at_least,
                                       self.size_at_most))


@settings
class MissionPhase:
    """One step of a mission: take off, fly a mode, hold, or land.

    ``action`` defaults to ``mode`` when a mode is named, ``name`` to the mode or the action, and
    a take-off's ``timeout`` to 60 s (a take-off is always bounded).
    """

    name: str | None = setting(None, doc="unique in the mission; default: the mode or the action")
    action: str | None = setting(None, choices=ACTIONS, doc="default: mode when `mode` is given")
    mode: str | None = setting(None, doc="a mode of the formation file, a preset, or form")
    params: dict[str, float] = setting(factory=dict, doc="mode parameters, numbers only")
    kappa: float | None = setting(None, doc="this phase's overall speed instead of the swarm's")
    until: Until = setting(factory=Until, doc="end conditions, any one ends the phase")
    timeout: float | None = setting(None, gt=0, units="s",
                                    doc="ends the phase; the mission continues or aborts")

    def __post_init__(self) -> None:
        action, mode = self.action, self.mode
        if action is None and mode is None:
            raise invalid("", "needs 'action' (takeoff, mode, hold, land) or 'mode: NAME'")
        if action is None:
            object.__setattr__(self, "action", action := "mode")
        if action == "mode" and mode is None:
            raise invalid("", "action 'mode' needs 'mode: NAME'",
                          "name a mode of the formation file, or 'form'")
        if action != "mode" and mode is not None:
            raise invalid("mode", f"'mode' only goes with action 'mode', not {action!r}",
                          "remove it or make the action 'mode'")
        if self.name is None:
            object.__setattr__(self, "name", mode or action)
        if self.params and action != "mode":
            raise invalid("params", f"parameters only apply to a mode phase, not {action!r}",
                          "remove them")
        if mode == POSE and self.timeout is None:  # it ends within tolerance, or then
            object.__setattr__(self, "timeout", POSE_TIMEOUT)
        if action in ("mode", "hold") and self.until.empty() and self.timeout is None:
            raise invalid("", f"phase {self.name!r} never ends",
                          "give 'until' (elapsed, converged, size_at_least, size_at_most) or "
                          "'timeout'")
        if action == "takeoff" and self.timeout is None:
            object.__setattr__(self, "timeout", 60.0)

    @property
    def param_dict(self) -> dict[str, float]:
        return dict(self.params)


@settings
class Mission:
    """The phases the GCS executes, from a take-off to a landing."""

    phases: tuple[MissionPhase, ...] = setting(empty=False, doc="take-off first, land last")
    name: str = setting("mission", doc="default: the file's name without .yaml")
    on_agent_lost: str = setting("land", choices=LOST_ACTIONS,
                                 doc="what a lost agent (stale or crashed) aborts to")
    on_timeout: str = setting("continue", choices=TIMEOUT_ACTIONS,
                              doc="what a phase timeout does (a take-off's always aborts)")
    source: str = internal("")

    def __post_init__(self) -> None:
        phases = self.phases
        if phases[0].action != "takeoff":
            raise invalid("phases[0]", f"the first phase is {phases[0].action!r}",
                          "a mission starts with `action: takeoff`")
        for i, p in enumerate(phases[1:], start=1):
            if p.action == "takeoff":
                raise invalid(f"phases[{i}]", "a second take-off",
                              "only the first phase may be a take-off")
        if phases[-1].action != "land":
            raise invalid(f"phases[{len(phases) - 1}]", f"the last phase is {phases[-1].action!r}",
                          "a mission ends with `action: land`; add it")
        for i, p in enumerate(phases[:-1]):
            if p.action == "land":
                raise invalid(f"phases[{i}]", "land before the end of the mission",
                              "'land' must be the last phase")
        names = [p.name for p in phases]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise invalid(f"phases[{i}].name", f"duplicate phase name {n!r}",
                              "give every phase its own name")


def parse_mission(data: Any, source: str = "<mission>") -> Mission:
    """Validate a mission mapping (already parsed from YAML)."""
    if isinstance(data, dict) and data.get("name") is None:
        data = {**data, "name": Path(source).stem or "mission"}
    return replace(load(Mission, data, source, error=ConfigError), source=source)


def load_mission(path: str | Path) -> Mission:
    path = Path(path)
    return parse_mission(read_yaml(path), str(path))


def default_mission(mode: str | None = None, duration: float | None = None,
                    takeoff_timeout: float = 120.0) -> Mission:
    """`swarmctl run --mode NAME --duration S` without a mission file: take off, fly, land."""
    fly = MissionPhase(
        name=mode or "form", action="mode", mode=mode or "form",
        until=Until(elapsed=duration) if duration else Until(), timeout=None,
    )
    phases = (MissionPhase("takeoff", "takeoff", timeout=takeoff_timeout), fly,
              MissionPhase("land", "land"))
    return Mission(phases, "default", "land", "continue", "<default>")


# --------------------------------------------------------------------------- swarm config
@settings
class Scatter:
    """Take-off positions, at least `min_separation` apart (seeded). `around_shape`: each agent
    uniform in a disc of `radius` m around its place in scale * p* (so the shape the formation
    acquires is a well-conditioned affine image); otherwise uniform in one disc of `radius` m
    (the affine image then is whatever the projection of that cloud onto S is, possibly thin)."""

    radius: float = setting(15.0, ge=0, units="m", doc="disc each take-off point is drawn in")
    min_separation: float = setting(3.0, ge=0, units="m", doc="between take-off points")
    seed: int = setting(1, ge=0, le=2**32 - 1, doc="of the random take-off points")
    around_shape: bool = setting(True, doc="one disc per agent around its place in scale * p*, "
                                           "or one disc for all")


@settings
class Vehicles:
    flavour: str = setting("ardupilot", choices=FLAVOURS, doc="autopilot of every vehicle")
    altitude: float = setting(10.0, ge=1, le=500, units="m",
                              doc="take-off altitude above home; 2D: the held layer")
    altitude_step: float = setting(0.0, ge=0, le=50, units="m",
                                   doc="extra altitude per agent id (layers avoid collisions)")
    speed_limit: float = setting(3.0, gt=0, le=50, units="m/s",
                                 doc="per agent; clips are counted and distort the shape")
    geofence_radius: float = setting(200.0, gt=0, units="m", doc="around the swarm origin")
    tau: float = setting(0.3, ge=0, le=5, units="s",
                         doc="first-order velocity lag of the emulated vehicles")
    shared_origin: bool = setting(False, doc="true: vehicles share one local origin "
                                             "(LOCAL_POSITION_NED is the swarm frame)")
    origin: Origin = setting(factory=Origin, doc="the swarm frame's origin (ENU)")
    scatter: Scatter = setting(factory=Scatter, doc="take-off positions")
    faults: Faults = setting(factory=Faults, doc="faults the emulator injects on every vehicle "
                                                 "(loss, latency, jitter, noise, wind, die_at; "
                                                 "docs/emulator.md)")

    def __post_init__(self) -> None:
        if self.scatter.radius > self.geofence_radius:
            raise invalid("scatter.radius", f"scatter radius {self.scatter.radius:g} m is "
                          f"outside the geofence ({self.geofence_radius:g} m)",
                          "shrink scatter.radius or grow geofence_radius")


@settings
class Control:
    rate_hz: float = setting(50.0, ge=1, le=400, units="Hz",
                             doc="control rate; ticks at k / rate on the shared clock")
    stale_after: float = setting(0.5, gt=0, units="s",
                                 doc="a neighbour older than this -> safe hold; >= 3 periods")
    h: float | None = setting(None, gt=0, doc="the gain; null: the design's recommended h")
    status_hz: float = setting(2.0, ge=0.1, le=50, units="Hz", doc="agent status rate")
    activation_margin: float = setting(0.3, gt=0, units="s",
                                       doc="mode changes take effect this far ahead; "
                                           ">= 5 periods")
    agents_per_process: int = setting(1, ge=1, le=64,
                                      doc="1: one process per agent (as on real drones); K > 1: "
                                          "pods of K agents sharing one process and control "
                                          "loop, for big simulations on few cores")

    def __post_init__(self) -> None:
        period = 1.0 / self.rate_hz
        if self.stale_after < 3 * period:
            raise invalid("stale_after", f"{self.stale_after:g} s is under 3 control periods "
                          f"({3 * period:g} s at {self.rate_hz:g} Hz): every jitter would trip "
                          "a hold", "raise it")
        if self.activation_margin < 5 * period:
            raise invalid("activation_margin", f"{self.activation_margin:g} s is under 5 "
                          f"control periods ({5 * period:g} s): agents could receive a mode "
                          "after its activation tick", "raise it")


@settings
class Failsafe:
    """What each agent does on its own when it cannot hear the ground station (ArduPilot's
    FS_GCS_TIMEOUT, PX4's COM_DL_LOSS_T): the GCS re-publishes its mode every second."""

    gcs_lost_after: float = setting(5.0, ge=0, units="s",
                                    doc="no ground station heard for this long -> hold; 0: off")
    gcs_land_after: float = setting(20.0, ge=0, units="s",
                                    doc="no ground station heard for this long -> land; 0: off")
    reacquire_speed: float = setting(1.0, ge=0, units="m/s",
                                     doc="speed limit right after a forced hold (stale "
                                         "neighbour, lost link) ends, ramping up over 5 s")

    def __post_init__(self) -> None:
        if self.gcs_land_after and self.gcs_lost_after > self.gcs_land_after:
            raise invalid("gcs_land_after", f"{self.gcs_land_after:g} s is shorter than "
                          f"gcs_lost_after ({self.gcs_lost_after:g} s)",
                          "hold first, land later: make it longer")
        if 0 < self.gcs_lost_after < 2.0:
            raise invalid("gcs_lost_after", f"{self.gcs_lost_after:g} s is under two of the "
                          "GCS's 1 s heartbeats: one lost message would hold the swarm",
                          "make it at least 2 s")


@settings
class Security:
    """Who may use the run's bus (docs/security.md): on by default, `swarmctl run` creates
    per-run credentials, every process authenticates and the access policy is enforced."""

    enabled: bool = setting(True, doc="per-run Zenoh credentials and access control; false "
                                      "(or `swarmctl run --insecure`): anyone who reaches the "
                                      "bus commands the swarm")
    tls: bool = setting(False, doc="mutual TLS on every bus link as well (tls/ endpoints, as "
                                   "across hosts): `swarmctl run` creates a per-run CA and a "
                                   "certificate per identity in <run>/security/tls/")


@settings
class Safety:
    """Flight safety (docs/flight-safety.md): every agent's collision-avoidance filter keeps
    each vehicle it senses at least ``d_safe`` away (2D formations: horizontally), and the GCS
    calls an image whose smallest principal scale is under ``min_scale`` degenerate."""

    avoid: bool = setting(True, doc="collision avoidance on every agent (`swarmctl run "
                                    "--no-avoid` turns it off to compare)")
    vehicle_radius: float = setting(0.3, gt=0, le=10, units="m",
                                    doc="the vehicles' size: props included")
    d_safe: float | None = setting(None, gt=0, units="m",
                                   doc="distance kept between vehicle centres; null: 2 x "
                                       "vehicle_radius + 0.4 m (position error, latency)")
    gamma: float = setting(4.0, gt=0, le=100, units="1/s",
                           doc="barrier gain: how fast vehicles may approach d_safe; "
                               "gamma / control.rate_hz <= 1")
    sensing_radius: float | None = setting(None, gt=0, units="m",
                                           doc="proximity keys heard; null: what the filter "
                                               "can need at the speed limit")
    near_period: float = setting(0.5, gt=0, le=5, units="s",
                                 doc="agents' states on the proximity keys, every tick while "
                                     "a non-neighbour may soon matter")
    min_scale: float | None = setting(None, gt=0, units="m",
                                      doc="smallest principal scale (m per p* unit) of a "
                                          "non-degenerate image; null: scale / 4")

    @property
    def distance(self) -> float:
        """d_safe, or its default from the vehicle radius."""
        return self.d_safe if self.d_safe is not None else 2.0 * self.vehicle_radius + 0.4


def _zenoh_endpoints(endpoints: tuple[str, ...]) -> None:
    for k, ep in enumerate(endpoints):
        if "/" not in ep:
            raise invalid(f"[{k}]", f"{ep!r} is not a Zenoh endpoint",
                          "write e.g. tcp/10.0.0.1:7447")


def _hub(endpoint: str) -> None:
    if not endpoint.startswith(("tcp/", "udp/", "quic/", "tls/")):
        raise invalid("", f"{endpoint!r} is not a Zenoh endpoint", "write e.g. tcp/127.0.0.1:7447")


@settings
class Bus:
    mode: str = setting("peer", choices=BUS_MODES,
                        doc="peer: the neighbour mesh, the GCS the router on the hub port; "
                            "client: agents are clients of a router")
    hub: str | None = setting(None, check=_hub,
                              doc="endpoint the GCS listens on; null: a free 127.0.0.1 port")
    connect: tuple[str, ...] = setting((), lone=True, check=_zenoh_endpoints,
                                       doc="extra endpoints, e.g. a remote router")


def _name(name: str) -> None:
    if not re.match(r"^[A-Za-z0-9_-]{1,64}$", name):
        raise invalid("", f"{name!r} must be 1-64 letters, digits, '_' or '-' (a bus key chunk)",
                      "rename the swarm")


@settings
class SwarmConfig:
    """A swarm run: the formation, its physical scale, the vehicles, control rate and bus.

    `formation` and `mission` are resolved against the folder of the file (`parse_swarm`).
    """

    name: str = setting(check=_name, doc="bus key chunk: swarm/NAME/...")
    formation: Path = setting(doc="the formation file, relative to this file")
    scale: float = setting(1.0, gt=0, units="m", doc="metres per p* unit")
    kappa: float = setting(1.0, gt=0, units="1/s", doc="overall speed of every mode")
    vehicles: Vehicles = setting(factory=Vehicles, doc="the vehicles")
    control: Control = setting(factory=Control, doc="the agents' control loop")
    bus: Bus = setting(factory=Bus, doc="the Zenoh bus")
    failsafe: Failsafe = setting(factory=Failsafe, doc="the agents' own ground-station-loss "
                                                       "failsafe")
    safety: Safety = setting(factory=Safety, doc="collision avoidance and degenerate images")
    mission: Path | None = setting(None, doc="default mission of `swarmctl run`, relative to "
                                             "this file")
    security: Security = setting(factory=Security, doc="authentication and access control on "
                                                       "the bus")
    source: str = internal("")

    def __post_init__(self) -> None:
        sf = self.safety
        if sf.avoid and sf.gamma / self.control.rate_hz > 1.0 + 1e-12:
            raise invalid("safety.gamma", f"{sf.gamma:g} 1/s at {self.control.rate_hz:g} Hz "
                          "(gamma x control period > 1): separation is not guaranteed "
                          "between ticks", f"lower it to <= {self.control.rate_hz:g} or raise "
                          "control.rate_hz")
        if sf.avoid and self.vehicles.scatter.min_separation < sf.distance:
            raise invalid("vehicles.scatter.min_separation",
                          f"{self.vehicles.scatter.min_separation:g} m is under safety.d_safe "
                          f"({sf.distance:g} m): the vehicles would start closer than the "
                          "filter keeps them", "raise it to at least d_safe")

    @property
    def min_scale(self) -> float:
        """Below this smallest principal scale an image is degenerate (GCS, missions)."""
        m = self.safety.min_scale
        return m if m is not None else self.scale / 4.0


def parse_swarm(data: Any, source: str = "<swarm>") -> SwarmConfig:
    """Validate a swarm config mapping; relative paths resolve against the file's folder."""
    base = Path(source)
    cfg = load(SwarmConfig, data, source, error=ConfigError)
    formation = _resolve(base, cfg.formation)
    if not formation.is_file():
        raise ConfigError(source, "formation", f"formation file {formation} not found",
                          f"give a path relative to {source}")
    mission = _resolve(base, cfg.mission) if cfg.mission is not None else None
    if mission is not None and not mission.is_file():
        raise ConfigError(source, "mission", f"mission file {mission} not found",
                          f"give a path relative to {source}")
    return replace(cfg, formation=formation, mission=mission, source=source)


def load_swarm(path: str | Path) -> SwarmConfig:
    path = Path(path)
    return parse_swarm(read_yaml(path), str(path))
