"""The emulator's configuration: a YAML/JSON file plus CLI overrides -> frozen, validated objects.

Schema (every key optional; unknown keys are errors so that typos never pass silently):

  flavour: ardupilot | px4
  origin: {lat: deg, lon: deg, alt: m AMSL}          shared local origin of the ENU frame
  vehicles: N  or  [ {sysid, home, yaw, ports, faults, rates}, ... ]
  spacing: m                                          default homes: east = spacing*(i-1)
  base_port: 14540     vehicle i sends to its companion/offboard client at base_port + i
  gcs_port: 14550      every vehicle also sends to a GCS here (0 = no GCS link)
  local_base: 14580    vehicle i binds its offboard-link socket at local_base + i (0 = any free)
  gcs_local_base: 18570  vehicle i binds its GCS-link socket at gcs_local_base + i (0 = any free)
  control_port: 0      UDP control channel on 127.0.0.1 (0 = any free port; reported when ready)
  tick_rate: 100       physics/scheduler rate, Hz
  truth_rate: 20       truth.csv rate, Hz
  tlog: false          write vehicle-<sysid>.tlog in the run directory
  faults: {...}        defaults for every vehicle (same keys as a vehicle's faults)
  rates: {MESSAGE_NAME: Hz}  defaults for every vehicle's offboard link
  params: {NAME: value}      autopilot parameter defaults for every vehicle (names and types of
                             the flavour's table, sim/params.py; values a vehicle saved win)
  state_dir: path            where vehicles keep their parameters between runs
                             (default <run-dir>/sim-state)

A vehicle entry:
  sysid: 1..255 (default: position in the list + 1)
  home: {east, north, up} metres from the origin, or {lat, lon, alt}
  yaw: initial heading, degrees clockwise from north
  ports: {client, gcs, local, gcs_local}
  faults: {loss_in, loss_out: probability 0..1, latency, jitter: s, position_noise: m (1 sigma),
           wind: [east, north, up] m/s, die_at: s after start}
  rates: {MESSAGE_NAME: Hz}   offboard-link rates (0 = off)
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sim.errors import SimError
from sim.flavours import FLAVOURS
from sim.geo import Origin


@dataclass(frozen=True)
class Faults:
    loss_in: float = 0.0
    loss_out: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    position_noise: float = 0.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    die_at: float | None = None


@dataclass(frozen=True)
class Ports:
    client: int
    gcs: int
    local: int
    gcs_local: int


@dataclass(frozen=True)
class VehicleConfig:
    sysid: int
    home: tuple[float, float, float]  # east, north, up metres from the origin
    yaw_deg: float
    ports: Ports
    faults: Faults
    rates: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SimConfig:
    flavour: str
    origin: Origin
    vehicles: tuple[VehicleConfig, ...]
    control_port: int = 0
    tick_rate: float = 100.0
    truth_rate: float = 20.0
    tlog: bool = False
    params: dict[str, float] = field(default_factory=dict)
    source: str = "<command line>"
    state_dir: str | None = None


TOP_KEYS = {"flavour", "origin", "vehicles", "spacing", "base_port", "gcs_port", "local_base",
            "gcs_local_base", "control_port", "tick_rate", "truth_rate", "tlog", "faults", "rates",
            "params", "state_dir"}
VEHICLE_KEYS = {"sysid", "home", "yaw", "ports", "faults", "rates"}
FAULT_KEYS = set(Faults.__dataclass_fields__)
PORT_KEYS = {"client", "gcs", "local", "gcs_local"}

MAX_VEHICLES = 2000
DEFAULTS: dict[str, Any] = {"flavour": "ardupilot", "spacing": 3.0, "base_port": 14540,
                            "gcs_port": 14550, "local_base": 14580, "gcs_local_base": 18570,
                            "control_port": 0, "tick_rate": 100.0, "truth_rate": 20.0,
                            "tlog": False}


class _Where:
    """Builds error messages that name the file and the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, problem: str, fix: str) -> SimError:
        return SimError(f"{self.source}: field '{path}': {problem}; {fix}")

    def keys(self, data: Any, allowed: set[str], path: str) -> dict:
        if not isinstance(data, dict):
            raise self.fail(path, f"expected a mapping, got {type(data).__name__}",
                            f"write it as {{key: value}} with keys {sorted(allowed)}")
        unknown = sorted(set(map(str, data)) - allowed)
        if unknown:
            raise self.fail(f"{path}.{unknown[0]}" if path else unknown[0], "unknown key",
                            f"use one of {sorted(allowed)}")
        return data

    def number(self, value: Any, path: str, lo: float | None = None, hi: float | None = None,
               integer: bool = False) -> float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok and integer and not float(value).is_integer():
            ok = False
        if not ok or not math.isfinite(value):
            kind = "an integer" if integer else "a finite number"
            raise self.fail(path, f"expected {kind}, got {value!r}", f"give {kind}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.fail(path, f"{value} is out of range",
                            f"use a value in [{lo if lo is not None else '-inf'}, "
                            f"{hi if hi is not None else 'inf'}]")
        return int(value) if integer else float(value)

    def port(self, value: Any, path: str) -> int:
        return int(self.number(value, path, 0, 65535, integer=True))


def load_file(path: str | Path) -> dict:
    """Read a YAML or JSON config file into a dict (SimError if unreadable)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise SimError(f"cannot read config file {p}: {exc.strerror}; "
                       "check the --config path") from None
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # yaml/json syntax errors carry line numbers
        raise SimError(f"{p}: not valid {'JSON' if p.suffix == '.json' else 'YAML'}: {exc}; "
                       "fix the syntax") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SimError(f"{p}: the top level must be a mapping of keys, got {type(data).__name__}; "
                       f"use keys {sorted(TOP_KEYS)}")
    return data


def _faults(w: _Where, data: Any, path: str, base: Faults) -> Faults:
    if data is None:
        return base
    w.keys(data, FAULT_KEYS, path)
    out = {}
    for key in ("loss_in", "loss_out"):
        if key in data:
            out[key] = w.number(data[key], f"{path}.{key}", 0.0, 1.0)
    for key in ("latency", "jitter", "position_noise"):
        if key in data:
            out[key] = w.number(data[key], f"{path}.{key}", 0.0, 60.0)
    if "wind" in data:
        wind = data["wind"]
        if not isinstance(wind, list | tuple) or len(wind) != 3:
            raise w.fail(f"{path}.wind", f"expected [east, north, up] m/s, got {wind!r}",
                         "give three numbers, e.g. [1.0, 0.0, 0.0]")
        out["wind"] = tuple(w.number(v, f"{path}.wind[{k}]", -50, 50) for k, v in enumerate(wind))
    if "die_at" in data:
        out["die_at"] = (None if data["die_at"] is None
                         else w.number(data["die_at"], f"{path}.die_at", 0.0))
    return replace(base, **out)


def _rates(w: _Where, data: Any, path: str) -> dict[str, float]:
    from sim.telemetry import TELEMETRY

    if data is None:
        return {}
    w.keys(data, set(TELEMETRY), path)
    return {str(k): w.number(v, f"{path}.{k}", 0.0, 1000.0) for k, v in data.items()}


def _home(w: _Where, data: Any, path: str, origin: Origin) -> tuple[float, float, float]:
    if isinstance(data, dict) and {"lat", "lon"} & set(data):
        w.keys(data, {"lat", "lon", "alt"}, path)
        for key in ("lat", "lon"):
            if key not in data:
                raise w.fail(f"{path}.{key}", "missing", "give lat, lon (and alt) together")
        lat = w.number(data["lat"], f"{path}.lat", -90, 90)
        lon = w.number(data["lon"], f"{path}.lon", -180, 180)
        alt = w.number(data.get("alt", origin.alt), f"{path}.alt", -500, 9000)
        e, n, u = origin.to_local(lat, lon, alt)
        if math.hypot(float(e), float(n)) > 50_000:
            raise w.fail(path, "home is more than 50 km from the origin",
                         "move the origin near the vehicles (flat-earth model)")
        return float(e), float(n), float(u)
    w.keys(data, {"east", "north", "up"}, path)
    return tuple(w.number(data.get(k, 0.0), f"{path}.{k}", -50_000, 50_000)
                 for k in ("east", "north", "up"))


def build(data: dict, overrides: dict[str, Any] | None = None,
          source: str = "<command line>") -> SimConfig:
    """Validate a config mapping, apply CLI overrides (non-None values win), return SimConfig.

    overrides may hold any top-level key plus: vehicles (int), faults (dict of fault fields for
    every vehicle), rates (dict), die (list of (sysid, t)).
    """
    w = _Where(source)
    w.keys(data, TOP_KEYS, "")
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    top = {**DEFAULTS, **{k: v for k, v in data.items() if k in DEFAULTS}}
    for key in DEFAULTS:
        if key in overrides:
            top[key] = overrides[key]
    flavour = top["flavour"]
    if not isinstance(flavour, str) or flavour not in FLAVOURS:
        raise w.fail("flavour", f"unknown flavour {flavour!r}", f"use one of {sorted(FLAVOURS)}")
    origin_data = w.keys(data.get("origin", {}) or {}, {"lat", "lon", "alt"}, "origin")
    if "origin" in overrides:
        origin_data = overrides["origin"]
    default_origin = Origin()
    origin = Origin(
        lat=w.number(origin_data.get("lat", default_origin.lat), "origin.lat", -89, 89),
        lon=w.number(origin_data.get("lon", default_origin.lon), "origin.lon", -180, 180),
        alt=w.number(origin_data.get("alt", default_origin.alt), "origin.alt", -500, 9000),
    )
    spacing = w.number(top["spacing"], "spacing", 0, 1000)
    base_port = w.port(top["base_port"], "base_port")
    gcs_port = w.port(top["gcs_port"], "gcs_port")
    local_base = w.port(top["local_base"], "local_base")
    gcs_local_base = w.port(top["gcs_local_base"], "gcs_local_base")
    default_faults = _faults(w, data.get("faults"), "faults", Faults())
    default_rates = _rates(w, data.get("rates"), "rates")
    default_rates.update(_rates(w, overrides.get("rates"), "--rate"))

    entries = data.get("vehicles", None)
    listed: dict[int, dict] = {}
    where: dict[int, str] = {}
    count = None
    if isinstance(entries, int) and not isinstance(entries, bool):
        count = int(w.number(entries, "vehicles", 1, MAX_VEHICLES, integer=True))
    elif isinstance(entries, list):
        for k, entry in enumerate(entries):
            path = f"vehicles[{k}]"
            w.keys(entry, VEHICLE_KEYS, path)
            sysid = int(w.number(entry.get("sysid", k + 1), f"{path}.sysid", 1, 255, integer=True))
            if sysid in listed:
                raise w.fail(f"{path}.sysid", f"sysid {sysid} appears twice",
                             "give every vehicle its own sysid")
            listed[sysid] = entry
            where[sysid] = path
        count = max(listed) if listed else None
    elif entries is not None:
        raise w.fail("vehicles", f"expected a count or a list, got {entries!r}",
                     "write `vehicles: 4` or a list of vehicle entries")
    if "vehicles" in overrides:
        n = int(w.number(overrides["vehicles"], "--vehicles", 1, MAX_VEHICLES, integer=True))
        too_high = [s for s in listed if s > n]
        if too_high:
            raise SimError(f"{source}: vehicles lists sysid {too_high[0]} but --vehicles is {n}; "
                           f"raise --vehicles to {max(listed)} or remove that entry")
        count = n
    if count is None:
        count = 1

    die = dict(overrides.get("die", []))
    for sysid in die:
        if not 1 <= sysid <= count:
            raise SimError(f"--die {sysid}@...: there is no vehicle {sysid} "
                           f"(vehicles are 1..{count}); name an existing sysid")
    fault_override = overrides.get("faults", {})
    vehicles = []
    for index in range(1, count + 1):
        # MAVLink system ids are 8 bits: past 255 vehicles (benchmarks) sysids repeat, each
        # vehicle still has its own sockets; ports and default homes follow the index
        sysid = (index - 1) % 255 + 1
        entry = listed.get(index, {})
        path = where.get(sysid, f"vehicles[sysid={sysid}]")
        if "home" in entry:
            home = _home(w, entry["home"], f"{path}.home", origin)
        else:
            home = (spacing * (index - 1), 0.0, 0.0)
        yaw = w.number(entry.get("yaw", 0.0), f"{path}.yaw", -360, 360)
        pdata = w.keys(entry.get("ports", {}) or {}, PORT_KEYS, f"{path}.ports")

        def derived(base: int, key: str, index: int = index, pdata: dict = pdata,
                    path: str = path) -> int:
            if key in pdata:
                return w.port(pdata[key], f"{path}.ports.{key}")
            if base and base + index > 65535:
                raise w.fail(f"{path}.ports.{key}", f"{base} + {index} is past port 65535",
                             "lower the base port or the number of vehicles")
            return base + index if base else 0

        ports = Ports(client=derived(base_port, "client"),
                      gcs=w.port(pdata.get("gcs", gcs_port), f"{path}.ports.gcs"),
                      local=derived(local_base, "local"),
                      gcs_local=derived(gcs_local_base, "gcs_local"))
        if ports.client == 0:
            raise w.fail(f"{path}.ports.client", "the companion client port cannot be 0",
                         "give a port (or a non-zero base_port)")
        faults = _faults(w, entry.get("faults"), f"{path}.faults", default_faults)
        if fault_override:
            faults = _faults(w, fault_override, "command-line faults", faults)
        if sysid in die and index <= 255:
            faults = replace(faults, die_at=float(die[sysid]))
        rates = {**default_rates, **_rates(w, entry.get("rates"), f"{path}.rates")}
        vehicles.append(VehicleConfig(sysid, home, yaw, ports, faults, rates))

    params = _params(w, data.get("params", {}) or {}, flavour)
    state_dir = overrides.get("state_dir", data.get("state_dir"))
    if state_dir is not None and not isinstance(state_dir, str):
        raise w.fail("state_dir", f"expected a directory path, got {state_dir!r}",
                     "give a path, e.g. state_dir: runs/state")
    cfg = SimConfig(
        flavour=flavour, origin=origin, vehicles=tuple(vehicles),
        control_port=w.port(top["control_port"], "control_port"),
        tick_rate=w.number(top["tick_rate"], "tick_rate", 10, 1000),
        truth_rate=w.number(top["truth_rate"], "truth_rate", 0, 1000),
        tlog=bool(top["tlog"]), params=params, source=source, state_dir=state_dir,
    )
    check_ports(cfg)
    return cfg


def _params(w: _Where, data: Any, flavour: str) -> dict[str, float]:
    """Parameter defaults: names of the flavour's table, values of the parameter's type."""
    from sim import params as P

    specs = P.table(flavour)
    if not isinstance(data, dict):
        raise w.fail("params", f"expected a mapping of NAME: value, got {type(data).__name__}",
                     "write params: {GUID_TIMEOUT: 3}")
    out = {}
    for name, value in data.items():
        path = f"params.{name}"
        spec = specs.get(str(name))
        if spec is None:
            close = [n for n in specs if n.split("_")[0] == str(name).split("_")[0]]
            raise w.fail(path, f"not a parameter of the {flavour} flavour",
                         f"use one of {close or sorted(specs)}")
        if spec.read_only:
            raise w.fail(path, "is set by the emulator (read-only)", "remove it")
        number = w.number(value, path, integer=spec.type != P.REAL32)
        checked = P.check_set("ardupilot", spec, float(number), spec.type)
        if isinstance(checked, str):
            raise w.fail(path, checked, "give a value of the parameter's type")
        out[str(name)] = checked
    return out


def check_ports(cfg: SimConfig) -> None:
    """Static collisions: two sockets of ours on one port, or a client port equal to one of ours."""
    bound: dict[int, str] = {}
    for v in cfg.vehicles:
        for port, what in ((v.ports.local, "local"), (v.ports.gcs_local, "gcs_local")):
            if port == 0:
                continue
            if port in bound:
                raise SimError(f"{cfg.source}: vehicle {v.sysid} ports.{what} = {port} is also "
                               f"{bound[port]}; give each vehicle socket its own port")
            bound[port] = f"vehicle {v.sysid} ports.{what}"
    clients: dict[int, int] = {}
    for v in cfg.vehicles:
        if v.ports.client in bound:
            raise SimError(f"{cfg.source}: vehicle {v.sysid} ports.client = {v.ports.client} is "
                           f"the emulator's own {bound[v.ports.client]}; "
                           "move base_port or local_base")
        if v.ports.client in clients:
            raise SimError(f"{cfg.source}: vehicles {clients[v.ports.client]} and {v.sysid} both "
                           f"send to client port {v.ports.client}; give each its own ports.client")
        clients[v.ports.client] = v.sysid
        if v.ports.gcs and (v.ports.gcs in bound or v.ports.gcs in clients):
            raise SimError(f"{cfg.source}: vehicle {v.sysid} ports.gcs = {v.ports.gcs} collides "
                           "with another port of the layout; pick a different --gcs-port")


def to_dict(cfg: SimConfig) -> dict:
    """The fully resolved config as a mapping that build() reads back to the same SimConfig."""
    return {
        "flavour": cfg.flavour,
        "origin": {"lat": cfg.origin.lat, "lon": cfg.origin.lon, "alt": cfg.origin.alt},
        "control_port": cfg.control_port, "tick_rate": cfg.tick_rate,
        "truth_rate": cfg.truth_rate, "tlog": cfg.tlog, "params": dict(cfg.params),
        "state_dir": cfg.state_dir,
        "vehicles": [{
            "sysid": v.sysid,
            "home": dict(zip(("east", "north", "up"), v.home, strict=True)),
            "yaw": v.yaw_deg,
            "ports": {"client": v.ports.client, "gcs": v.ports.gcs, "local": v.ports.local,
                      "gcs_local": v.ports.gcs_local},
            "faults": {**{k: getattr(v.faults, k) for k in FAULT_KEYS if k != "wind"},
                       "wind": list(v.faults.wind)},
            "rates": dict(v.rates),
        } for v in cfg.vehicles],
    }


def only(cfg: SimConfig, sysid: int) -> SimConfig:
    """The same layout restricted to one vehicle (for one-vehicle-per-process runs)."""
    keep = tuple(v for v in cfg.vehicles if v.sysid == sysid)
    if not keep:
        raise SimError(f"--only {sysid}: there is no vehicle with that sysid in {cfg.source}; "
                       f"use one of {[v.sysid for v in cfg.vehicles]}")
    return replace(cfg, vehicles=keep, control_port=0)
