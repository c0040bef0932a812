"""The agent settings schema: everything one agent process needs, as one JSON file.

The launcher writes it (and imports only this module of the agent package); the agent reads it
(``swarmctl agent SETTINGS.json``). Fields and defaults are listed in docs/agent.md.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import check_swarm_name
from swarmctl.control import AgentRow, ControlError, Limits
from swarmctl.errors import SwarmctlError
from swarmctl.link.config import VehicleConfig
from swarmctl.link.errors import LinkError
from swarmctl.link.frames import Origin

SCHEMA = "swarmctl.agent/1"


class AgentError(SwarmctlError):
    """A settings file or run-time problem of one agent (names the file, field or agent)."""


@dataclass(frozen=True)
class Geofence:
    """Box ``min``..``max`` (ENU, m) and/or horizontal ``radius`` (m) around the swarm origin."""

    min: tuple[float, float, float] | None = None
    max: tuple[float, float, float] | None = None
    radius: float | None = None


@dataclass(frozen=True)
class AgentSettings:
    """Everything one agent needs; written by the launcher (or by hand) as one JSON file."""

    swarm: str
    row: AgentRow
    h: float
    dimension: int
    control_period: float
    vehicle: VehicleConfig
    bus: BusConfig = field(default_factory=BusConfig)
    stale_after: float = 0.5
    max_speed: float = 3.0
    altitude: float = 10.0  # 2D: the agent's layer; 3D: take-off altitude (swarm-frame z, m)
    altitude_gain: float = 1.0
    geofence: Geofence = field(default_factory=Geofence)
    origin: Origin = field(default_factory=Origin)
    shared_origin: bool = False
    run_dir: str = "."
    neighbour_wait: float = 30.0
    takeoff_timeout: float = 60.0
    land_timeout: float = 60.0
    status_period: float = 0.5
    pose_period: float = 0.2  # s between states on the low-rate pose key (the GCS listens there)
    initial_command: str = "fly"  # before any mode arrives: fly the zero field (acquire the shape)
    mode_query_timeout: float = 1.0
    nice: int = 0  # raise (0..19) when N agents share one host with the emulator: see docs
    realtime: int = 0  # SCHED_RR priority (1..98) from take-off on; 0 = ordinary scheduling

    @property
    def id(self) -> int:
        return self.row.id

    def limits(self) -> Limits:
        return Limits(
            max_speed=self.max_speed,
            fence_min=self.geofence.min,
            fence_max=self.geofence.max,
            fence_radius=self.geofence.radius,
            altitude=self.altitude,
            altitude_gain=self.altitude_gain,
        )

    def to_dict(self) -> dict[str, Any]:
        g = self.geofence
        return {
            "schema": SCHEMA,
            "swarm": self.swarm,
            "row": self.row.to_dict(),
            "h": self.h,
            "dimension": self.dimension,
            "control_period": self.control_period,
            "stale_after": self.stale_after,
            "max_speed": self.max_speed,
            "altitude": self.altitude,
            "altitude_gain": self.altitude_gain,
            "geofence": {
                "min": list(g.min) if g.min else None,
                "max": list(g.max) if g.max else None,
                "radius": g.radius,
            },
            "origin": {"lat": self.origin.lat, "lon": self.origin.lon, "alt": self.origin.alt},
            "shared_origin": self.shared_origin,
            "bus": self.bus.to_dict(),
            "vehicle": self.vehicle.to_dict(),
            "run_dir": self.run_dir,
            "neighbour_wait": self.neighbour_wait,
            "takeoff_timeout": self.takeoff_timeout,
            "land_timeout": self.land_timeout,
            "status_period": self.status_period,
            "pose_period": self.pose_period,
            "initial_command": self.initial_command,
            "mode_query_timeout": self.mode_query_timeout,
            "nice": self.nice,
            "realtime": self.realtime,
        }

    def write(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path


_REQUIRED = ("swarm", "row", "h", "dimension", "control_period", "vehicle")
_OPTIONAL = {
    "schema", "bus", "stale_after", "max_speed", "altitude", "altitude_gain", "geofence", "origin",
    "shared_origin", "run_dir", "neighbour_wait", "takeoff_timeout", "land_timeout",
    "status_period", "pose_period", "initial_command", "mode_query_timeout", "nice",
    "realtime",
}


def _number(raw: Mapping, name: str, where: str, default: float | None = None, *,
            positive: bool = False, low: float | None = None, high: float | None = None) -> float:
    value = raw.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise AgentError(f"{where}: field '{name}' must be a finite number, got {value!r}")
    value = float(value)
    if positive and value <= 0:
        raise AgentError(f"{where}: field '{name}' must be > 0, got {value:g}")
    if low is not None and value < low or high is not None and value > high:
        raise AgentError(f"{where}: field '{name}' = {value:g} is outside [{low}, {high}]")
    return value


def _triple(value: object, where: str) -> tuple[float, float, float]:
    if (not isinstance(value, list) or len(value) != 3 or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value)):
        raise AgentError(f"{where} must be [x, y, z] (ENU metres), got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def settings_from_dict(raw: Any, where: str = "<settings>") -> AgentSettings:
    """Validate a settings mapping into AgentSettings; every error names ``where`` and the field."""
    if not isinstance(raw, Mapping):
        raise AgentError(f"{where}: the settings must be a JSON object")
    schema = raw.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise AgentError(f"{where}: schema {schema!r} is not {SCHEMA!r}; regenerate the settings")
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise AgentError(f"{where}: missing field(s) {missing} (see docs/agent.md)")
    unknown = set(raw) - set(_REQUIRED) - _OPTIONAL
    if unknown:
        raise AgentError(f"{where}: unknown field(s) {sorted(unknown)} (see docs/agent.md)")
    try:
        swarm = check_swarm_name(raw["swarm"])
    except BusError as exc:
        raise AgentError(f"{where}: field 'swarm': {exc}") from exc
    dim = raw["dimension"]
    if dim not in (2, 3) or isinstance(dim, bool):
        raise AgentError(f"{where}: field 'dimension' must be 2 or 3, got {dim!r}")
    try:
        row = AgentRow.from_dict(raw["row"], dim, where=f"{where}: field 'row'")
    except ControlError as exc:
        raise AgentError(str(exc)) from exc
    period = _number(raw, "control_period", where, positive=True, high=10.0)
    stale = _number(raw, "stale_after", where, 0.5, positive=True)
    if stale < period:
        raise AgentError(f"{where}: field 'stale_after' ({stale:g} s) is shorter than one "
                         f"control period ({period:g} s); make it several periods")
    geo = raw.get("geofence") or {}
    if not isinstance(geo, Mapping) or set(geo) - {"min", "max", "radius"}:
        raise AgentError(f"{where}: field 'geofence' must be an object with min, max, radius")
    gmin = _triple(geo["min"], f"{where}: field 'geofence.min'") if geo.get("min") else None
    gmax = _triple(geo["max"], f"{where}: field 'geofence.max'") if geo.get("max") else None
    if (gmin is None) != (gmax is None) or gmin and any(a >= b for a, b in zip(gmin, gmax,
                                                                                 strict=True)):
        raise AgentError(f"{where}: field 'geofence' needs both min and max with min < max "
                         "on every axis")
    radius = None
    if geo.get("radius") is not None:
        radius = _number(geo, "radius", f"{where}: geofence", positive=True)
    org = raw.get("origin") or {}
    if not isinstance(org, Mapping):
        raise AgentError(f"{where}: field 'origin' must be an object with lat, lon, alt")
    origin = Origin(
        _number(org, "lat", f"{where}: origin", Origin.lat, low=-90, high=90),
        _number(org, "lon", f"{where}: origin", Origin.lon, low=-180, high=180),
        _number(org, "alt", f"{where}: origin", Origin.alt),
    )
    try:
        bus = BusConfig.from_dict(raw.get("bus", {}), where=f"{where}: field 'bus'")
    except BusError as exc:
        raise AgentError(str(exc)) from exc
    try:
        vehicle = VehicleConfig.from_dict(raw["vehicle"], row.id, where=f"{where}: field 'vehicle'")
    except LinkError as exc:
        raise AgentError(f"{where}: {exc}") from exc
    initial = raw.get("initial_command", "fly")
    if initial not in ("fly", "hold"):
        raise AgentError(f"{where}: field 'initial_command' must be 'fly' or 'hold'")
    run_dir = raw.get("run_dir", ".")
    if not isinstance(run_dir, str) or not run_dir:
        raise AgentError(f"{where}: field 'run_dir' must be a directory path")
    nice = raw.get("nice", 0)
    if not isinstance(nice, int) or isinstance(nice, bool) or not 0 <= nice <= 19:
        raise AgentError(f"{where}: field 'nice' must be an integer in 0..19, got {nice!r}")
    rt = raw.get("realtime", 0)
    if not isinstance(rt, int) or isinstance(rt, bool) or not 0 <= rt <= 98:
        raise AgentError(f"{where}: field 'realtime' must be an integer in 0..98 (a SCHED_RR "
                         f"priority; 0 = ordinary scheduling), got {rt!r}")
    shared = raw.get("shared_origin", False)
    if not isinstance(shared, bool):
        raise AgentError(f"{where}: field 'shared_origin' must be true or false")
    return AgentSettings(
        swarm=swarm,
        row=row,
        h=_number(raw, "h", where, positive=True),
        dimension=dim,
        control_period=period,
        vehicle=vehicle,
        bus=bus,
        stale_after=stale,
        max_speed=_number(raw, "max_speed", where, 3.0, positive=True),
        altitude=_number(raw, "altitude", where, 10.0, positive=True),
        altitude_gain=_number(raw, "altitude_gain", where, 1.0, positive=True),
        geofence=Geofence(gmin, gmax, radius),
        origin=origin,
        shared_origin=shared,
        run_dir=run_dir,
        neighbour_wait=_number(raw, "neighbour_wait", where, 30.0, positive=True),
        takeoff_timeout=_number(raw, "takeoff_timeout", where, 60.0, positive=True),
        land_timeout=_number(raw, "land_timeout", where, 60.0, positive=True),
        status_period=_number(raw, "status_period", where, 0.5, positive=True),
        pose_period=_number(raw, "pose_period", where, 0.2, positive=True),
        initial_command=initial,
        mode_query_timeout=_number(raw, "mode_query_timeout", where, 1.0, positive=True),
        nice=nice, realtime=rt,
    )


def load_settings(path: str | os.PathLike, **overrides: Any) -> AgentSettings:
    """Read and validate a settings file; ``overrides`` (e.g. run_dir=...) replace fields."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise AgentError(f"cannot read agent settings {path}: {exc.strerror}") from exc
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise AgentError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
                         f"{exc.msg})") from exc
    settings = settings_from_dict(raw, where=str(path))
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(settings, **overrides) if overrides else settings

