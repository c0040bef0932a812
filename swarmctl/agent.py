"""One agent process: bus + vehicle link + control law (``swarmctl agent SETTINGS.json``).

Phases: connect bus and vehicle -> wait for the neighbours' liveliness tokens (bounded) -> take off
-> fly (control ticks aligned to k * control_period on the shared clock) -> land on command -> exit.
The agent receives only its own row of the design (never the swarm's matrices); see docs/agent.md.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from swarmctl.bus.codec import (
    AgentState,
    AgentStatus,
    Command,
    DecodeError,
    ModeCommand,
    Phase,
    StateFlags,
    decode_command,
    decode_mode,
    encode_state,
    encode_status,
)
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys, check_swarm_name
from swarmctl.bus.neighbours import NeighbourStates
from swarmctl.bus.presence import AgentPresence, declare_alive
from swarmctl.bus.session import BusConfig, wait_connected
from swarmctl.control import (
    AgentRow,
    ControlError,
    Limits,
    ModeSchedule,
    coefficients,
    command,
    stale_neighbours,
    tick_index,
)
from swarmctl.errors import SwarmctlError
from swarmctl.link.config import VehicleConfig
from swarmctl.link.errors import LinkError
from swarmctl.link.frames import Origin
from swarmctl.supervise import realtime, renice, thread_ids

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


# ====================================================================== run time

CSV_FIXED = ("t", "tick", "x", "y", "z", "vx_cmd", "vy_cmd", "vz_cmd", "mode_seq", "hold",
             "speed_clip", "fence_clip", "latency", "lateness", "published", "sent")
CLIPPING_NOTE = "per-agent clipping distorts the shape"
# the control loop's flags as plain ints: an IntFlag | or & costs ~1.5-1.9 us (warm), ~10 a tick
AIRBORNE, HOLD, STALE, SPEED_CLIPPED, FENCE_CLIPPED, OVERLOADED = (
    int(StateFlags.AIRBORNE), int(StateFlags.HOLD), int(StateFlags.STALE),
    int(StateFlags.SPEED_CLIPPED), int(StateFlags.FENCE_CLIPPED), int(StateFlags.OVERLOADED))


def process_age() -> float | None:
    """Seconds since this process started (from /proc; None elsewhere): start-up cost."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def lower_priority(nice: int) -> str:
    """Run this process at niceness `nice` (at least; never raised back); returns what took
    effect, for the log.

    Linux niceness is per thread (so every existing thread gets it; Zenoh's threads created
    later inherit it), and with autogroup scheduling it only ranks threads *inside* one
    session's group: an agent started in its own session (as the launcher does) must also
    lower its group's nice (/proc/self/autogroup), or 100 agents at nice 10 still get 100 full
    shares against the emulator's one. Only a session leader touches its group (an agent run
    from a shell must not renice the shell's session). The launcher already does both right
    after the fork (swarmctl.supervise.renice); this covers agents started by other means.
    """
    return renice(os.getpid(), nice, group=os.getsid(0) == os.getpid())


class OverloadWatch:
    """Under real-time scheduling, whether the host keeps up: more than `limit` of a window's
    due ticks (`window` of them, 1 s in flight) missed (the loop started over a period late and
    skipped them), in `sustain` windows running, means the real-time agents together want more
    CPU than there is, which starves the ordinary processes (the GCS, the launcher). The agent
    then goes back to ordinary scheduling, for good, and its neighbours follow.

    Why missed ticks, not late ones: under round-robin scheduling the agents that wake last on
    each tick are late on every tick, overloaded host or not. Measured at 100 agents x 20 Hz on
    2 cores (a slow day): single agents had 14 of 20 ticks over half a period late, windows
    running; with no watch the swarm made 19.1 Hz (2.5 % of ticks missed, mission completed);
    a watch on late ticks sent the whole swarm back to ordinary scheduling in each of 6 runs
    (17.1-18.4 Hz, 82-99.9 % of ticks deciding with an earlier state), this one in none of 5
    (18.9-19.3 Hz). 100 x 50 Hz (~3 cores of ticks) missed 36-44 of 50 ticks a second: all
    100 agents left within 3 s, mission completed."""

    def __init__(self, window: int, limit: float = 0.25, sustain: int = 2) -> None:
        self.window, self.limit, self.sustain = max(1, window), limit, max(1, sustain)
        self.due = self.missed = 0
        self.bad_windows = 0  # consecutive windows over the limit

    def tick(self, late: float, period: float) -> str | None:
        """Count one loop start `late` s after its tick (over a period late, the loop skips
        every tick already past); returns why to leave real-time scheduling, at most once a
        window."""
        skipped = int(late // period) + 1 if late > period else 0
        self.due += max(1, skipped)
        self.missed += skipped
        if self.due < self.window:
            return None
        missed, due, self.due, self.missed = self.missed, self.due, 0, 0
        if missed <= self.limit * due:
            self.bad_windows = 0
            return None
        self.bad_windows += 1
        if self.bad_windows < self.sustain:
            return None
        return (f"{missed} of the last {due} ticks missed (started over a period late), over "
                f"{self.limit:.0%} in {self.bad_windows} window"
                f"{'s' if self.bad_windows > 1 else ''} running")


class PublishFirst:
    """Two real-time levels for one tick, under the launcher's SCHED_RR priority p: the main
    thread reads its telemetry and publishes its state at p + 1 (as do its Zenoh threads,
    which deliver the neighbours' states), then waits for the neighbours, commands and sends
    its setpoint at p. All agents wake on the same tick, so on a crowded host every agent
    publishes before any computes: when one polls, its neighbours' states are in and the
    setpoint follows at once (100 x 20 Hz: loop latency p99 47.6 -> 0.34-4.90 ms, 1.4 wake-ups
    of the main thread a tick instead of 1.7). Two syscalls a tick (sched_setparam, 1.0 us
    each, measured)."""

    def __init__(self, priority: int) -> None:
        self.low, self.high = os.sched_param(priority), os.sched_param(priority + 1)
        main = threading.get_native_id()
        for tid in thread_ids(os.getpid()):
            if tid != main:
                os.sched_setscheduler(tid, os.SCHED_RR, self.high)

    def publishing(self) -> None:
        os.sched_setparam(0, self.high)

    def computing(self) -> None:
        os.sched_setparam(0, self.low)


class _Stop(Exception):
    """Raised inside bounded waits when SIGTERM/SIGINT asked the agent to stop."""


class EventLog:
    """agent-<id>.log: one line per event, flushed at once (a crash keeps what happened)."""

    def __init__(self, path: Path, agent_id: int) -> None:
        self._file = path.open("a", buffering=1)
        self._id = agent_id

    def __call__(self, text: str) -> None:
        now = time.time()  # one reading for both parts of the stamp
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now))
        self._file.write(f"{stamp}.{int(now % 1 * 1000):03d}Z agent {self._id}: {text}\n")

    def close(self) -> None:
        self._file.close()


class TickLog:
    """agent-<id>.csv: one row per flown tick (columns CSV_FIXED, then age_<j> per neighbour).

    Rows are kept as numbers and written in batches (``flush``, at every status and on close):
    in a 100-agent swarm every wake-up starts with cold caches, and formatting the row each
    tick was most of the 86-98 us that CSV and status took of a tick's ~650 us of CPU
    (thread-CPU probes, session 4); in a batch the code is warm. Readers see each row within
    one status period, and a stop loses none (``close``).
    """

    def __init__(self, path: Path, neighbour_ids: tuple[int, ...]) -> None:
        self._file = path.open("w", buffering=1 << 16)
        self._file.write(",".join(CSV_FIXED + tuple(f"age_{j}" for j in neighbour_ids)) + "\n")
        self._rows: list[tuple] = []
        # one tuple a tick: (t, k, own, v_cmd, mode seq, hold, speed clip, fence clip,
        # latency, lateness, published, sent, ages)
        self.add = self._rows.append

    def flush(self) -> None:
        rows = self._rows[:]
        self._rows.clear()  # in place: `add` is this list's append
        self._file.write("".join(
            f"{t:.3f},{k},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{v[0]:.4f},{v[1]:.4f},{v[2]:.4f},"
            f"{seq},{hold:d},{sc:d},{fc:d},{lat:.6f},{late:.6f},{pub:.6f},{sent:.6f},"
            + ",".join("" if a is None else f"{a:.4f}" for a in ages) + "\n"
            for t, k, p, v, seq, hold, sc, fc, lat, late, pub, sent, ages in rows))
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()


def _percentile(values, q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1) + 0.5))]


def run_agent(settings: AgentSettings) -> int:
    """Run one agent until it has landed or is told to stop; returns the exit code."""
    try:
        runtime = AgentRuntime(settings)
    except OSError as exc:
        raise AgentError(f"agent {settings.id}: cannot write its records in run_dir "
                         f"{settings.run_dir!r}: {exc.strerror}; pass a writable --run-dir"
                         ) from exc
    return runtime.run()


class AgentRuntime:
    """The agent's phases and control loop; see the module docstring and docs/agent.md."""

    def __init__(self, settings: AgentSettings) -> None:
        self.s = settings
        self.keys = SwarmKeys(settings.swarm)
        self.run_dir = Path(settings.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.log = EventLog(self.run_dir / f"agent-{settings.id}.log", settings.id)
        self.stop = threading.Event()
        self.phase = Phase.CONNECTING
        self.mode_inbox: deque = deque()
        self.cmd_inbox: deque = deque()
        self.bus_drops = 0  # malformed mode/command payloads (neighbour drops are counted apart)
        m = settings.dimension
        zero = _initial_mode(m, Command.FLY if settings.initial_command == "fly" else Command.HOLD)
        self.schedule = ModeSchedule(zero)
        self.coeffs = self._coefficients(zero)
        self.hold_override = False
        self.land_requested = False
        self.exit_requested = False
        self.seq = 0
        self.status_seq = 0
        self.ticks = 0
        self.speed_clips = 0
        self.fence_clips = 0
        self.stale_ticks = 0
        self.overruns = 0
        self.latency_last = 0.0
        self.latency_window = 0.0
        # bounded (an hour at 50 Hz): the exit summary's percentiles, without unbounded growth
        self.latencies: deque[float] = deque(maxlen=180_000)
        self.lateness: deque[float] = deque(maxlen=180_000)
        # SCHED_RR in effect (settings.realtime from take-off, or set by the launcher once all
        # are airborne), until overloaded
        self.realtime_on = False
        self.overload_flag = 0  # OVERLOADED once it left real-time scheduling
        self.stale_now: tuple[int, ...] = ()
        self.flags = 0
        self.vehicle = None
        self.session = None
        self.neighbours = None
        self._closers: list = []
        self._next_status = 0.0
        self._last_pose = float("-inf")
        self.startup: dict[str, float | None] = {}

    # ---------------------------------------------------------------- helpers
    def _coefficients(self, mode) -> tuple[float, ...]:
        return coefficients(self.s.row, self.s.h, mode.T, mode.t)

    def _check_stop(self) -> None:
        if self.stop.is_set():
            raise _Stop()

    def _install_signals(self) -> None:
        def handler(signum, frame) -> None:
            self.stop.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    # ---------------------------------------------------------------- bus
    def _open_bus(self) -> None:
        import zenoh

        t0 = time.perf_counter()
        try:
            self.session = zenoh.open(self.s.bus.zenoh_config())
        except zenoh.ZError as exc:
            raise BusError(f"agent {self.s.id}: cannot open the Zenoh session "
                           f"({self.s.bus.to_dict()}): {exc}; check the bus endpoints") from exc
        self._closers.append(self.session.close)
        if self.s.bus.connect:
            wait_connected(self.session, self.s.bus.connect_timeout, f"agent {self.s.id}")
        self.startup["session_open"] = time.perf_counter() - t0
        keys = self.keys
        self.state_pub = self.session.declare_publisher(keys.state(self.s.id), express=True)
        self.status_pub = self.session.declare_publisher(keys.status(self.s.id))
        self.pose_pub = self.session.declare_publisher(keys.pose(self.s.id))
        # polled ring subscribers: no Python thread wakes per neighbour sample (docs/bus.md)
        self.neighbours = NeighbourStates(self.s.row.neighbours).subscribe(
            self.session, keys, polled=True)
        self._closers.insert(0, self.neighbours.close)

        def on_mode(sample) -> None:
            try:
                self.mode_inbox.append(decode_mode(sample.payload))
            except DecodeError as exc:
                self.bus_drops += 1
                self.log(f"dropped a malformed mode payload: {exc}")

        def on_cmd(sample) -> None:
            try:
                self.cmd_inbox.append(decode_command(sample.payload))
            except DecodeError as exc:
                self.bus_drops += 1
                self.log(f"dropped a malformed command payload: {exc}")

        for key, cb in ((keys.mode, on_mode), (keys.cmd_all, on_cmd),
                        (keys.agent_cmd(self.s.id), on_cmd)):
            sub = self.session.declare_subscriber(key, cb)
            self._closers.insert(0, sub.undeclare)
        token = declare_alive(self.session, keys.alive_agent(self.s.id))
        self._closers.insert(0, token.undeclare)
        self.log(f"bus {self.s.bus.mode} open in {self.startup['session_open'] * 1e3:.1f} ms, "
                 f"neighbours {list(self.s.row.neighbours)}")

    def _query_current_mode(self) -> None:
        try:
            replies = self.session.get(self.keys.mode, timeout=self.s.mode_query_timeout)
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    mode = decode_mode(reply.ok.payload)
                except DecodeError as exc:
                    self.bus_drops += 1
                    self.log(f"dropped a malformed current-mode reply: {exc}")
                    continue
                self.mode_inbox.append(mode)
                self.log(f"current mode from the GCS: {mode.name!r} seq {mode.seq}")
        except Exception as exc:  # no GCS yet is normal (the swarm may start before it)
            self.log(f"no current mode available ({exc!r}); starting with "
                     f"{self.s.initial_command!r}")

    def _wait_neighbours(self) -> None:
        self.phase = Phase.WAITING_NEIGHBOURS
        presence = AgentPresence(self.session, self.keys)
        try:
            start = time.monotonic()
            deadline = start + self.s.neighbour_wait
            next_report = start + 5.0
            missing = frozenset(self.s.row.neighbours)
            while missing and time.monotonic() < deadline:
                self._check_stop()
                missing = presence.wait_for(self.s.row.neighbours, 0.25)
                self.stale_now = tuple(sorted(missing))  # reported in the status meanwhile
                self._maybe_status()
                if missing and time.monotonic() >= next_report:
                    next_report += 5.0
                    self.log(f"still waiting for neighbour(s) {sorted(missing)} "
                             f"({time.monotonic() - start:.0f} s of {self.s.neighbour_wait:g})")
            self.stale_now = ()
            if missing:
                raise AgentError(
                    f"agent {self.s.id}: neighbour(s) {sorted(missing)} not present on swarm "
                    f"{self.s.swarm!r} after {self.s.neighbour_wait:g} s; start those agents on "
                    "the same bus (or raise neighbour_wait)")
            self.log("all neighbours present")
        finally:
            presence.close()

    # ---------------------------------------------------------------- vehicle
    def _connect_vehicle(self) -> None:
        from swarmctl.link.vehicle import Vehicle

        self.vehicle = Vehicle(self.s.vehicle, self.s.origin, self.s.shared_origin)
        self._closers.append(self.vehicle.close)
        self.vehicle.wait_heartbeat()
        rates = self.vehicle.request_telemetry(1.0 / self.s.control_period)
        self.vehicle.wait_until(lambda: self.vehicle.position is not None,
                                self.s.vehicle.heartbeat_timeout, "a first position")
        try:  # landed state tells a fresh start from a take-over in flight (agent restarted)
            self.vehicle.wait_until(lambda: self.vehicle.landed_state is not None, 1.5,
                                    "EXTENDED_SYS_STATE")
        except LinkError:
            self.log("no EXTENDED_SYS_STATE from the vehicle: assuming it is on the ground")
        self.log(f"vehicle {self.s.vehicle.url} ({self.s.vehicle.flavour}) up, home "
                 f"{_fmt(self.vehicle.home)}, telemetry rate requests {rates}")

    def _publish_state(self, t: float, pose: bool | None = None) -> None:
        """Own state to the neighbours; every pose_period also on the pose key (the GCS).
        `pose` None: when pose_period has passed; in flight the loop passes tick-aligned
        decisions, so every agent's pose is sampled on the same tick (consistent shape error)."""
        p = self.vehicle.position
        if p is None:
            return
        self.seq += 1
        payload = encode_state(AgentState(self.s.id, self.seq, t, p, self.vehicle.velocity,
                                          self.flags))
        self.state_pub.put(payload)
        if pose is None:
            pose = t - self._last_pose >= self.s.pose_period
        if pose:
            self._last_pose = t
            self.pose_pub.put(payload)

    def _during_wait(self) -> None:
        self._check_stop()
        self._publish_state(time.time())
        self._drain_inboxes()
        self._maybe_status()

    def _takeoff(self) -> None:
        self.phase = Phase.TAKEOFF
        self.flags = int(StateFlags.AIRBORNE)
        v = self.vehicle
        target = self.s.altitude
        home_z = v.home[2] if v.home else 0.0
        stream = lambda: (v.send_velocity(0.0, 0.0, 0.0), self._during_wait())

        def climb() -> None:
            vz = max(-1.0, min(self.s.max_speed, 1.5 * (target - v.position[2])))
            v.send_velocity(0.0, 0.0, vz)
            self._during_wait()

        airborne = v.armed and not v.on_ground() and v.landed_state is not None
        if airborne:  # a restarted agent over a flying vehicle: take over, do not take off
            self.log(f"vehicle already airborne at {_fmt(v.position)}: taking over in flight")
            v.set_offboard(during=stream)
            v.wait_until(lambda: v.position[2] >= target - 0.5, self.s.takeoff_timeout,
                         f"the climb to {target:g} m", during=climb, step=0.05)
        elif self.s.vehicle.flavour == "px4":
            for _ in range(10):  # PX4 accepts OFFBOARD only while setpoints stream
                v.send_velocity(0.0, 0.0, 0.0)
                time.sleep(0.02)
            v.set_offboard(during=stream)
            v.arm(during=stream)
            v.wait_until(lambda: v.position[2] >= target - 0.5, self.s.takeoff_timeout,
                         f"the climb to {target:g} m", during=climb, step=0.05)
        else:
            v.set_offboard(during=self._during_wait)
            v.arm(during=self._during_wait)
            v.takeoff(target - home_z, during=self._during_wait)
            v.wait_until(lambda: v.position[2] >= target - 0.5, self.s.takeoff_timeout,
                         f"the take-off to {target:g} m", during=self._during_wait)
        self.log(f"airborne at {_fmt(v.position)}")

    def _land(self) -> None:
        self.phase = Phase.LANDING
        self.flags = int(StateFlags.AIRBORNE | StateFlags.LANDING)
        self.log(f"landing at {_fmt(self.vehicle.position)}")
        self._status(force=True)
        self.vehicle.land(during=self._during_wait)
        self.vehicle.wait_until(self.vehicle.on_ground, self.s.land_timeout, "touch-down",
                                during=self._during_wait)
        self.phase = Phase.LANDED
        self.flags = 0
        self.log("landed")
        self._status(force=True)

    # ---------------------------------------------------------------- inputs
    def _drain_inboxes(self) -> None:
        while self.mode_inbox:
            mode = self.mode_inbox.popleft()
            if mode.dimension != self.s.dimension:
                self.bus_drops += 1
                self.log(f"ignored mode {mode.name!r} seq {mode.seq}: it is {mode.dimension}D, "
                         f"this formation is {self.s.dimension}D")
            elif self.schedule.offer(mode):
                self.log(f"mode {mode.name!r} seq {mode.seq} ({mode.command.name}) scheduled for "
                         f"t={mode.activate_at:.3f}")
        while self.cmd_inbox:
            cmd = self.cmd_inbox.popleft()
            if cmd.target not in (0, self.s.id):
                continue
            self.log(f"command {cmd.command.name} seq {cmd.seq}")
            if cmd.command == Command.LAND:
                self.land_requested = True
            elif cmd.command == Command.EXIT:
                self.exit_requested = True
            elif cmd.command == Command.HOLD:
                self.hold_override = True
            elif cmd.command == Command.FLY:
                self.hold_override = False

    # ---------------------------------------------------------------- status
    def _maybe_status(self) -> None:
        if time.monotonic() >= self._next_status:
            self._status()

    def _status(self, force: bool = False) -> None:
        self._next_status = time.monotonic() + self.s.status_period
        notes = []
        if self.speed_clips or self.fence_clips:
            notes.append(f"{CLIPPING_NOTE} (speed {self.speed_clips}, fence "
                         f"{self.fence_clips} clipped ticks)")
        if self.phase in (Phase.FLYING, Phase.HOLD) and self.vehicle is not None and \
                self.vehicle.heartbeat_age() > 3.0:
            notes.append(f"vehicle link lost ({self.vehicle.heartbeat_age():.0f} s without "
                         "heartbeat)")
        if self.stale_now:
            notes.append(f"hold: neighbour(s) {list(self.stale_now)} stale > "
                         f"{self.s.stale_after:g} s")
        self.status_seq += 1
        dropped = self.bus_drops + (self.neighbours.drops.total if self.neighbours else 0)
        status = AgentStatus(
            self.s.id, self.status_seq, time.time(), self.phase, self.schedule.active.seq,
            self.ticks, self.speed_clips, self.fence_clips, self.stale_ticks, dropped,
            self.overruns, self.latency_last, self.latency_window, self.stale_now, "; ".join(notes))
        self.latency_window = 0.0
        if self.session is not None:
            self.status_pub.put(encode_status(status))

    # ---------------------------------------------------------------- real-time scheduling
    def _overloaded_neighbour(self) -> str | None:
        for slot in self.neighbours.slots:
            if slot is not None and slot[0].flags & OVERLOADED:
                return f"neighbour {slot[0].id} left it: the host is overloaded"
        return None

    def _realtime_from_outside(self) -> bool:
        """Whether someone else (the launcher, once the whole swarm is airborne) put this
        process under real-time scheduling since the last look; logs it once."""
        if self.realtime_on or self.overload_flag:
            return False
        try:
            policy = os.sched_getscheduler(0)
        except OSError:
            return False
        if policy not in (os.SCHED_RR, os.SCHED_FIFO):
            return False
        self.realtime_on = True
        name = "SCHED_RR" if policy == os.SCHED_RR else "SCHED_FIFO"
        self.log(f"scheduling: {name} priority {os.sched_getparam(0).sched_priority} "
                 "(set from outside: the launcher, once the whole swarm is airborne)")
        return True

    def _publish_first(self) -> PublishFirst | None:
        try:
            first = PublishFirst(os.sched_getparam(0).sched_priority)
        except OSError as exc:
            self.log(f"publish-first levels refused ({exc.strerror}): one real-time level")
            return None
        self.log(f"publish-first: state out at priority {first.high.sched_priority}, "
                 f"command at {first.low.sched_priority}")
        return first

    def _leave_realtime(self, k: int, why: str) -> None:
        """Back to ordinary scheduling, and say so in every state from now on: one agent
        leaving alone would starve under the others (seen: the GCS lost it after 10 s without
        a status), so its neighbours follow, and theirs, across the formation graph."""
        self.realtime_on = False
        self.overload_flag = OVERLOADED
        self.log(f"tick {k}: leaving real-time scheduling ({why}): "
                 f"{realtime(os.getpid(), 0)}, nice {self.s.nice}")

    # ---------------------------------------------------------------- control loop
    def _fly(self) -> None:
        s = self.s
        P = s.control_period
        m = s.dimension
        limits = s.limits()
        v = self.vehicle
        ns = self.neighbours
        slots = ns.slots
        fresh_margin = P / 2
        pose_every = max(1, round(s.pose_period / P))
        ticks = TickLog(self.run_dir / f"agent-{s.id}.csv", ns.ids)
        self._closers.insert(0, ticks.close)
        self.phase = Phase.FLYING
        self.log(f"flying: period {P:g} s, mode {self.schedule.active.name!r}")
        k = tick_index(time.time(), P)
        per_second = max(1, round(1.0 / P))
        watch = OverloadWatch(per_second) if self.realtime_on else None
        first = self._publish_first() if self.realtime_on else None
        last_stale: tuple[int, ...] = ()
        last_own_stale = False
        while True:
            t_k = k * P
            delay = t_k - time.time()
            if delay > 0:
                time.sleep(delay)
            start = time.time()
            late = start - t_k
            if watch is None and k % per_second == 0 and self._realtime_from_outside():
                watch = OverloadWatch(per_second)
                first = self._publish_first()
            if watch is not None:
                why = watch.tick(late, P) or self._overloaded_neighbour()
                if why:
                    watch = first = None
                    self._leave_realtime(k, why)
            if late > P:  # missed whole ticks (machine busy): skip to the next one, count it
                self.overruns += 1
                k = tick_index(start, P)
                continue
            if self.stop.is_set():
                return
            v.poll()
            self._drain_inboxes()
            if self.land_requested or self.exit_requested:
                return
            own = v.position
            self._publish_state(t_k, pose=k % pose_every == 0)
            published = time.time() - t_k
            if first is not None:
                first.computing()
            # wait (bounded: half a period) until every neighbour's state for this tick is in
            ns.wait_fresh(t_k - fresh_margin, t_k + fresh_margin - time.time(),
                          give_up_before=t_k - s.stale_after)
            if self.schedule.at_tick(t_k):
                mode = self.schedule.active
                self.coeffs = self._coefficients(mode)
                self.log(f"tick {k}: switched to mode {mode.name!r} seq {mode.seq} "
                         f"({mode.command.name}) activate_at={mode.activate_at:.3f}")
            mode = self.schedule.active
            if mode.command == Command.LAND:
                self.land_requested = True
                return
            now = time.time()
            snapshot = list(slots)
            sample_times = [None if sl is None else sl[0].t for sl in snapshot]
            stale = stale_neighbours(ns.ids, sample_times, now, s.stale_after)
            own_stale = own is None or now - v.position_time > s.stale_after
            if own_stale != last_own_stale:
                last_own_stale = own_stale
                self.log(f"tick {k}: own telemetry older than {s.stale_after:g} s (vehicle link "
                         f"lost? heartbeat age {v.heartbeat_age():.1f} s): hold" if own_stale
                         else f"tick {k}: own telemetry fresh again")
            hold = bool(stale) or own_stale or self.hold_override or mode.command == Command.HOLD
            if stale != last_stale:
                self.log(f"tick {k}: stale neighbours {list(stale)}" if stale else
                         f"tick {k}: all neighbours fresh again")
                last_stale = stale
            self.stale_now = stale
            if stale:
                self.stale_ticks += 1
            if own is None:
                own = (0.0, 0.0, 0.0)
            others = [sl[0].position if sl is not None else own for sl in snapshot]
            out = command(own, others, self.coeffs, m, limits, P, hold=hold)
            v.send_velocity(*out.v)
            sent = time.perf_counter()
            sent_wall = time.time() - t_k
            newest_rx = max((sl[1] for sl in snapshot if sl is not None), default=None)
            latency = sent - newest_rx if newest_rx is not None else float("nan")
            self.ticks += 1
            self.speed_clips += out.speed_clipped
            self.fence_clips += out.fence_clipped
            flags = AIRBORNE | self.overload_flag
            if hold:
                flags |= HOLD
                self.phase = Phase.HOLD
            else:
                self.phase = Phase.FLYING
            if stale:
                flags |= STALE
            if out.speed_clipped:
                flags |= SPEED_CLIPPED
            if out.fence_clipped:
                flags |= FENCE_CLIPPED
            self.flags = flags
            if latency == latency:  # not NaN
                self.latency_last = latency
                self.latency_window = max(self.latency_window, latency)
                self.latencies.append(latency)
            self.lateness.append(late)
            ticks.add((t_k, k, own, out.v, mode.seq, hold, out.speed_clipped, out.fence_clipped,
                       latency, late, published, sent_wall,
                       [None if t is None else now - t for t in sample_times]))
            if time.monotonic() >= self._next_status:
                self._status()
                ticks.flush()  # readers (GCS, tests) see rows within one status period
            if first is not None:
                first.publishing()  # the next tick starts at the higher level
            k += 1

    # ---------------------------------------------------------------- lifecycle
    def run(self) -> int:
        sys.setswitchinterval(0.0005)  # Zenoh callbacks wait for the GIL otherwise (~5 ms)
        if self.s.nice:  # leave the shared emulator / GCS their CPU on a crowded host
            self.log(f"priority lowered: {lower_priority(self.s.nice)}")
        self._install_signals()
        self.startup["process_age_at_run"] = process_age()
        t0 = time.perf_counter()
        code = 0
        try:
            self._open_bus()
            self._status(force=True)
            self._connect_vehicle()
            self._query_current_mode()
            self._drain_inboxes()
            self.startup["ready"] = time.perf_counter() - t0
            self._wait_neighbours()
            if self.s.realtime:  # flight on: the control tick must not queue behind others
                said = realtime(os.getpid(), self.s.realtime)
                self.realtime_on = said.startswith("SCHED_RR")
                self.log(f"scheduling: {said}")
            self._takeoff()
            self._fly()
            if self.land_requested or self.exit_requested:
                self._land()
            else:
                self.log("stop requested (signal): zero-velocity setpoint, leaving the vehicle "
                         "to its autopilot")
                self.vehicle.send_velocity(0.0, 0.0, 0.0)
                self.phase = Phase.STOPPED
        except _Stop:
            self.log(f"stop requested (signal) during {self.phase.name}")
            self.phase = Phase.STOPPED
        except SwarmctlError as exc:
            self.phase = Phase.FAILED
            self.log(f"error: {exc}")
            self._safe_status()
            self._close()
            raise
        except Exception as exc:
            self.phase = Phase.FAILED
            self.log(f"crash: {exc!r}")
            self._safe_status()
            self._close()
            raise
        self._safe_status()
        self._close()
        return code

    def _safe_status(self) -> None:
        try:
            self._status(force=True)
        except Exception:
            pass

    def summary(self) -> dict[str, Any]:
        lat = self.latencies
        late = self.lateness
        return {
            "id": self.s.id,
            "phase": self.phase.name,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "speed_clips": self.speed_clips,
            "fence_clips": self.fence_clips,
            "stale_ticks": self.stale_ticks,
            "dropped": self.bus_drops + (self.neighbours.drops.total if self.neighbours else 0),
            "drop_reasons": dict(self.neighbours.drops.reasons) if self.neighbours else {},
            "latency_p50": _percentile(lat, 0.5),
            "latency_p99": _percentile(lat, 0.99),
            "latency_max": max(lat) if lat else None,
            "lateness_p50": _percentile(late, 0.5),
            "lateness_p99": _percentile(late, 0.99),
            "setpoints_sent": self.vehicle.setpoints_sent if self.vehicle else 0,
            "startup": self.startup,
        }

    def _close(self) -> None:
        summary = self.summary()
        try:
            (self.run_dir / f"agent-{self.s.id}.summary.json").write_text(
                json.dumps(summary, indent=1) + "\n")
        except OSError:
            pass
        lat = summary["latency_p50"], summary["latency_p99"]
        self.log(f"exit: phase {summary['phase']}, {summary['ticks']} ticks, latency p50/p99 "
                 f"{_ms(lat[0])}/{_ms(lat[1])} ms, {summary['overruns']} overruns, "
                 f"{summary['dropped']} dropped payloads")
        for close in self._closers:
            try:
                close()
            except Exception:
                pass
        self._closers.clear()
        self.log.close()


def _initial_mode(m: int, cmd):
    return ModeCommand(0, 0.0, 0.0, "form" if cmd == 0 else "hold", cmd,
                       tuple(tuple(0.0 for _ in range(m)) for _ in range(m)), (0.0,) * m)


def _fmt(p) -> str:
    return "none" if p is None else "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:.2f}"
