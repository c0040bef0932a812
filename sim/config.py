"""The emulator's configuration: a YAML/JSON file plus command-line overrides -> one frozen,
validated SimConfig.

Every field is declared once below with the schema helper (swarmctl/schema.py, the one swarmctl
module sim/ may import): its type, default, bounds, units and doc. The file format is
SimConfig's fields, every key optional; unknown keys, wrong types and values out of range are
SimErrors `FILE: FIELD: problem; fix` (e.g. `run/sim.yaml: vehicles[2].faults.loss_in: must be
<= 1, got 1.5; give a number in [0, 1] (...)`). docs/emulator.md has the tables.

`vehicles` is a count (`vehicles: 8`: sysids 1..8) or a list of entries with VehicleConfig's
fields, each optional. Resolving the layout fills what an entry leaves out from the top level:
  sysid       its position in the list + 1
  home        east = spacing x (i - 1) m; {east, north, up} metres or {lat, lon, alt}
  ports       client = base_port + i, gcs = gcs_port, local = local_base + i,
              gcs_local = gcs_local_base + i (a base of 0: any free port; client needs one)
  faults      the top level's faults, the entry's own keys layered on them
  rates       the top level's rates, the entry's own on top
  signing_key the top level's key file
A resolved SimConfig written with `to_dict` reads back to the same object (its entries are
complete; a list holds at most 255, one per sysid), which is how one-process-per-vehicle
children get their layout.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from sim.errors import SimError
from sim.flavours import FLAVOURS
from sim.geo import Origin
from swarmctl.schema import (
    SchemaError,
    describe,
    internal,
    invalid,
    load,
    parse_yaml,
    setting,
    settings,
    suggest,
    to_dict,
)

__all__ = ["Faults", "Home", "Ports", "Separation", "SimConfig", "VehicleConfig", "build",
           "check_ports", "load_file", "only", "to_dict"]

MAX_VEHICLES = 2000  # benchmarks; MAVLink system ids are 8 bits, so past 255 sysids repeat
MAX_SYSID = 255
LOCAL_REACH = 50_000.0  # m: the flat-earth model's reach around the origin


# --------------------------------------------------------------------------- per vehicle
@settings
class Faults:
    """Faults injected on one vehicle's links and sensors (default: none)."""

    loss_in: float = setting(0.0, ge=0, le=1,
                             doc="probability of losing each datagram the vehicle receives")
    loss_out: float = setting(0.0, ge=0, le=1,
                              doc="probability of losing each datagram the vehicle sends")
    latency: float = setting(0.0, ge=0, le=60, units="s",
                             doc="delay of every datagram, each direction")
    jitter: float = setting(0.0, ge=0, le=60, units="s", doc="extra uniform 0..jitter delay")
    position_noise: float = setting(0.0, ge=0, le=60, units="m",
                                    doc="1-sigma noise on reported positions (truth stays true)")
    wind: tuple[float, float, float] = setting((0.0, 0.0, 0.0), ge=-50, le=50, units="m/s",
                                               doc="[east, north, up] drift in the air")
    die_at: float | None = setting(None, ge=0, units="s",
                                   doc="the vehicle stops answering this long after start")

    @property
    def faulty(self) -> bool:
        """Whether the links drop or delay anything."""
        return bool(self.loss_in or self.loss_out or self.latency or self.jitter)


def _ipv4(text: str) -> None:
    import ipaddress

    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        raise invalid("", f"{text!r} is not an IPv4 address", "write e.g. 10.0.0.2") from None


@settings
class Ports:
    """One vehicle's UDP ports (on 127.0.0.1 unless ``client_host``/``host`` say otherwise: a
    vehicle and its companion computer on different hosts)."""

    client: int = setting(ge=0, le=65535, doc="the vehicle sends to its companion client here")
    gcs: int = setting(ge=0, le=65535, doc="the vehicle also sends to a GCS here (0: no GCS link)")
    local: int = setting(ge=0, le=65535, doc="the vehicle's offboard socket (0: any free port)")
    gcs_local: int = setting(ge=0, le=65535, doc="the vehicle's GCS socket (0: any free port)")
    client_host: str = setting("127.0.0.1", check=_ipv4,
                               doc="the companion client's IPv4 address (offboard link)")
    host: str = setting("127.0.0.1", check=_ipv4,
                        doc="the IPv4 address the vehicle's offboard socket binds")

    def __post_init__(self) -> None:
        if self.client == 0:
            raise invalid("client", "the companion client port cannot be 0",
                          "give a port (or a non-zero base_port)")


@settings
class Home:
    """A home as a config file writes it: metres from the origin, or a global position."""

    east: float | None = setting(None, ge=-LOCAL_REACH, le=LOCAL_REACH, units="m")
    north: float | None = setting(None, ge=-LOCAL_REACH, le=LOCAL_REACH, units="m")
    up: float | None = setting(None, ge=-LOCAL_REACH, le=LOCAL_REACH, units="m")
    lat: float | None = setting(None, ge=-90, le=90, units="deg")
    lon: float | None = setting(None, ge=-180, le=180, units="deg")
    alt: float | None = setting(None, ge=-500, le=9000, units="m",
                                doc="AMSL, with lat and lon (default: the origin's)")

    def __post_init__(self) -> None:
        if self.lat is None and self.lon is None:
            if self.alt is not None:
                raise invalid("alt", "goes with lat and lon",
                              "give up (metres above the origin), or lat and lon too")
            return
        for name in ("east", "north", "up"):
            if getattr(self, name) is not None:
                raise invalid(name, "mixes metres from the origin with lat/lon",
                              "give either east/north/up or lat/lon/alt")
        for name in ("lat", "lon"):
            if getattr(self, name) is None:
                raise invalid(name, "missing", "give lat, lon (and alt) together")

    def enu(self, origin: Origin) -> tuple[float, float, float]:
        """East, north, up metres from the origin."""
        if self.lat is None:
            return (self.east or 0.0, self.north or 0.0, self.up or 0.0)
        e, n, u = origin.to_local(self.lat, self.lon, origin.alt if self.alt is None else
                                  self.alt)
        if math.hypot(float(e), float(n)) > LOCAL_REACH:
            raise invalid("", "home is more than 50 km from the origin",
                          "move the origin near the vehicles (flat-earth model)")
        return float(e), float(n), float(u)


def _home(raw: Any, _earlier: Mapping[str, Any]) -> tuple[float, float, float]:
    """A resolved home: {east, north, up} or [east, north, up] (a global one is converted with
    the origin when the layout is resolved)."""
    if isinstance(raw, Mapping):
        home = load(Home, raw)
        if home.lat is not None:
            raise invalid("", "a global home (lat, lon) needs the emulator config's origin",
                          "give it in the emulator config, or as east/north/up metres")
        return home.enu(Origin())
    if isinstance(raw, list | tuple) and len(raw) == 3:
        return load(Home, dict(zip(("east", "north", "up"), raw, strict=True))).enu(Origin())
    raise invalid("", f"expected {{east, north, up}} or {{lat, lon, alt}}, got {describe(raw)}",
                  "write e.g. home: {east: 3, north: 0, up: 0}")


def _home_dump(home: tuple[float, float, float]) -> dict[str, float]:
    return dict(zip(("east", "north", "up"), home, strict=True))


def _rate_names(rates: dict[str, float]) -> None:
    if not rates:
        return
    from sim.telemetry import TELEMETRY  # pymavlink's dialect: only when rates are given

    for name in rates:
        if name not in TELEMETRY:
            raise invalid(name, "not a streamed message", suggest(name, list(TELEMETRY)))


def _rates(doc: str) -> Any:
    return setting(factory=dict, ge=0, le=1000, units="Hz", check=_rate_names, doc=doc)


def _signing_key(doc: str) -> Any:
    return setting(None, doc=doc)


@settings
class VehicleConfig:
    """One vehicle of the layout, resolved (an entry in a file may leave out any field)."""

    sysid: int = setting(ge=1, le=MAX_SYSID, doc="MAVLink system id (default: list position + 1)")
    home: tuple[float, float, float] = setting(
        parse=_home, dump=_home_dump, units="m",
        doc="{east, north, up} from the origin or {lat, lon, alt} (default: east = spacing "
            "x (sysid - 1))")
    ports: Ports = setting(doc="each port defaults from the top level's bases")
    yaw: float = setting(0.0, ge=-360, le=360, units="deg",
                         doc="initial heading, clockwise from north")
    faults: Faults = setting(factory=Faults, doc="layered on the top level's faults")
    rates: dict[str, float] = _rates("offboard-link rates (0: off), on the top level's")
    signing_key: Path | None = _signing_key(
        "MAVLink 2 signing key file (one passphrase line, key = its SHA-256, mode 0600); "
        "default: the top level's; null: unsigned")


# --------------------------------------------------------------------------- whole emulator
@settings
class Separation:
    """The separation monitor on ground truth (sim/separation.py), every physics tick."""

    warn_distance: float = setting(1.0, gt=0, le=1000, units="m",
                                   doc="two airborne vehicles closer than this: a near miss")
    collision_distance: float = setting(0.6, gt=0, le=1000, units="m",
                                        doc="closer than this: a collision (two vehicle radii)")
    on_collision: str = setting("record", choices=("record", "crash"),
                                doc="crash: both vehicles stop answering and fall")

    def __post_init__(self) -> None:
        if self.collision_distance > self.warn_distance:
            raise invalid("collision_distance", f"{self.collision_distance:g} m is more than "
                          f"warn_distance ({self.warn_distance:g} m)",
                          "make it at most warn_distance")


def _params(raw: Any, earlier: Mapping[str, Any]) -> dict[str, float]:
    """Parameter defaults: names of the flavour's table, values of the parameter's type."""
    from sim import params as P

    flavour = earlier.get("flavour", "ardupilot")
    if not isinstance(raw, Mapping):
        raise invalid("", f"expected a mapping of NAME: value, got {describe(raw)}",
                      "write params: {GUID_TIMEOUT: 3}")
    specs = P.table(flavour)
    out = {}
    for key, value in raw.items():
        name = str(key)
        spec = specs.get(name)
        if spec is None:
            raise invalid(name, f"not a parameter of the {flavour} flavour",
                          suggest(name, list(specs)))
        if spec.read_only:
            raise invalid(name, "is set by the emulator (read-only)", "remove it")
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
                value):
            raise invalid(name, f"expected a number, got {describe(value)}",
                          "give a number of the parameter's type")
        checked = P.check_set("ardupilot", spec, float(value), spec.type)
        if isinstance(checked, str):
            raise invalid(name, checked, "give a value of the parameter's type")
        out[name] = checked
    return out


def _vehicles(raw: Any, earlier: Mapping[str, Any]) -> tuple[VehicleConfig, ...]:
    """`vehicles: N` or a list of entries -> every vehicle, resolved (module docstring)."""
    if isinstance(raw, tuple) and all(isinstance(v, VehicleConfig) for v in raw):
        return raw  # already resolved (built in code, or checked again)
    listed: dict[int, tuple[Mapping[str, Any], str]] = {}
    if isinstance(raw, numbers.Integral) and not isinstance(raw, bool):
        count = int(raw)
        if not 1 <= count <= MAX_VEHICLES:
            raise invalid("", f"must be in 1..{MAX_VEHICLES}, got {count}",
                          f"give a count of 1..{MAX_VEHICLES} (MAVLink sysids repeat past 255)")
    elif isinstance(raw, list | tuple):
        for k, entry in enumerate(raw):
            where = f"[{k}]"
            if isinstance(entry, VehicleConfig):
                entry = to_dict(entry)
            if not isinstance(entry, Mapping):
                raise invalid(where, f"expected a mapping, got {describe(entry)}",
                              "write each vehicle as {sysid: 1, home: {...}, ...}")
            sysid = entry.get("sysid")
            sysid = k + 1 if sysid is None else sysid
            if not (isinstance(sysid, numbers.Real) and not isinstance(sysid, bool)
                    and float(sysid).is_integer() and 1 <= sysid <= MAX_SYSID):
                _entry(entry, k + 1, where, earlier)  # the schema says what is wrong with it
            sysid = int(sysid)
            if sysid in listed:
                raise invalid(f"{where}.sysid", f"sysid {sysid} appears twice",
                              "give every vehicle its own sysid")
            listed[sysid] = (entry, where)
        if not listed:
            raise invalid("", "is an empty list", "list at least one vehicle, or give a count")
        count = max(listed)
    else:
        raise invalid("", f"expected a count or a list, got {describe(raw)}",
                      "write `vehicles: 4` or a list of vehicle entries")
    out = []
    for index in range(1, count + 1):
        sysid = (index - 1) % MAX_SYSID + 1
        entry, where = listed.get(index, ({}, f"[sysid={sysid}]"))
        out.append(_entry(entry, index, where, earlier))
    return tuple(out)


def _entry(entry: Mapping[str, Any], index: int, where: str,
           top: Mapping[str, Any]) -> VehicleConfig:
    """Vehicle number `index` (1-based) from its entry and the layout's defaults."""
    try:
        raw = dict(entry)
        raw.setdefault("sysid", (index - 1) % MAX_SYSID + 1)
        home = raw.get("home")
        if home is None:
            raw["home"] = (top["spacing"] * (index - 1), 0.0, 0.0)
        elif isinstance(home, Mapping) and {"lat", "lon"} & set(home):
            try:
                raw["home"] = load(Home, home).enu(top["origin"])
            except SchemaError as exc:
                raise exc.within("home") from None
        ports = raw.get("ports")
        ports = {} if ports is None else ports
        if isinstance(ports, Mapping):
            derived = {"gcs": top["gcs_port"]}
            for key, base in (("client", top["base_port"]), ("local", top["local_base"]),
                              ("gcs_local", top["gcs_local_base"])):
                if key in ports:
                    continue
                if base and base + index > 65535:
                    raise invalid(f"ports.{key}", f"{base} + {index} is past port 65535",
                                  "lower the base port or the number of vehicles")
                derived[key] = base + index if base else 0
            raw["ports"] = {**derived, **ports}
        faults = raw.get("faults")
        if faults is None:
            raw["faults"] = top["faults"]
        elif isinstance(faults, Mapping):
            raw["faults"] = {**to_dict(top["faults"]), **faults}
        rates = raw.get("rates")
        if rates is None:
            raw["rates"] = dict(top["rates"])
        elif isinstance(rates, Mapping):
            raw["rates"] = {**top["rates"], **rates}
        if raw.get("signing_key") is None:
            raw["signing_key"] = top["signing_key"]
        return load(VehicleConfig, raw)
    except SchemaError as exc:
        raise exc.within(where) from None


@settings
class SimConfig:
    """The emulator: its flavour, origin, vehicles, rates and records."""

    flavour: str = setting("ardupilot", choices=tuple(FLAVOURS), doc="autopilot behaviour")
    origin: Origin = setting(factory=Origin, doc="shared origin of the common ENU frame")
    spacing: float = setting(3.0, ge=0, le=1000, units="m",
                             doc="default homes on a line: east = spacing x (sysid - 1)")
    base_port: int = setting(14540, ge=0, le=65535,
                             doc="vehicle i sends to its companion client at base_port + i")
    gcs_port: int = setting(14550, ge=0, le=65535,
                            doc="every vehicle also sends to a GCS here (0: no GCS link)")
    local_base: int = setting(14580, ge=0, le=65535,
                              doc="vehicle i binds its offboard socket at local_base + i "
                                  "(0: any free port)")
    gcs_local_base: int = setting(18570, ge=0, le=65535,
                                  doc="vehicle i binds its GCS socket at gcs_local_base + i "
                                      "(0: any free port)")
    control_port: int = setting(0, ge=0, le=65535,
                                doc="UDP control channel on 127.0.0.1 (0: any free port)")
    tick_rate: float = setting(100.0, ge=10, le=1000, units="Hz",
                               doc="physics and scheduler rate (caps every message rate)")
    truth_rate: float = setting(20.0, ge=0, le=1000, units="Hz", doc="truth.csv rate (0: off)")
    tlog: bool = setting(False, doc="write vehicle-<sysid>.tlog, both directions")
    faults: Faults = setting(factory=Faults, doc="every vehicle's faults")
    rates: dict[str, float] = _rates("every vehicle's offboard-link rates (0: off)")
    params: dict[str, float] = setting(
        factory=dict, parse=_params,
        doc="parameter defaults of every vehicle (the flavour's names and types); values a "
            "vehicle saved win")
    state_dir: str | None = setting(None, doc="where vehicles keep their parameters between "
                                              "runs (default <run-dir>/sim-state)")
    signing_key: Path | None = _signing_key("every vehicle's signing key file unless its entry "
                                            "names its own; null: unsigned")
    separation: Separation = setting(factory=Separation, doc="the separation monitor")
    vehicles: tuple[VehicleConfig, ...] = setting(
        1, parse=_vehicles, doc="a count (vehicles: 8) or a list of entries")
    source: str = internal("<command line>")


# --------------------------------------------------------------------------- reading
def load_file(path: str | Path) -> dict:
    """Read a YAML or JSON config file into a dict (SimError if unreadable)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SimError(f"cannot read config file {p}: {exc.strerror}; "
                       "check the --config path") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SimError(f"{p}: not a text file (not UTF-8); give a YAML or JSON config") from None
    kind = "JSON" if p.suffix.lower() == ".json" else "YAML"
    try:
        data = json.loads(text) if kind == "JSON" else parse_yaml(text)
    except Exception as exc:  # yaml/json syntax errors carry line numbers
        raise SimError(f"{p}: not valid {kind}: {exc}; fix the syntax") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SimError(f"{p}: the top level must be a mapping of keys, got "
                       f"{type(data).__name__}; use keys like flavour, vehicles, faults")
    return data


TOP_OVERRIDES = ("flavour", "spacing", "base_port", "gcs_port", "local_base", "gcs_local_base",
                 "control_port", "tick_rate", "truth_rate", "tlog", "state_dir", "signing_key",
                 "origin")


def build(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
          source: str = "<command line>", base_dir: Path | None = None) -> SimConfig:
    """Validate a config mapping, apply command-line overrides (non-None values win), resolve
    the layout. Relative signing-key paths in `data` are relative to `base_dir` (the config
    file's folder).

    overrides may hold the top-level keys of TOP_OVERRIDES plus: vehicles (a count), faults
    (fault fields for every vehicle, over their own), rates (added to every vehicle's),
    separation (its fields), die (list of (sysid, t)).
    """
    if not isinstance(data, Mapping):
        raise SimError(f"{source}: the config must be a mapping of keys, got {describe(data)}; "
                       "use keys like flavour, vehicles, faults")
    raw = _with_key_paths(dict(data), base_dir)
    o = {k: v for k, v in (overrides or {}).items() if v is not None}
    for key in TOP_OVERRIDES:
        if key in o:
            raw[key] = o[key]
    if "rates" in o:
        raw["rates"] = {**(raw.get("rates") or {}), **o["rates"]} if isinstance(
            raw.get("rates") or {}, Mapping) else raw.get("rates")
    if "separation" in o:
        sep = raw.get("separation") or {}
        raw["separation"] = {**sep, **o["separation"]} if isinstance(sep, Mapping) else sep
    if "vehicles" in o:
        raw["vehicles"] = _count_override(raw.get("vehicles"), o["vehicles"], source)
    cfg = replace(load(SimConfig, raw, source, error=SimError), source=source)
    if o.get("faults"):
        vehicles = tuple(replace(v, faults=load(Faults, {**to_dict(v.faults), **o["faults"]},
                                                "command line", path="faults", error=SimError))
                         for v in cfg.vehicles)
        cfg = replace(cfg, vehicles=vehicles)
    if o.get("die"):
        cfg = _die(cfg, dict(o["die"]))
    check_ports(cfg)
    return cfg


def _with_key_paths(raw: dict, base_dir: Path | None) -> dict:
    """Signing-key paths of a file resolved against its folder."""
    if base_dir is None:
        return raw

    def resolved(value: Any) -> Any:
        if isinstance(value, str) and value and not Path(value).is_absolute():
            return str((base_dir / value).resolve())
        return value

    if "signing_key" in raw:
        raw["signing_key"] = resolved(raw["signing_key"])
    if isinstance(raw.get("vehicles"), list):
        raw["vehicles"] = [{**e, "signing_key": resolved(e["signing_key"])}
                           if isinstance(e, Mapping) and "signing_key" in e else e
                           for e in raw["vehicles"]]
    return raw


def _count_override(entries: Any, count: Any, source: str) -> Any:
    """`--vehicles N`: the count; with a list, listed sysids must be <= N and the rest get
    defaults."""
    if not isinstance(entries, list):
        return count
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_VEHICLES:
        raise SimError(f"--vehicles {count!r}: give a count in 1..{MAX_VEHICLES}")
    listed = [e.get("sysid", k + 1) if isinstance(e, Mapping) else k + 1
              for k, e in enumerate(entries)]
    too_high = [s for s in listed if isinstance(s, int | float) and s > count]
    if too_high:
        raise SimError(f"{source}: vehicles lists sysid {too_high[0]} but --vehicles is {count}; "
                       f"raise --vehicles to {max(too_high)} or remove that entry")
    if count > MAX_SYSID:
        raise SimError(f"{source}: --vehicles {count} with a vehicle list: a list holds sysids "
                       f"1..{MAX_SYSID}; write `vehicles: {count}` (a count) instead of the list")
    missing = sorted(set(range(1, count + 1)) - set(listed))
    return [*entries, *({"sysid": s} for s in missing)]


def _die(cfg: SimConfig, die: dict[int, float]) -> SimConfig:
    count = len(cfg.vehicles)
    vehicles = list(cfg.vehicles)
    for sysid, at in die.items():
        if not 1 <= sysid <= min(count, MAX_SYSID):
            raise SimError(f"--die {sysid}@...: there is no vehicle {sysid} "
                           f"(vehicles are 1..{min(count, MAX_SYSID)}); name an existing sysid")
        row = next(k for k, v in enumerate(vehicles) if v.sysid == sysid)
        faults = load(Faults, {**to_dict(vehicles[row].faults), "die_at": at}, "command line",
                      path=f"--die {sysid}", error=SimError)
        vehicles[row] = replace(vehicles[row], faults=faults)
    return replace(cfg, vehicles=tuple(vehicles))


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


def only(cfg: SimConfig, sysid: int) -> SimConfig:
    """The same layout restricted to one vehicle (for one-vehicle-per-process runs)."""
    keep = tuple(v for v in cfg.vehicles if v.sysid == sysid)
    if not keep:
        raise SimError(f"--only {sysid}: there is no vehicle with that sysid in {cfg.source}; "
                       f"use one of {[v.sysid for v in cfg.vehicles]}")
    return replace(cfg, vehicles=keep, control_port=0)
