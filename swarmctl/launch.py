"""Start, supervise and stop a whole swarm on one host: emulator -> GCS (bus hub) -> N agents.

`prepare` does everything that can fail before anything flies: loads the config, computes the design
once, validates the mission against it (unknown modes, bad parameters), scatters the take-off
positions (seeded), picks free loopback ports, and writes the run directory (design.json, one
settings file per agent with only its row, the emulator config). `Launch.run` then starts the
processes (each its own process group, logs in <run>/logs/), waits for readiness with progress,
supervises (a crashed process is reported and the swarm is put on hold), and on Ctrl-C/SIGTERM or
at the end of the duration lands the swarm and stops everything, in waves, with no orphans.

Security (docs/security.md), on unless the config's `security: {enabled: false}` or `--insecure`:
`prepare` writes the run's secrets in <run>/security/ before anything starts (a Zenoh credential
per identity: router, gcs, agent-<i>, operator; a signing key per vehicle) and gives each process
its own; every session authenticates and the router and the agents enforce the access policy.
Each agent's vehicle link is locked to its vehicle's own port (`vehicle.peer`) in every run.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import signal
import socket
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarmctl.agent.settings import AGENT_RESTARTS
from swarmctl.bus.config import small_runtime_env
from swarmctl.config.swarm import Mission, SwarmConfig, default_mission, load_mission, load_swarm
from swarmctl.errors import SwarmctlError
from swarmctl.formation.document import Design
from swarmctl.modes import FORM, POSE, ModeBook, ModeError, flown_h
from swarmctl.runrecord import RunLayout, new_run_dir, vehicles_left_flying
from swarmctl.supervise import Exit, Supervisor, Waves
from swarmctl.threads import realtime, realtime_refusal

PY = sys.executable
# MAVLink 2 signing of the agent-vehicle links, in every secured run: one key per vehicle
# (<run>/security/mavlink/vehicle-<i>.key), handed to its agent (`vehicle.signing_key`) and to
# the emulator (`signing_key` of each vehicle in sim.json), which then accepts only frames
# signed with it and signs what it sends (sim/signing.py). A switch for one reason: flying
# against an emulator or autopilot that does not sign, where a signing agent would drop every
# unsigned frame of its vehicle and never see its telemetry.
VEHICLE_SIGNING = True




class LaunchError(SwarmctlError):
    """The swarm could not be prepared or started (names the file, process or agent)."""


# ------------------------------------------------------------------------------------ prepare
def scatter_homes(n: int, radius: float, min_separation: float, seed: int,
                  centres: np.ndarray | None = None) -> np.ndarray:
    """n take-off points (east, north), pairwise >= min_separation (seeded): uniform in a disc
    of `radius` around each of `centres` (n x 2), or around the origin."""
    rng = np.random.default_rng(seed)
    centres = np.zeros((n, 2)) if centres is None else np.asarray(centres, float)[:, :2]
    pts: list[np.ndarray] = []
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > 5000:  # for this one point: the disc is too crowded
            raise LaunchError(
                f"cannot place {n} take-off points {min_separation:g} m apart in a disc of "
                f"{radius:g} m; raise vehicles.scatter.radius or lower min_separation")
        r, a = radius * math.sqrt(rng.random()), 2 * math.pi * rng.random()
        p = centres[len(pts)] + np.array([r * math.cos(a), r * math.sin(a)])
        if all(np.linalg.norm(p - q) >= min_separation for q in pts):
            pts.append(p)
            tries = 0
    return np.array(pts)


def _ephemeral_range() -> tuple[int, int]:
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999  # the Linux default


def _free_ports(count: int, kind: int, seed: int | None = None) -> list[int]:
    """`count` distinct ports of socket type `kind` free on 127.0.0.1 right now (held open until
    all are chosen), below the kernel's ephemeral range: the emulator and the Zenoh sessions
    bind ephemeral ports while the agents start, and one of them could take a port chosen here
    (released until its agent binds it): that agent would fail with "port already in use".
    Falls back to ephemeral ports if the low range is crowded."""
    import random

    low, _ = _ephemeral_range()
    base = 20000 if low > 20000 + 4 * count else 1024
    candidates = list(range(base, max(base + count, low)))
    random.Random(seed).shuffle(candidates)
    socks, ports = [], []
    try:
        for port in candidates:
            if len(ports) == count:
                break
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                s.close()
                continue
            socks.append(s)
            ports.append(port)
        while len(ports) < count:
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def free_udp_ports(count: int, seed: int | None = None) -> list[int]:
    """UDP ports for the vehicles (see _free_ports)."""
    return _free_ports(count, socket.SOCK_DGRAM, seed)


def free_tcp_ports(count: int) -> list[int]:
    """TCP ports for the agents' bus listeners (see _free_ports)."""
    return _free_ports(count, socket.SOCK_STREAM)


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


MAX_AGENTS = 255  # MAVLink system ids of the vehicles are 1..255 (agent i flies sysid i)


def compute_design(formation_path: Path) -> Design:
    """The design document of a formation file (docs/design-json.md), computed once per run;
    the formation's size is checked first (a design takes long for a big swarm)."""
    from swarmctl.config.formation import load_formation
    from swarmctl.formation.design import design_formation

    formation = load_formation(formation_path)
    n = len(formation.reference)
    if n > MAX_AGENTS:
        raise LaunchError(
            f"{formation_path}: reference: {n} agents, but vehicle i flies MAVLink system id i "
            f"(1..{MAX_AGENTS}): at most {MAX_AGENTS} agents per swarm; split the formation "
            "into several swarms (each its own name and bus)")
    return design_formation(formation).document


def check_mission(mission: Mission, book: ModeBook, source: str, scale: float = 1.0) -> None:
    """Refuse a mission whose modes or parameters the GCS could not fly, before any take-off."""
    for i, phase in enumerate(mission.phases):
        if phase.action != "mode":
            continue
        try:
            if phase.mode == POSE:  # a closed loop of the GCS: only its target can be checked
                book.check_pose(phase.param_dict, scale)
                continue
            book.resolve(phase.mode, phase.param_dict, phase.kappa)
        except ModeError as exc:
            raise LaunchError(f"{source}: phases[{i}] ({phase.name}): {exc}") from None


def check_control_period(config: SwarmConfig, mission: Mission, book: ModeBook) -> None:
    """Refuse a swarm whose agents could not keep the shape at their control period: the zero
    field `form` (flown from take-off) and every mode of the mission, at the flown h."""
    fields = {FORM: book.resolve(FORM)}
    for phase in mission.phases:
        if phase.action == "mode" and phase.mode != POSE:  # pose checks each field it sends
            f = book.resolve(phase.mode, phase.param_dict, phase.kappa)
            label = phase.mode if fields.get(phase.mode, f) == f else \
                f"{phase.mode} (phase {phase.name})"
            fields[label] = f
    problem = book.period_problem(fields, 1.0 / config.control.rate_hz)
    if problem is not None:
        raise LaunchError(f"{config.source}: control: {problem}")


@dataclass(frozen=True)
class RunPlan:
    config: SwarmConfig
    mission: Mission
    design: Design
    run_dir: Path
    hub: str  # the GCS's Zenoh listen endpoint
    homes: np.ndarray  # (n, 2) east, north
    ports: tuple[int, ...]  # vehicle i sends MAVLink to ports[i-1]
    duration: float | None
    bus_ports: tuple[int, ...] = ()  # peer mode: agent i's Zenoh session listens on bus_ports[i-1]
    realtime: int = 0  # agents' SCHED_RR priority in flight (the emulator's is one above); 0 = off
    vehicle_ports: tuple[int, ...] = ()  # vehicle i sends from (binds) vehicle_ports[i-1]
    insecure: str = ""  # why the bus runs without security ("" = secured, the default)
    # across hosts (swarmctl/deploy.py): per agent, its address on the swarm network (mesh
    # listener), where its vehicle link listens, the vehicle's address (the only sender the
    # link accepts; None: any) and a URL that replaces udpin:LINK_HOST:PORT; () = 127.0.0.1
    mesh_hosts: tuple[str, ...] = ()
    link_hosts: tuple[str, ...] = ()
    vehicle_hosts: tuple[str | None, ...] = ()
    vehicle_urls: tuple[str | None, ...] = ()

    @property
    def n(self) -> int:
        return self.design.n

    @property
    def layout(self) -> RunLayout:
        return RunLayout(self.run_dir)

    @property
    def endpoints(self) -> tuple[str, ...]:
        """Where tools reach the swarm's bus: the GCS's hub, or the external router."""
        bus = self.config.bus
        return bus.connect if bus.mode == "client" and bus.connect else (self.hub,)

    @property
    def secure(self) -> bool:
        return not self.insecure

    @property
    def tls(self) -> bool:
        """Every bus link runs mutual TLS (security.tls): the endpoints are tls/ ones."""
        return self.secure and self.config.security.tls

    @property
    def scheme(self) -> str:
        """The protocol of the endpoints the launcher picks (hub, the agents' mesh ports)."""
        return "tls" if self.tls else "tcp"

    @property
    def tls_dir(self) -> Path:
        """The run's CA and its identities' certificates (bus/tls.py), with security.tls."""
        return (self.security_dir / "tls").resolve()

    @property
    def security_dir(self) -> Path:
        return self.run_dir / "security"

    def credential(self, identity: str) -> Path:
        """The Zenoh credential file of ``identity`` (bus/credentials.py writes it there)."""
        return (self.security_dir / "zenoh" / f"{identity}.json").resolve()

    def vehicle_key(self, i: int) -> Path:
        """Vehicle i's MAVLink signing key file (link/signing.py writes it there)."""
        return (self.security_dir / "mavlink" / f"vehicle-{i}.key").resolve()

    def mesh_host(self, i: int) -> str:
        return self.mesh_hosts[i - 1] if self.mesh_hosts else "127.0.0.1"

    def link_host(self, i: int) -> str:
        return self.link_hosts[i - 1] if self.link_hosts else "127.0.0.1"

    def vehicle_url(self, i: int) -> str:
        url = self.vehicle_urls[i - 1] if self.vehicle_urls else None
        return url or f"udpin:{self.link_host(i)}:{self.ports[i - 1]}"

    def vehicle_peer(self, i: int) -> str | None:
        """The only address agent i's link accepts frames from (docs/security.md)."""
        if not self.vehicle_ports or (self.vehicle_urls and self.vehicle_urls[i - 1]):
            return None  # a URL of the user's own names its vehicle
        host = self.vehicle_hosts[i - 1] if self.vehicle_hosts else "127.0.0.1"
        return None if host is None else f"{host}:{self.vehicle_ports[i - 1]}"


def check_secure_bus(config: SwarmConfig) -> None:
    """Refuse a bus the launcher cannot secure: it gives its per-run credentials to the router
    it starts, never to an external one, and secures one host with user/password (TLS across
    hosts is set up by hand, docs/security.md)."""
    off = "or run it without security (`security: {enabled: false}` or --insecure)"
    if config.bus.connect:
        raise LaunchError(
            f"{config.source}: bus.connect: {list(config.bus.connect)}: `swarmctl run` creates "
            "each run's credentials for the router it starts, and an external router cannot "
            "check them; fix: remove bus.connect, or secure that router yourself "
            f"(docs/security.md) {off}")
    want = "tls/" if config.security.tls else "tcp/"
    if config.bus.hub and not config.bus.hub.startswith(want):
        raise LaunchError(
            f"{config.source}: bus.hub: {config.bus.hub!r}: `swarmctl run` secures the swarm "
            f"on {want} endpoints (per-run user/password"
            + (", and mutual TLS with security.tls" if config.security.tls else
               "; tls/ ones with `security: {tls: true}`")
            + f"); fix: give a {want} hub (docs/security.md) {off}")


@dataclass(frozen=True)
class RunInputs:
    """A run's checked inputs, before any port is chosen or file written (`check_inputs`)."""

    config: SwarmConfig
    mission: Mission
    design: Design
    homes: np.ndarray  # (n, 2) east, north
    insecure: str  # why the bus runs without security ("" = secured)
    mission_file: Path | None  # the mission file to copy into the run (None: built in)


def check_inputs(config_path: str | Path, *, mission_path: str | Path | None = None,
                 mode: str | None = None, duration: float | None = None,
                 design: Design | None = None, insecure: bool = False,
                 avoid: bool | None = None, pod: int | None = None) -> RunInputs:
    """Everything that can fail before anything is written: the config, the mission against
    the design, the control period, the secured bus, the take-off points. ``insecure``: no
    authentication nor access control on the bus (`--insecure`), as the config's
    ``security: {enabled: false}``; ``avoid``: overrides the config's safety.avoid
    (`--no-avoid`); ``pod``: overrides the config's control.agents_per_process (`--pod`)."""
    config = load_swarm(config_path)
    if avoid is not None:
        config = replace(config, safety=replace(config.safety, avoid=avoid))
    if pod is not None:
        if not 1 <= pod <= 64:
            raise LaunchError(f"--pod {pod}: agents per process must be 1 to 64 (1: one "
                              "process per agent)")
        config = replace(config, control=replace(config.control, agents_per_process=pod))
    why_insecure = ("--insecure" if insecure else "" if config.security.enabled
                    else f"{config.source}: security.enabled: false")
    if not why_insecure:
        check_secure_bus(config)
    elif config.security.tls:
        raise LaunchError(f"{config.source}: security.tls: true needs the run's security, but "
                          f"it is off ({why_insecure}); fix: drop security.tls, or run secured")
    mpath = Path(mission_path) if mission_path else config.mission
    # every file is checked before the design (which takes long for a big swarm) and before
    # anything is written
    mission = load_mission(mpath) if mode is None and mpath is not None else None
    if design is None:
        design = compute_design(config.formation)
    if mission is None:
        mission = default_mission(mode, duration, takeoff_timeout=60.0 + 1.0 * design.n)
        msource = f"--mode {mode}" if mode else "the default mission"
    else:
        msource = str(mpath)
    book = ModeBook(design, config.kappa, h=flown_h(config, design))
    check_mission(mission, book, msource, config.scale)
    check_control_period(config, mission, book)
    n = design.n
    sc = config.vehicles.scatter
    ref = np.asarray(design.reference, dtype=float)
    centres = config.scale * (ref - ref.mean(axis=0)) if sc.around_shape else None
    homes = scatter_homes(n, sc.radius, sc.min_separation, sc.seed, centres)
    return RunInputs(config, mission, design, homes, why_insecure,
                     mpath if mode is None else None)


def prepare(config_path: str | Path, *, mission_path: str | Path | None = None,
            mode: str | None = None, duration: float | None = None,
            run_dir: str | Path | None = None, design: Design | None = None,
            runs_base: str | Path = "runs", realtime: str = "auto",
            insecure: bool = False, avoid: bool | None = None,
            pod: int | None = None) -> RunPlan:
    """Check the inputs (`check_inputs`), pick free loopback ports and write the run
    directory."""
    inp = check_inputs(config_path, mission_path=mission_path, mode=mode, duration=duration,
                       design=design, insecure=insecure, avoid=avoid, pod=pod)
    config, n = inp.config, inp.design.n
    root = Path(run_dir) if run_dir else new_run_dir(Path(runs_base), config.name)
    root.mkdir(parents=True, exist_ok=True)
    scheme = "tls" if config.security.tls and not inp.insecure else "tcp"
    hub = config.bus.hub or f"{scheme}/127.0.0.1:{free_tcp_port()}"
    bus_ports = tuple(free_tcp_ports(n)) if config.bus.mode == "peer" else ()
    udp = free_udp_ports(2 * n)  # the agents' link ports, then each vehicle's own
    plan = RunPlan(config, inp.mission, inp.design, root, hub, inp.homes, tuple(udp[:n]),
                   duration, bus_ports, agent_realtime(realtime, n, config.control.rate_hz,
                                                 config.control.agents_per_process),
                   tuple(udp[n:]), inp.insecure)
    write_run_dir(plan, config_path, inp.mission_file)
    return plan


def agent_settings(plan: RunPlan, i: int):
    """Agent i's settings: its own design row, a few scalars and the endpoints (docs/agent.md)."""
    from swarmctl.agent.settings import AgentSettings, Avoidance, Geofence, Origin
    from swarmctl.bus.config import BusConfig
    from swarmctl.link.config import VehicleConfig

    cfg, v, c = plan.config, plan.config.vehicles, plan.config.control
    m = plan.design.dimension
    row = plan.design.agents[i - 1]
    h = flown_h(cfg, plan.design)
    if cfg.bus.mode == "peer":
        bus = neighbour_mesh(plan, i, row.neighbours)
    else:
        bus = BusConfig(mode=cfg.bus.mode, connect=tuple(cfg.bus.connect or (plan.hub,)))
    from swarmctl.bus.policy import agent_identity

    # the vehicle's own port: the only sender its link accepts (docs/security.md)
    peer = plan.vehicle_peer(i)
    key = str(plan.vehicle_key(i)) if plan.secure and VEHICLE_SIGNING else None
    sf = cfg.safety
    avoidance = Avoidance(
        on=sf.avoid, d_safe=sf.distance, gamma=sf.gamma, lead=v.tau,
        sensing_radius=sf.sensing_radius, near_period=sf.near_period,
        # the mesh links only graph neighbours: other nearby vehicles' states come through a
        # client session of the router (a client agent's own session is one already)
        bus=BusConfig(mode="client", connect=(plan.hub,)) if cfg.bus.mode == "peer" else None)
    return AgentSettings(
        swarm=cfg.name, row=row, h=h, dimension=m, control_period=1.0 / c.rate_hz,
        # One emulator process serves every vehicle: on a loaded host its ACKs slow with N.
        vehicle=VehicleConfig(url=plan.vehicle_url(i), flavour=v.flavour,
                              sysid=i, heartbeat_timeout=10.0 + 0.2 * plan.n,
                              command_timeout=3.0 + 0.05 * plan.n, peer=peer, signing_key=key),
        bus=bus,
        stale_after=c.stale_after, max_speed=v.speed_limit,
        altitude=takeoff_altitude(plan, i),
        geofence=Geofence(radius=v.geofence_radius),
        origin=Origin(v.origin.lat, v.origin.lon, v.origin.alt),
        shared_origin=v.shared_origin, run_dir=str(plan.layout.agents),
        status_period=1.0 / c.status_hz,
        # Processes start one after another on a shared host: big swarms need longer waits.
        neighbour_wait=30.0 + 1.0 * plan.n, takeoff_timeout=60.0 + 1.0 * plan.n,
        # the launcher puts the agents under real-time scheduling once all are airborne
        # (Launcher._agents_realtime); a standalone agent can ask for it from its take-off
        nice=agent_nice(plan.n), realtime=0,
        gcs_lost_after=cfg.failsafe.gcs_lost_after, gcs_land_after=cfg.failsafe.gcs_land_after,
        reacquire_speed=cfg.failsafe.reacquire_speed,
        credentials=str(plan.credential(agent_identity(i))) if plan.secure else None,
        avoidance=avoidance,
    )


def takeoff_altitude(plan: RunPlan, i: int) -> float:
    """Agent i's take-off altitude (formation/takeoff.py): 2D one layer (+ altitude_step per
    id); 3D its altitude in the image scale x p* centred at vehicles.altitude, plus a fixed
    per-agent jitter, so the start is full-dimensional (a flat start stays flat)."""
    from swarmctl.formation.takeoff import takeoff_altitudes

    v = plan.config.vehicles
    z = takeoff_altitudes(np.asarray(plan.design.reference, dtype=float), altitude=v.altitude,
                          scale=plan.config.scale, step=v.altitude_step)
    return float(z[i - 1])


def neighbour_mesh(plan: RunPlan, i: int, neighbours) -> Any:
    """Agent i's peer session in the neighbour mesh: it listens on its own port and connects to
    the GCS (the hub, a router) and to its neighbours with lower ids, gossip off. So there is
    exactly one link per edge of the formation graph (states go peer to peer, never through
    the hub, which would forward N x rate samples a second) and none between agents that do not
    talk (a gossip mesh links all N (N-1) / 2 pairs). Tools
    and the GCS reach every agent through the router; agents started earlier listen already
    (agents start in id order), a later one's link is retried by Zenoh in the background."""
    from swarmctl.bus.config import BusConfig

    ep = lambda j: f"{plan.scheme}/{plan.mesh_host(j)}:{plan.bus_ports[j - 1]}"
    lower = tuple(ep(j) for j in neighbours if j < i)
    # agent-agent links on Zenoh's low-latency transport (the publishing thread writes the
    # state itself: one thread wake-up less per state); the link to the GCS falls back to the
    # ordinary transport. Not over TLS: eclipse-zenoh 1.10's low-latency transport on a TLS
    # link panics when the session closes ("handle should be set", zenoh-link-commons tls.rs),
    # and the agent would exit with an error after landing.
    return BusConfig(mode="peer", listen=(ep(i),),
                     connect=(plan.hub, *plan.config.bus.connect, *lower), gossip=False,
                     lowlatency=not plan.tls)


def agent_processes(n: int, per_process: int = 1) -> dict[str, tuple[int, ...]]:
    """The run's agent processes, by supervisor name, and the agent ids each runs: agent-<i>
    for each agent (the default: one process per agent, as on real drones), or pods pod-<j> of
    `per_process` consecutive ids (swarmctl/agent/pod.py)."""
    if per_process <= 1:
        return {f"agent-{i}": (i,) for i in range(1, n + 1)}
    return {f"pod-{j + 1}": tuple(range(first, min(first + per_process, n + 1)))
            for j, first in enumerate(range(1, n + 1, per_process))}


def agent_nice(n: int) -> int:
    """CPU priority of the agents: with many more agents than cores, the one emulator process
    (every vehicle's telemetry and ACKs) and the GCS (the bus hub or router) must win the CPU,
    or take-off stalls on ACK time-outs. CFS weights: nice 0 = 1024, 10 = 110, 19 = 15, so
    100 agents at 10 still outweigh the emulator 11:1; at 19 they weigh 1.5:1. Any user may
    lower their own priority; small swarms keep 0."""
    return 0 if n <= 8 else 10 if n < 50 else 19


REALTIME_FROM = 50  # agents: below this the ordinary scheduler keeps the latencies low
# agent ticks per second per CPU that real-time scheduling may take on, with the CPU an agent
# tick costs (docs/performance.md) about 80 % of a core: more real-time work than the CPUs can
# do starves every ordinary process (the GCS, agents still starting)
REALTIME_TICKS_PER_CPU = 1000
# the same with the agents in pods (swarmctl/agent/pod.py), whose tick costs about half as much
POD_REALTIME_TICKS_PER_CPU = 1500


def agent_realtime(choice: str, n: int, rate_hz: float = 20.0, per_process: int = 1) -> int:
    """The agents' real-time priority for `--realtime` `choice` (0 = ordinary scheduling).

    auto: SCHED_RR priority 1 from REALTIME_FROM agents, when n x rate_hz fits the CPUs
    (REALTIME_TICKS_PER_CPU; POD_REALTIME_TICKS_PER_CPU for pods) and this host allows it, else
    off (the nice levels above still apply); on: always, refused when the host does not allow
    it; off: never. In flight an agent that cannot keep its ticks leaves real-time scheduling
    and its neighbours follow (agent.OverloadWatch). The emulator runs one level above the
    agents (its telemetry feeds all of them); the GCS stays an ordinary process below both
    (monitoring must never delay a control tick, and the GCS receives every agent's pose in
    bursts)."""
    if choice not in ("auto", "on", "off"):
        raise LaunchError(f"--realtime {choice!r}: expected auto, on or off")
    budget = POD_REALTIME_TICKS_PER_CPU if per_process > 1 else REALTIME_TICKS_PER_CPU
    fits = n * rate_hz <= budget * (os.cpu_count() or 1)
    if choice == "off" or (choice == "auto" and (n < REALTIME_FROM or not fits)):
        return 0
    refusal = realtime_refusal()
    if refusal is None:
        return 1
    if choice == "on":
        raise LaunchError(f"--realtime on: this host refuses real-time scheduling ({refusal}); "
                          "it needs root, CAP_SYS_NICE or `ulimit -r` >= 3; or use "
                          "--realtime auto (falls back to nice levels)")
    return 0


def sim_config(plan: RunPlan) -> dict[str, Any]:
    """The emulator config (docs/emulator.md): scattered homes, one client port per vehicle,
    the run's faults (vehicles.faults), each vehicle's own failsafe on its agent's heartbeats,
    and the separation monitor's distances from the flight-safety settings (when the config
    has them)."""
    from sim.config import to_dict

    v = plan.config.vehicles
    vehicles = []
    for i in range(plan.n):
        entry: dict[str, Any] = {
            "sysid": i + 1,
            "home": {"east": float(plan.homes[i, 0]), "north": float(plan.homes[i, 1]), "up": 0.0},
            "ports": {"client": plan.ports[i]}}
        if plan.vehicle_ports:  # its own port, fixed: the agent's link accepts only that one
            entry["ports"]["local"] = plan.vehicle_ports[i]
        if plan.link_hosts:  # across hosts: the companion's address, the vehicle's own
            link = plan.link_host(i + 1)  # a link on every address: send to the companion's
            entry["ports"]["client_host"] = plan.mesh_host(i + 1) if link == "0.0.0.0" else link
            entry["ports"]["host"] = plan.vehicle_hosts[i] or "0.0.0.0"
        if plan.secure and VEHICLE_SIGNING:
            entry["signing_key"] = str(plan.vehicle_key(i + 1))
        vehicles.append(entry)
    # An agent that dies leaves its vehicle hovering: the vehicle lands on its own once its
    # agent's 1 Hz heartbeats (link/vehicle.py, sysid 255) stop. ArduPilot: the GCS failsafe,
    # LAND (5) after FS_GCS_TIMEOUT s, in every mode (FS_OPTIONS 0: also BRAKE and LOITER);
    # 10 s rides out lossy links (20 % loss drops nine heartbeats in a row with p = 5e-7) and an
    # agent's restart. PX4 counts only MAV_TYPE_GCS heartbeats for its GCS failsafe; its answer
    # to a dead companion is the offboard-loss failsafe: COM_OBL_RC_ACT 4, land.
    failsafe = {"ardupilot": {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 10.0, "FS_OPTIONS": 0},
                "px4": {"COM_OBL_RC_ACT": 4}}[v.flavour]
    # near miss: closer than the distance the agents' filter keeps; collision: the vehicles'
    # bodies touch. Hook: the flight-safety section of the swarm config (`safety`: d_safe via
    # `distance`, `vehicle_radius`); without it the emulator's defaults apply.
    safety = getattr(plan.config, "safety", None)
    separation = {} if safety is None else {
        "warn_distance": float(safety.distance),
        "collision_distance": min(2.0 * float(safety.vehicle_radius), float(safety.distance))}
    return {
        "flavour": v.flavour,
        "origin": {"lat": v.origin.lat, "lon": v.origin.lon, "alt": v.origin.alt},
        "gcs_port": 0, "local_base": 0, "gcs_local_base": 0,
        "vehicles": vehicles,
        "faults": to_dict(v.faults),
        "params": failsafe,
        "separation": separation,
    }


def write_security(plan: RunPlan) -> None:
    """The run's secrets, before anything starts (docs/security.md): in <run>/security/ (0700),
    a Zenoh credential per identity (its password, the run's Zenoh id, the dictionary of who
    may link to it and its access control, generated from the policy for the run's topology)
    and a MAVLink signing key per vehicle, each file 0600. A reused run directory gets new ones."""
    from swarmctl.bus.credentials import create_run_credentials
    from swarmctl.bus.policy import Policy, Topology
    from swarmctl.link.signing import create_vehicle_keys
    from swarmctl.private_files import private_dir

    rows = plan.design.agents
    policy = Policy.for_swarm(plan.config.name, [r.id for r in rows],
                              {r.id: r.neighbours for r in rows})
    topology = Topology.router_mesh(policy, mesh=plan.config.bus.mode == "peer")
    private_dir(plan.security_dir)
    if plan.tls:
        write_run_certificates(plan.tls_dir, policy.identities)
    create_run_credentials(plan.security_dir / "zenoh", policy, topology, overwrite=True,
                           tls_dir=plan.tls_dir if plan.tls else None)
    create_vehicle_keys(plan.security_dir / "mavlink", [r.id for r in rows], overwrite=True)


def write_run_certificates(directory: Path, identities) -> None:
    """With security.tls: a new CA for the run and a certificate per identity, for this host
    (127.0.0.1, localhost), in `directory` (0700; keys 0600). Each credential file names the
    directory, so every process's session runs mutual TLS with its own certificate."""
    from swarmctl.bus import tls

    tls.create_ca(directory, overwrite=True)
    for ident in identities:
        tls.issue(directory, ident, ("127.0.0.1", "localhost"), overwrite=True)


def security_record(plan: RunPlan) -> dict[str, Any]:
    """What run.json says about the run's security (the tools find the operator's file here)."""
    from swarmctl.bus.policy import GCS, OPERATOR

    if not plan.secure:
        return {"enabled": False, "why": plan.insecure,
                "note": f"NO SECURITY: anyone who reaches {plan.endpoints[0]} commands the swarm",
                "vehicle_signing": False, "vehicle_peer_lock": bool(plan.vehicle_ports)}
    return {"enabled": True, "dir": str(plan.security_dir.resolve()),
            "operator": str(plan.credential(OPERATOR)), "gcs": str(plan.credential(GCS)),
            "vehicle_signing": VEHICLE_SIGNING, "vehicle_peer_lock": bool(plan.vehicle_ports),
            "tls": plan.tls, **({"tls_dir": str(plan.tls_dir)} if plan.tls else {})}


def write_run_dir(plan: RunPlan, config_path: str | Path, mission_path: Path | None) -> None:
    lay = plan.layout
    lay.agents.mkdir(parents=True, exist_ok=True)
    lay.logs.mkdir(parents=True, exist_ok=True)
    for src, name in ((config_path, "swarm.yaml"), (mission_path, "mission.yaml")):
        if src is not None and Path(src).resolve() != (plan.run_dir / name).resolve():
            shutil.copyfile(src, plan.run_dir / name)
    lay.design.write_text(json.dumps(plan.design.to_json(), indent=1) + "\n")
    lay.sim_config.write_text(json.dumps(sim_config(plan), indent=1) + "\n")
    if plan.secure:
        write_security(plan)
    for i in range(1, plan.n + 1):
        agent_settings(plan, i).write(lay.agent_settings(i))
    write_run_json(plan, {"state": "prepared"})


def write_run_json(plan: RunPlan, extra: dict[str, Any]) -> None:
    lay = plan.layout
    old = json.loads(lay.run_json.read_text()) if lay.run_json.is_file() else {}
    old.update({
        "swarm": plan.config.name, "config": str(Path(plan.config.source).resolve()),
        "formation": str(plan.config.formation), "mission": plan.mission.name,
        "n": plan.n, "hub": plan.endpoints[0], "ports": list(plan.ports),
        "homes": plan.homes.tolist(), "scale": plan.config.scale, "kappa": plan.config.kappa,
        "control_period": 1.0 / plan.config.control.rate_hz,
        "stale_after": plan.config.control.stale_after, "duration": plan.duration,
        "speed_limit": plan.config.vehicles.speed_limit,
        "security": security_record(plan),
        "safety": {"avoid": plan.config.safety.avoid, "d_safe": plan.config.safety.distance,
                   "vehicle_radius": plan.config.safety.vehicle_radius,
                   "min_scale": plan.config.min_scale},
        **extra,
    })
    lay.run_json.write_text(json.dumps(old, indent=1) + "\n")


# ------------------------------------------------------------------------------------ run
@dataclass
class Launch:
    """One supervised run of a prepared plan."""

    plan: RunPlan
    quiet: bool = False
    ready_timeout: float = 90.0
    land_timeout: float = 45.0
    wave_size: int = 0  # agents started together; 0 = two per CPU (see _start_agents)
    wave_patience: float = 10.0  # s a wave may take to show its liveliness tokens
    sup: Supervisor = field(init=False)
    exits: list[Exit] = field(default_factory=list)
    crashes: list[str] = field(default_factory=list)
    stop_reason: str = ""
    scheduling: dict[str, str] = field(default_factory=lambda: {"all": "ordinary (nice levels)"})
    restarts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.sup = Supervisor(self.plan.layout.logs)
        self._signalled: str | None = None

    @functools.cached_property
    def groups(self) -> dict[str, tuple[int, ...]]:
        """The agent processes by supervisor name, and the agents each runs."""
        return agent_processes(self.plan.n, self.plan.config.control.agents_per_process)

    def say(self, text: str, stream=None) -> None:
        """A progress line on stdout (or `stream`). A terminal that hung up (closed: every write
        fails) must not stop the launcher from landing the swarm: from then on its output goes
        to <run>/logs/launcher.log."""
        if self.quiet and stream is None:
            return
        try:
            print(text, file=stream or sys.stdout, flush=True)
        except OSError:
            output_to_file(self.plan.layout.logs / "launcher.log")
            print(text, file=stream or sys.stdout, flush=True)

    def _on_signal(self, signum, _frame) -> None:
        self._signalled = signal.Signals(signum).name

    # -- process commands
    def sim_args(self) -> list[str]:
        lay = self.plan.layout
        return [PY, "-m", "sim", "--vehicles", str(self.plan.n), "--config", str(lay.sim_config),
                "--run-dir", str(self.plan.run_dir)]

    @property
    def own_router(self) -> bool:
        """Whether the run starts its own router (on the hub endpoint), or uses the external
        one the config names (bus.mode client with bus.connect)."""
        bus = self.plan.config.bus
        return not (bus.mode == "client" and bus.connect)

    def router_args(self) -> list[str]:
        from swarmctl.bus.policy import ROUTER

        args = [PY, "-m", "swarmctl", "router", "--listen", self.plan.hub, "--swarm",
                self.plan.config.name, "--ready-file", str(self.plan.layout.router_ready)]
        if self.plan.secure:
            args += ["--credentials", str(self.plan.credential(ROUTER))]
        return args

    def gcs_args(self) -> list[str]:
        lay = self.plan.layout
        # The original config (its relative paths resolve against its own folder).
        args = [PY, "-m", "swarmctl", "gcs", str(Path(self.plan.config.source).resolve()),
                "--design", str(lay.design), "--run-dir", str(self.plan.run_dir)]
        # the GCS is a client of the swarm's router: it can crash or restart without taking the
        # bus down with it (the agents and `swarmctl land` still reach each other)
        args += ["--bus-mode", "client"]
        if self.own_router:
            args += ["--connect", self.plan.hub]
        if self.plan.secure:
            from swarmctl.bus.policy import GCS

            args += ["--credentials", str(self.plan.credential(GCS))]
        if (self.plan.run_dir / "mission.yaml").is_file():
            args += ["--mission", str(self.plan.run_dir / "mission.yaml")]
        else:
            m = self.plan.mission.phases[1]
            if m.mode:
                args += ["--mode", m.mode]
            if self.plan.duration:
                args += ["--duration", str(self.plan.duration)]
        return args

    def agent_args(self, name: str) -> list[str]:
        """The command of agent process `name`: one agent, or a pod of several."""
        files = [str(self.plan.layout.agent_settings(i)) for i in self.groups[name]]
        return [PY, "-m", "swarmctl", "pod" if name.startswith("pod-") else "agent", *files]

    # -- waiting
    def _wait_file(self, path: Path, what: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not path.is_file():
            self._check_exits(fatal=True)
            if self._signalled:
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise LaunchError(f"{what} not ready after {timeout:g} s; see "
                                  f"{self.plan.layout.logs}")
            time.sleep(0.05)

    def _check_exits(self, fatal: bool = False) -> list[Exit]:
        new = self.sup.poll()
        for e in new:
            self.exits.append(e)
            # Exit code 0 is a clean end (an agent after landing, the GCS after the mission).
            if not e.expected and e.code != 0:
                msg = e.describe()
                log = self.sup.children[e.name].log_path
                tail = _tail(log)
                self.crashes.append(msg)
                self.say(f"launcher: {msg}; log {log}{': ' + tail if tail else ''}")
                if fatal:
                    raise LaunchError(f"{msg} during start-up; see {log}")
        return new

    def run(self) -> int:
        """Start, supervise, land, stop. Returns 0 when the mission completed cleanly."""
        old = {s: signal.signal(s, self._on_signal)
               for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        t0 = time.time()
        outcome = "error"
        from swarmctl.gcs_client import GcsClient

        client: GcsClient | None = None
        try:
            self.say(f"run dir {self.plan.run_dir}")
            self._say_security()
            self.say(f"starting emulator ({self.plan.n} vehicles)")
            self.sup.start("sim", self.sim_args())
            self._wait_file(self.plan.layout.sim_ready, "the emulator", self.ready_timeout)
            if self.plan.realtime:  # above both agent levels (agent.PublishFirst): all telemetry
                self.scheduling = {
                    "emulator": realtime(self.sup.pids()["sim"], self.plan.realtime + 2),
                    "agents": f"SCHED_RR priority {self.plan.realtime} once all airborne"}
                self.say(f"scheduling: emulator {self.scheduling['emulator']}, agents "
                         f"{self.scheduling['agents']}, GCS ordinary")
            if self.own_router:
                self.say(f"starting the swarm's router ({self.plan.hub})")
                self.sup.start("router", self.router_args())
                self._wait_file(self.plan.layout.router_ready, "the router", self.ready_timeout)
            self.say("starting ground station")
            self.sup.start("gcs", self.gcs_args())
            self._wait_file(self.plan.layout.gcs_ready, "the ground station", self.ready_timeout)
            client = self._open_client()
            self._start_agents(client)
            t_started = time.time()
            write_run_json(self.plan, {"state": "running", "started": t0,
                                       "launcher_pid": os.getpid(), "pids": self.sup.pids(),
                                       "scheduling": self.scheduling})
            outcome = self._supervise(client, t_started)
        except KeyboardInterrupt:
            self.stop_reason = self._signalled or "interrupted"
            outcome = "interrupted"
        finally:
            if client is not None and outcome not in ("completed", "aborted"):
                self._land(client)
            if client is not None:
                client.close()
            self.say("stopping processes")
            outcome = self._stop_all(outcome)
            for s, h in old.items():
                signal.signal(s, h)
            write_run_json(self.plan, {
                "state": "stopped", "outcome": outcome, "reason": self.stop_reason,
                "started": t0, "ended": time.time(), "crashes": self.crashes,
                "exits": [e.__dict__ for e in self.exits],
                "pids": self.sup.pids(), "scheduling": self.scheduling,
            })
        self.say(f"run {outcome}: {self.stop_reason}")
        return 0 if outcome == "completed" and not self.crashes else 1

    def _say_security(self) -> None:
        """One line on the run's security; without it, a loud note (on stderr even when quiet)."""
        rec = security_record(self.plan)
        if not rec["enabled"]:
            note = (f"launcher: WARNING: {rec['note']} (security off: {rec['why']}); "
                    "see docs/security.md")
            self.say(note, stream=sys.stderr)
            return
        self.say(f"security: bus authenticated{', mutual TLS' if rec['tls'] else ''}, access "
                 "policy at the router and the agents; "
                 f"credentials in {rec['dir']} (operator: {rec['operator']}); vehicle links "
                 "locked to their vehicles" + ("; MAVLink 2 signed (a key per vehicle)"
                                               if rec["vehicle_signing"] else
                                               " (MAVLink signing off: VEHICLE_SIGNING)"))

    def _open_client(self):
        """The launcher's session: the operator's (status, requests to the GCS), and it holds
        the GCS's credential for the direct LAND/HOLD when the GCS does not answer."""
        from swarmctl.bus.policy import GCS, OPERATOR
        from swarmctl.bus.security import SessionSecurity
        from swarmctl.gcs_client import GcsClient

        security = commander = None
        if self.plan.secure:
            security = SessionSecurity.load(OPERATOR, self.plan.credential(OPERATOR))
            commander = SessionSecurity.load(GCS, self.plan.credential(GCS))
        return GcsClient.open(self.plan.config.name, self.plan.endpoints, security=security,
                              commander=commander)

    def _stop_all(self, outcome: str) -> str:
        """Stop every process (agents first: asked to stop, each lands its vehicle before it
        exits, so they get the landing time), then say what the ground truth shows."""
        agents = list(self.groups)
        self.exits += self.sup.stop_all(timeout=self.land_timeout,
                                        order=[agents, ["gcs"], ["router"]])
        left = vehicles_left_flying(self.plan.run_dir)
        if not left:
            return outcome
        what = "; ".join(f"vehicle {i}: {state}" for i, state in left.items())
        self.stop_reason = (f"{self.stop_reason}; " if self.stop_reason else "") + (
            f"NOT LANDED at the end: {what}")
        self.say(f"launcher: {len(left)} vehicle(s) not landed and disarmed: {what}")
        return "vehicles-left"

    def _start_agents(self, client) -> None:
        """Start the agent processes (agents, or pods of them) a few at a time (Waves: at
        most `size` started and not yet showing all their liveliness tokens, i.e. interpreters
        importing and opening their sessions), so the imports never starve the emulator and
        the GCS; progress is shown."""
        from swarmctl.bus.presence import AgentPresence

        n = self.plan.n
        size = self.wave_size or 2 * (os.cpu_count() or 1)
        names = list(self.groups)
        waves = Waves(range(len(names)), size, self.wave_patience)
        per = self.plan.config.control.agents_per_process
        self.say(f"starting {n} agents, {size} at a time" if per <= 1 else
                 f"starting {n} agents in {len(names)} pods of up to {per}, {size} pods at a "
                 "time")
        presence = AgentPresence(client.bus, client.keys)
        last_print = time.monotonic()
        try:
            while True:
                alive = presence.alive
                now = time.monotonic()
                up = {g for g, name in enumerate(names)
                      if all(i in alive for i in self.groups[name])}
                for g in waves.due(now, up):
                    # imports at most at nice 10 (a nice-19 interpreter starts slowly against
                    # a flying swarm); the agent lowers itself to its settings' nice before it
                    # opens its session
                    self.sup.start(names[g], self.agent_args(names[g]),
                                   env=small_runtime_env(), nice=min(10, agent_nice(n)))
                if waves.done and (len(alive) >= n or now - waves.started_at > self.wave_patience):
                    break
                for e in self._check_exits():
                    if e.name in ("sim", "gcs"):
                        raise LaunchError(f"{e.describe()} while the agents were starting; see "
                                          f"{self.sup.children[e.name].log_path}")
                if self._signalled:
                    raise KeyboardInterrupt
                if now - last_print >= 1.0:
                    last_print = now
                    self.say(f"  agents alive {len(alive)}/{n} (started {waves.handed_out})")
                presence.changed.wait(0.05)
                presence.changed.clear()
        finally:
            presence.close()
        if waves.waited_out:
            late = sorted(i for g in waves.waited_out for i in self.groups[names[g]])
            self.say(f"launcher: agent(s) {late} took over "
                     f"{self.wave_patience:g} s to come up; started the next wave anyway")
        self.say(f"  agents alive {len(presence.alive)}/{n}")

    def _supervise(self, client, t_started: float) -> str:
        last_print = 0.0
        ready = False
        held = False
        while True:
            if self._signalled:
                self.stop_reason = f"{self._signalled} received: landing"
                self.say(f"launcher: {self.stop_reason}")
                return "interrupted"
            # With a mission, --duration is a hard cap; with --mode the GCS lands after it.
            slack = 90.0 if self.plan.mission.name == "default" else 0.0
            if self.plan.duration and time.time() - t_started > self.plan.duration + slack:
                self.stop_reason = f"duration {self.plan.duration:g} s reached: landing"
                self.say(f"launcher: {self.stop_reason}")
                return "duration"
            for e in self._check_exits():
                if e.name == "gcs":
                    if e.code == 0:
                        return self._mission_outcome()
                    self.stop_reason = f"ground station crashed ({e.describe()})"
                    self._restart_gcs()
                    return "gcs-crash"
                if e.name == "sim":
                    self.stop_reason = f"emulator crashed ({e.describe()})"
                    return "sim-crash"
                if e.name in self.groups and e.code != 0:
                    if not held:
                        held = True
                        self._hold_after_crash(client, e)
                    self._restart_agent(e)
            if time.monotonic() - last_print > (0.5 if not ready else 2.0):
                last_print = time.monotonic()
                s = client.ping()
                if s is not None:
                    if not ready and s.get("airborne", 0) >= self.plan.n:
                        ready = True
                        if self.plan.realtime:
                            self._agents_realtime()
                    err = s.get("shape_error")
                    self.say(
                        f"  t={time.time() - t_started:5.1f}s  phase {s.get('phase')}  "
                        f"mode {s.get('mode')}/{s.get('command')}  alive {s.get('alive')}/"
                        f"{s.get('expected')}  airborne {s.get('airborne')}  "
                        f"shape error {'-' if err is None else f'{err:.4f}'}")
            time.sleep(0.05)

    def _restart_gcs(self) -> None:
        """A crashed GCS is started again so the swarm lands under a ground station: the router
        kept the bus up, the new GCS's epoch makes the agents obey it, and it holds the swarm
        (it does not resume the mission) until the launcher's LAND."""
        self.plan.layout.gcs_ready.unlink(missing_ok=True)
        self.sup.restart("gcs")
        write_run_json(self.plan, {"pids": self.sup.pids()})
        try:
            self._wait_file(self.plan.layout.gcs_ready, "the restarted ground station", 30.0)
        except LaunchError as exc:
            self.say(f"launcher: {exc}; landing the agents directly")
            return
        self.stop_reason += "; restarted it to land the swarm"
        self.say(f"launcher: {self.stop_reason}")

    def _agents_realtime(self) -> None:
        """Every agent under SCHED_RR, now that the whole swarm is airborne. Not earlier:
        real-time agents in flight take the CPU from the ordinary processes still starting (an
        interpreter's imports, the GCS watching their liveliness). Each agent sees the change
        within a second and watches its ticks from then on (agent.scheduling.OverloadWatch)."""
        pids = [pid for name, pid in self.sup.pids().items() if name in self.groups]
        said = [realtime(pid, self.plan.realtime) for pid in pids]
        done = sum(x.startswith("SCHED_RR") for x in said)
        refused = sorted({x for x in said if not x.startswith("SCHED_RR")})
        self.scheduling["agents"] = (f"SCHED_RR priority {self.plan.realtime} once all "
                                     f"airborne ({done} of {len(pids)} agents)")
        self.say(f"launcher: all airborne: agents under SCHED_RR priority {self.plan.realtime} "
                 f"({done} of {len(pids)}){'; ' + ', '.join(refused) if refused else ''}")

    def _mission_outcome(self) -> str:
        """The GCS ended after landing: completed, unless its mission aborted on the way."""
        from swarmctl.runrecord import read_events

        try:
            aborts = [e for e in read_events(self.plan.run_dir, "phase") if e.get("abort")]
        except SwarmctlError:
            aborts = []
        if aborts:
            self.stop_reason = f"mission aborted: {aborts[0].get('reason')} (landed)"
            return "aborted"
        self.stop_reason = "mission complete"
        return "completed"

    def _restart_agent(self, e: Exit) -> None:
        """A crashed agent leaves its vehicle hovering with nobody to fly it: start it again
        (it takes over the flying vehicle, holds with the swarm, and lands with it), at most
        AGENT_RESTARTS times (an agent that keeps crashing has a reason to)."""
        count = self.restarts.get(e.name, 0)
        if count >= AGENT_RESTARTS:
            self.say(f"launcher: {e.name} crashed again; not restarting it ({count} restarts)")
            return
        self.restarts[e.name] = count + 1
        self.sup.restart(e.name)
        write_run_json(self.plan, {"pids": self.sup.pids(), "restarts": self.restarts})
        self.say(f"launcher: restarted {e.name} to take over its vehicle")

    def _hold_after_crash(self, client, e: Exit) -> None:
        """Safe hold after an agent crash, unless the GCS already acted on the loss itself
        (its mission's on_agent_lost: hold or land) — then the mission's choice stands."""
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            s = client.ping()
            if s is not None and s.get("lost"):
                self.say(f"launcher: {e.name} crashed; the ground station reports agents "
                         f"{s['lost']} lost and is in {s.get('phase')} ({s.get('command')})")
                return
            time.sleep(0.2)
        reply = client.request_hold()
        self.say(f"launcher: {e.name} crashed: swarm on hold ({reply})")

    def _land(self, client) -> None:
        """Land the swarm through the GCS (or directly if the GCS is gone) and wait, bounded."""
        agents = list(self.groups)
        if not any(n in self.sup.running() for n in agents):
            return
        self.say("landing the swarm")
        ok = client.request_land()
        if not ok:
            client.broadcast_land()
        left = self.sup.wait(agents, self.land_timeout)
        if left:
            self.say(f"launcher: {len(left)} agent(s) still flying after {self.land_timeout:g} s "
                     f"({', '.join(left)}); stopping them")


def output_to_file(path: Path) -> None:
    """Point this process's stdout and stderr (file descriptors 1 and 2: also what the
    interpreter writes at exit and any traceback) at `path`, appended to; for a process whose
    terminal has gone."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    for target in (1, 2):
        os.dup2(fd, target)
    os.close(fd)
    os.write(2, f"launcher: the terminal hung up; output continues here ({time.ctime()})\n"
             .encode())


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


def launch(config_path: str | Path, **kwargs: Any) -> tuple[RunPlan, int]:
    quiet = kwargs.pop("quiet", False)
    plan = prepare(config_path, **kwargs)
    return plan, Launch(plan, quiet=quiet).run()
