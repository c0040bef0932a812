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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarmctl.config import (
    ConfigError,
    as_bool,
    as_int,
    as_mapping,
    as_number,
    as_str,
    check_keys,
    optional,
    read_yaml,
    require,
)

FLAVOURS = ("ardupilot", "px4")
ACTIONS = ("takeoff", "mode", "hold", "land")
LOST_ACTIONS = ("hold", "land")
TIMEOUT_ACTIONS = ("continue", "abort")
BUS_MODES = ("peer", "client")


# --------------------------------------------------------------------------- small validators
class _Fields:
    """One YAML mapping: reads fields through the shared helpers of swarmctl.config, remembering
    the file and the dotted path, and refuses unknown keys at the end (`done`)."""

    def __init__(self, data: Any, source: str, where: str) -> None:
        self.source, self.where = source, where
        self.data = {} if data is None else as_mapping(data, source, where or "top level")
        self.used: list[str] = []

    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, problem: str, key: str | None = None, fix: str = "") -> ConfigError:
        return ConfigError(self.source, self.path(key) if key else (self.where or "top level"),
                           problem, fix)

    def raw(self, key: str, default: Any = ..., hint: str = "see docs/runtime.md") -> Any:
        self.used.append(key)
        if default is ...:
            return require(self.data, key, self.source, self.where, hint)
        return optional(self.data, key, default)

    def number(self, key: str, default: Any = ..., *, low: float | None = None,
               high: float | None = None, strict_low: bool = False) -> float:
        value = self.raw(key, default)
        if value is None:
            return value
        x = as_number(value, self.source, self.path(key))
        if low is not None and (x <= low if strict_low else x < low):
            raise self.error(f"must be {'>' if strict_low else '>='} {low:g}, got {value!r}", key,
                             f"give a number {'above' if strict_low else 'of at least'} {low:g}")
        if high is not None and x > high:
            raise self.error(f"must be <= {high:g}, got {value!r}", key,
                             f"give a number of at most {high:g}")
        return x

    def integer(self, key: str, default: Any = ..., *, low: int | None = None,
                high: int | None = None) -> int:
        value = self.raw(key, default)
        return value if value is None else as_int(value, self.source, self.path(key), lo=low,
                                                  hi=high)

    def text(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if value is None:
            return value
        value = as_str(value, self.source, self.path(key), choices)
        if not value:
            raise self.error("is empty", key, "write a name")
        return value

    def flag(self, key: str, default: bool) -> bool:
        return as_bool(self.raw(key, default), self.source, self.path(key))

    def child(self, key: str) -> _Fields:
        return _Fields(self.raw(key, {}), self.source, self.path(key))

    def done(self) -> None:
        """Refuse unknown keys: a typo must not silently fall back to a default."""
        check_keys(self.data, self.used, self.source, self.where)


def _resolve(base: Path, value: str) -> Path:
    """A path relative to the folder of the file that names it."""
    p = Path(value)
    return p if p.is_absolute() else (base.parent / p).resolve()


# --------------------------------------------------------------------------- mission
@dataclass(frozen=True)
class Until:
    """End conditions of a phase (any one ends it); see swarmctl/mission.py for their meaning."""

    elapsed: float | None = None
    converged: float | None = None
    size_at_least: float | None = None
    size_at_most: float | None = None

    def empty(self) -> bool:
        return all(v is None for v in (self.elapsed, self.converged, self.size_at_least,
                                       self.size_at_most))


@dataclass(frozen=True)
class Phase:
    """One step of a mission: take off, fly a mode, hold, or land."""

    name: str
    action: str  # takeoff | mode | hold | land
    mode: str | None = None
    params: tuple[tuple[str, float], ...] = ()  # mode parameters, passed to mode_field
    kappa: float | None = None  # overrides the swarm's kappa for this phase
    until: Until = field(default_factory=Until)
    timeout: float | None = None

    @property
    def param_dict(self) -> dict[str, float]:
        return dict(self.params)


@dataclass(frozen=True)
class Mission:
    name: str
    phases: tuple[Phase, ...]
    on_agent_lost: str = "land"  # hold | land
    on_timeout: str = "continue"  # continue | abort
    source: str = ""


def _phase(data: Any, source: str, index: int) -> Phase:
    f = _Fields(data, source, f"phases[{index}]")
    action = f.text("action", None, ACTIONS)
    mode = f.text("mode", None)
    if action is None:
        action = "mode" if mode is not None else None
    if action is None:
        raise f.error("needs 'action' (takeoff, mode, hold, land) or 'mode: NAME'")
    if action == "mode" and mode is None:
        raise f.error("action 'mode' needs 'mode: NAME' (a mode of the formation file, or 'form')")
    if action != "mode" and mode is not None:
        raise f.error(f"'mode' only goes with action 'mode', not {action!r}", "mode")
    name = f.text("name", mode or action)
    pf = f.child("params")
    params = {str(k): as_number(v, source, pf.path(str(k))) for k, v in pf.data.items()}
    if params and action != "mode":
        raise f.error(f"parameters only apply to a mode phase, not {action!r}", "params")
    kappa = f.number("kappa", None)
    u = f.child("until")
    until = Until(
        elapsed=u.number("elapsed", None, low=0.0, strict_low=True),
        converged=u.number("converged", None, low=0.0, strict_low=True, high=1.0),
        size_at_least=u.number("size_at_least", None, low=0.0, strict_low=True),
        size_at_most=u.number("size_at_most", None, low=0.0, strict_low=True),
    )
    u.done()
    timeout = f.number("timeout", None, low=0.0, strict_low=True)
    f.done()
    if action in ("mode", "hold") and until.empty() and timeout is None:
        raise f.error(
            f"phase {name!r} never ends; give 'until' (elapsed, converged, size_at_least, "
            "size_at_most) or 'timeout'"
        )
    if action == "takeoff" and timeout is None:
        timeout = 60.0
    return Phase(name, action, mode, tuple(sorted(params.items())), kappa, until, timeout)


def parse_mission(data: Any, source: str = "<mission>") -> Mission:
    """Validate a mission mapping (already parsed from YAML)."""
    f = _Fields(data, source, "")
    name = f.text("name", Path(source).stem or "mission")
    raw = f.raw("phases")
    if not isinstance(raw, list) or not raw:
        raise f.error("must be a non-empty list of phases", "phases")
    phases = tuple(_phase(p, source, i) for i, p in enumerate(raw))
    on_lost = f.text("on_agent_lost", "land", LOST_ACTIONS)
    on_timeout = f.text("on_timeout", "continue", TIMEOUT_ACTIONS)
    f.done()
    if phases[0].action != "takeoff":
        raise ConfigError(source, "phases[0]", f"the first phase is {phases[0].action!r}",
                          "a mission starts with `action: takeoff`")
    for i, p in enumerate(phases[1:], start=1):
        if p.action == "takeoff":
            raise ConfigError(source, f"phases[{i}]", "a second take-off",
                              "only the first phase may be a take-off")
    if phases[-1].action != "land":
        raise ConfigError(source, f"phases[{len(phases) - 1}]",
                          f"the last phase is {phases[-1].action!r}",
                          "a mission ends with `action: land`; add it")
    for i, p in enumerate(phases[:-1]):
        if p.action == "land":
            raise ConfigError(source, f"phases[{i}]", "land before the end of the mission",
                              "'land' must be the last phase")
    names = [p.name for p in phases]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ConfigError(source, f"phases[{i}].name", f"duplicate phase name {n!r}",
                              "give every phase its own name")
    return Mission(name, phases, on_lost, on_timeout, source)


def load_mission(path: str | Path) -> Mission:
    path = Path(path)
    return parse_mission(read_yaml(path), str(path))


def default_mission(mode: str | None = None, duration: float | None = None,
                    takeoff_timeout: float = 120.0) -> Mission:
    """`swarmctl run --mode NAME --duration S` without a mission file: take off, fly, land."""
    fly = Phase(
        name=mode or "form", action="mode", mode=mode or "form",
        until=Until(elapsed=duration) if duration else Until(), timeout=None,
    )
    return Mission("default", (Phase("takeoff", "takeoff", timeout=takeoff_timeout), fly,
                               Phase("land", "land")), "land", "continue", "<default>")


# --------------------------------------------------------------------------- swarm config
@dataclass(frozen=True)
class Origin:
    """Swarm frame origin (ENU x east, y north, z up), as WGS-84 (deg, deg, m AMSL)."""

    lat: float = 47.397742
    lon: float = 8.545594
    alt: float = 488.0


@dataclass(frozen=True)
class Scatter:
    """Take-off positions, at least `min_separation` apart (seeded). `around_shape`: each agent
    uniform in a disc of `radius` m around its place in scale * p* (so the shape the formation
    acquires is a well-conditioned affine image); otherwise uniform in one disc of `radius` m
    (the affine image then is whatever the projection of that cloud onto S is, possibly thin)."""

    radius: float = 15.0
    min_separation: float = 3.0
    seed: int = 1
    around_shape: bool = True


@dataclass(frozen=True)
class Vehicles:
    flavour: str = "ardupilot"
    altitude: float = 10.0  # take-off altitude, m above home
    altitude_step: float = 0.0  # extra altitude per agent id (layers avoid collisions in 2D)
    speed_limit: float = 3.0  # m/s, horizontal (and vertical for 3D)
    geofence_radius: float = 200.0  # m from the swarm origin
    tau: float = 0.3  # velocity lag of the emulated vehicles, s (first order)
    shared_origin: bool = False  # True: use LOCAL_POSITION_NED (all vehicles share one origin)
    origin: Origin = field(default_factory=Origin)
    scatter: Scatter = field(default_factory=Scatter)


@dataclass(frozen=True)
class Control:
    rate_hz: float = 50.0
    stale_after: float = 0.5  # s without a neighbour state -> safe hold
    h: float | None = None  # None: the design's recommended h
    status_hz: float = 2.0
    activation_margin: float = 0.3  # s: mode changes take effect this far ahead (>= 5 periods)


@dataclass(frozen=True)
class Bus:
    mode: str = "peer"  # agents: peers (the GCS a listening hub) or clients of a router (the
    # GCS hosts it unless `connect` names an external one)
    hub: str | None = None  # endpoint the GCS listens on; None: a free 127.0.0.1 port
    connect: tuple[str, ...] = ()  # extra endpoints (a remote router)


@dataclass(frozen=True)
class SwarmConfig:
    name: str
    formation: Path
    scale: float
    kappa: float
    vehicles: Vehicles
    control: Control
    bus: Bus
    mission: Path | None
    source: str


def parse_swarm(data: Any, source: str = "<swarm>") -> SwarmConfig:
    """Validate a swarm config mapping; relative paths resolve against the file's folder."""
    base = Path(source)
    f = _Fields(data, source, "")
    name = f.text("name")
    if not re.match(r"^[A-Za-z0-9_-]{1,64}$", name):
        raise f.error(f"{name!r} must be 1-64 letters, digits, '_' or '-' (a bus key chunk)",
                      "name")
    formation = _resolve(base, f.text("formation"))
    if not formation.is_file():
        raise f.error(f"formation file {formation} not found; give a path relative to {source}",
                      "formation")
    scale = f.number("scale", 1.0, low=0.0, strict_low=True)
    kappa = f.number("kappa", 1.0, low=0.0, strict_low=True)
    mission_text = f.text("mission", None)
    mission = _resolve(base, mission_text) if mission_text else None
    if mission is not None and not mission.is_file():
        raise f.error(f"mission file {mission} not found; give a path relative to {source}",
                      "mission")

    v = f.child("vehicles")
    o = v.child("origin")
    origin = Origin(o.number("lat", Origin.lat, low=-90, high=90),
                    o.number("lon", Origin.lon, low=-180, high=180),
                    o.number("alt", Origin.alt, low=-500, high=9000))
    o.done()
    s = v.child("scatter")
    scatter = Scatter(s.number("radius", Scatter.radius, low=0.0),
                      s.number("min_separation", Scatter.min_separation, low=0.0),
                      s.integer("seed", Scatter.seed, low=0, high=2**32 - 1),
                      s.flag("around_shape", True))
    s.done()
    shared = v.flag("shared_origin", False)
    vehicles = Vehicles(
        flavour=v.text("flavour", Vehicles.flavour, FLAVOURS),
        altitude=v.number("altitude", Vehicles.altitude, low=1.0, high=500.0),
        altitude_step=v.number("altitude_step", Vehicles.altitude_step, low=0.0, high=50.0),
        speed_limit=v.number("speed_limit", Vehicles.speed_limit, low=0.0, strict_low=True,
                             high=50.0),
        geofence_radius=v.number("geofence_radius", Vehicles.geofence_radius, low=0.0,
                                 strict_low=True),
        tau=v.number("tau", Vehicles.tau, low=0.0, high=5.0),
        shared_origin=shared, origin=origin, scatter=scatter,
    )
    v.done()
    if scatter.radius > vehicles.geofence_radius:
        raise v.error(
            f"scatter radius {scatter.radius:g} m is outside the geofence "
            f"({vehicles.geofence_radius:g} m); shrink scatter.radius or grow geofence_radius",
            "scatter.radius",
        )

    c = f.child("control")
    control = Control(
        rate_hz=c.number("rate_hz", Control.rate_hz, low=1.0, high=400.0),
        stale_after=c.number("stale_after", Control.stale_after, low=0.0, strict_low=True),
        h=c.number("h", None, low=0.0, strict_low=True),
        status_hz=c.number("status_hz", Control.status_hz, low=0.1, high=50.0),
        activation_margin=c.number("activation_margin", Control.activation_margin, low=0.0,
                                   strict_low=True),
    )
    c.done()
    period = 1.0 / control.rate_hz
    if control.stale_after < 3 * period:
        raise c.error(
            f"{control.stale_after:g} s is under 3 control periods ({3 * period:g} s at "
            f"{control.rate_hz:g} Hz): every jitter would trip a hold; raise it", "stale_after")
    if control.activation_margin < 5 * period:
        raise c.error(
            f"{control.activation_margin:g} s is under 5 control periods ({5 * period:g} s): "
            "agents could receive a mode after its activation tick; raise it",
            "activation_margin")

    b = f.child("bus")
    connect = b.raw("connect", [])
    if isinstance(connect, str):
        connect = [connect]
    if not isinstance(connect, list) or not all(isinstance(e, str) and "/" in e for e in connect):
        raise b.error("must be a list of Zenoh endpoints like tcp/10.0.0.1:7447", "connect")
    hub = b.text("hub", None)
    if hub is not None and not hub.startswith(("tcp/", "udp/", "quic/", "tls/")):
        raise b.error(f"{hub!r} is not a Zenoh endpoint; write e.g. tcp/127.0.0.1:7447", "hub")
    bus = Bus(b.text("mode", Bus.mode, BUS_MODES), hub, tuple(connect))
    b.done()
    f.done()
    return SwarmConfig(name, formation, scale, kappa, vehicles, control, bus, mission, source)


def load_swarm(path: str | Path) -> SwarmConfig:
    path = Path(path)
    return parse_swarm(read_yaml(path), str(path))
