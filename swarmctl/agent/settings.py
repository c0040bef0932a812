"""The agent settings schema: everything one agent process needs, as one JSON file.

The launcher writes it (and imports only this module of the agent package); the agent reads it
(``swarmctl agent SETTINGS.json``). Each field is declared once below (swarmctl/schema.py); the
table in docs/agent.md is generated from these declarations.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from swarmctl.avoidance import Barrier
from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import check_swarm_name
from swarmctl.control import AgentRow, ControlError, Limits
from swarmctl.errors import SwarmctlError
from swarmctl.link.config import VehicleConfig
from swarmctl.link.frames import Origin
from swarmctl.schema import SchemaError, invalid, load, setting, settings, to_dict

SCHEMA = "swarmctl.agent/1"
# restarts of a crashed agent (by the launcher, or in a pod by the pod): its vehicle would hover
# with nobody to fly it
AGENT_RESTARTS = 2


class AgentError(SwarmctlError):
    """A settings file or run-time problem of one agent (names the file, field or agent)."""


@settings
class Geofence:
    """Box ``min``..``max`` (ENU, m) and/or horizontal ``radius`` (m) around the swarm origin."""

    min: tuple[float, float, float] | None = setting(None, units="m",
                                                     doc="box corner [x, y, z] (ENU)")
    max: tuple[float, float, float] | None = setting(None, units="m",
                                                     doc="opposite corner, above min on every axis")
    radius: float | None = setting(None, gt=0, units="m",
                                   doc="horizontal distance from the origin")

    def __post_init__(self) -> None:
        if (self.min is None) != (self.max is None) or self.min is not None and any(
                a >= b for a, b in zip(self.min, self.max, strict=True)):
            raise invalid("", "needs both min and max with min < max on every axis",
                          "give both corners, or neither")


@settings
class Avoidance:
    """Collision avoidance (docs/flight-safety.md): the safety filter on the formation command,
    keeping every sensed vehicle at least ``d_safe`` away, and the proximity subscription that
    senses them (swarmctl/bus/proximity.py)."""

    on: bool = setting(True, doc="false: fly the formation command unfiltered (and publish "
                                 "nothing on the proximity keys)")
    d_safe: float = setting(1.0, gt=0, units="m",
                            doc="centre-to-centre distance kept to every other vehicle "
                                "(2D: horizontal)")
    gamma: float = setting(4.0, gt=0, units="1/s",
                           doc="barrier gain: how fast the filter lets vehicles approach "
                               "d_safe; gamma x control_period <= 1")
    lead: float = setting(0.3, ge=0, le=5, units="s",
                          doc="the vehicles' velocity lag: the filter keeps their lead points "
                              "p + lead v apart")
    sensing_radius: float | None = setting(None, gt=0, units="m",
                                           doc="vehicles heard on the proximity keys; null: "
                                               "what the filter can need at max_speed")
    near_period: float = setting(0.5, gt=0, le=5, units="s",
                                 doc="at most this between the own states on the proximity keys; "
                                     "more often as a non-neighbour comes near")
    report_after: float = setting(3.0, gt=0, units="s",
                                  doc="the filter holding the agent still this long is reported "
                                      "(log, status)")
    bus: BusConfig | None = setting(None, doc="session of the proximity keys (a client of the "
                                              "router); null: the agent's own session")

    def barrier(self, max_speed: float) -> Barrier:
        return Barrier(d_safe=self.d_safe, gamma=self.gamma, max_speed=max_speed)

    def radius(self, max_speed: float, latency: float = 0.1) -> float:
        """The sensing radius: ``sensing_radius``, or what the filter can need: the barrier's
        relevant distance between lead points, plus both lead offsets (``lead v_max`` each),
        plus what two vehicles close between two of the own proximity states and their
        latency (``2 v_max (near_period + latency)``)."""
        if self.sensing_radius is not None:
            return self.sensing_radius
        return (self.barrier(max_speed).relevant_distance()
                + 2.0 * max_speed * (self.lead + self.near_period + latency))



def _swarm_name(name: str) -> None:
    try:
        check_swarm_name(name)
    except BusError as exc:
        problem, _, fix = str(exc).partition("; ")
        raise invalid("", problem, fix) from None


def _row(raw: Any, earlier: Mapping[str, Any]) -> AgentRow:
    try:
        return AgentRow.from_dict(raw, earlier["dimension"], where="row")
    except ControlError as exc:
        problem, _, fix = str(exc).partition("; ")
        raise invalid("", problem, fix) from None


def _vehicle(raw: Any, earlier: Mapping[str, Any]) -> VehicleConfig:
    if isinstance(raw, Mapping) and raw.get("sysid") is None:  # the vehicle is the agent
        raw = {**raw, "sysid": earlier["row"].id}
    return load(VehicleConfig, raw)


@settings
class AgentSettings:
    """Everything one agent needs; written by the launcher (or by hand) as one JSON file."""

    swarm: str = setting(check=_swarm_name, doc="bus key chunk: swarm/SWARM/...")
    dimension: int = setting(choices=(2, 3), doc="2: horizontal plane + altitude hold; 3: full 3D")
    row: AgentRow = setting(parse=_row, dump=AgentRow.to_dict,
                            doc="this agent's entry of the design's agents list "
                                "(docs/design-json.md)")
    h: float = setting(gt=0, doc="the design's gain")
    control_period: float = setting(gt=0, le=10, units="s",
                                    doc="ticks at k * period on the shared clock")
    vehicle: VehicleConfig = setting(parse=_vehicle, doc="the MAVLink link; sysid defaults to "
                                                         "the agent id")
    bus: BusConfig = setting(factory=BusConfig, doc="the Zenoh session")
    stale_after: float = setting(0.5, gt=0, units="s",
                                 doc="a neighbour older than this -> safe hold (>= 1 period)")
    max_speed: float = setting(3.0, gt=0, units="m/s",
                               doc="2D: horizontal norm, vz limited separately; 3D: norm")
    altitude: float = setting(10.0, gt=0, units="m",
                              doc="2D: the agent's layer; 3D: take-off altitude (swarm-frame z)")
    altitude_gain: float = setting(1.0, gt=0, units="1/s", doc="P gain of the 2D altitude loop")
    geofence: Geofence = setting(factory=Geofence, doc="any part may be null")
    origin: Origin = setting(factory=Origin, doc="swarm frame origin (ENU)")
    shared_origin: bool = setting(False, doc="true: LOCAL_POSITION_NED is already in the swarm "
                                             "frame")
    run_dir: str = setting(".", doc="directory for agent-ID.log, .csv and .summary.json")
    neighbour_wait: float = setting(30.0, gt=0, units="s",
                                    doc="bounded wait for the neighbours' liveliness tokens")
    takeoff_timeout: float = setting(60.0, gt=0, units="s", doc="bounded take-off")
    land_timeout: float = setting(60.0, gt=0, units="s", doc="bounded landing")
    status_period: float = setting(0.5, gt=0, units="s", doc="between AgentStatus messages")
    pose_period: float = setting(0.2, gt=0, units="s",
                                 doc="between states on the low-rate pose key (the GCS listens)")
    initial_command: str = setting("fly", choices=("fly", "hold"),
                                   doc="before any mode arrives: fly the zero field (acquire "
                                       "the shape) or hold")
    mode_query_timeout: float = setting(1.0, gt=0, units="s",
                                        doc="late joiners ask the GCS for the current mode")
    nice: int = setting(0, ge=0, le=19, doc="run at least this niceness; the launcher sets it "
                                            "for many agents on one host")
    realtime: int = setting(0, ge=0, le=98, doc="SCHED_RR priority from take-off on; 0 = "
                                                "ordinary scheduling")
    gcs_lost_after: float = setting(0.0, ge=0, units="s",
                                    doc="in flight, no ground station heard for this long -> "
                                        "hold; 0: no check")
    gcs_land_after: float = setting(0.0, ge=0, units="s",
                                    doc="in flight, no ground station heard for this long -> "
                                        "land; 0: no check")
    reacquire_speed: float = setting(0.0, ge=0, units="m/s",
                                     doc="speed limit right after a forced hold ends, ramping "
                                         "up to max_speed over 5 s; 0: no ramp")
    credentials: str | None = setting(None, doc="its Zenoh credential file (identity agent-ID, "
                                                "docs/security.md); null: no authentication")
    avoidance: Avoidance = setting(factory=Avoidance, doc="collision avoidance: the safety "
                                                          "filter and its proximity keys")
    clock_offset: float = setting(0.0, ge=-60, le=60, units="s",
                                  doc="tests only: this process's wall clock reads this far "
                                      "ahead (negative: behind), as on a host whose clock is "
                                      "off; 0 in flight")

    def __post_init__(self) -> None:
        if self.stale_after < self.control_period:
            raise invalid("stale_after", f"{self.stale_after:g} s is shorter than one control "
                          f"period ({self.control_period:g} s)", "make it several periods")
        if self.gcs_land_after and self.gcs_lost_after > self.gcs_land_after:
            raise invalid("gcs_land_after", f"{self.gcs_land_after:g} s is shorter than "
                          f"gcs_lost_after ({self.gcs_lost_after:g} s)",
                          "hold first, land later: make it longer")
        gamma = self.avoidance.gamma
        if self.avoidance.on and gamma * self.control_period > 1.0 + 1e-12:
            raise invalid("avoidance.gamma", f"{gamma:g} 1/s x the control period "
                          f"{self.control_period:g} s = {gamma * self.control_period:.3g} > 1: "
                          "separation is not guaranteed between ticks",
                          f"lower it to <= {1.0 / self.control_period:g} or raise the rate")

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
        return {"schema": SCHEMA, **to_dict(self)}

    def write(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path


def settings_from_dict(raw: Any, where: str = "<settings>") -> AgentSettings:
    """Validate a settings mapping into AgentSettings; every error names ``where`` and the field."""
    if isinstance(raw, Mapping):
        schema = raw.get("schema", SCHEMA)
        if schema != SCHEMA:
            raise AgentError(f"{where}: schema: {schema!r} is not {SCHEMA!r}; regenerate the "
                             "settings with this version of swarmctl")
        raw = {k: v for k, v in raw.items() if k != "schema"}
    return load(AgentSettings, raw, where, error=AgentError)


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
    loaded = settings_from_dict(raw, where=str(path))
    overrides = {k: v for k, v in overrides.items() if v is not None}
    try:
        return replace(loaded, **overrides) if overrides else loaded
    except SchemaError as exc:
        raise AgentError(f"{path} (overridden): {exc}") from None

