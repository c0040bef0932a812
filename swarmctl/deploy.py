"""One bundle directory per host from a swarm config and a hosts file (`swarmctl prepare`).

The launcher's own preparation (launch.check_inputs, launch.write_run_dir) runs once, with the
hosts' fixed addresses and ports instead of free loopback ones; its files are then shared out so
that each host holds what its processes need and no other host's secrets::

    OUT/ground/       the ground PC, a run directory: swarm.yaml with its formation.yaml and
                      mission.yaml beside it, design.json, run.json, security/zenoh/ (router,
                      gcs, operator) and start.sh (the router, then the GCS)
    OUT/<companion>/  agent-<i>.json for each agent it runs (vehicle URL, mesh endpoints,
                      relative paths), security/zenoh/agent-<i>.* and security/mavlink/
                      vehicle-<i>.key, records/, start.sh (its agents)
    OUT/vehicles/     with `emulator:` in the hosts file: sim.json and start.sh (the emulator)

A user copies one directory to each host and runs its ``sh start.sh`` there (``SWARMCTL`` in the
environment replaces the ``swarmctl`` command, e.g. ``SWARMCTL="python -m swarmctl"``).
Paths inside a bundle are relative to it; start.sh changes into its folder first.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

from swarmctl.config.hosts import Companion, Hosts, load_hosts
from swarmctl.launch import PY, Launch, LaunchError, RunPlan, check_inputs, write_run_dir
from swarmctl.private_files import private_dir

GROUND, VEHICLES = "ground", "vehicles"
RECORDS = "records"  # an agent's log, CSV and summary, inside its companion's bundle


@dataclass(frozen=True)
class Bundles:
    """What `prepare_bundles` wrote: the output folder and, per bundle name, its host's
    address and its start script."""

    out: Path
    plan: RunPlan
    hosts: Hosts
    scripts: dict[str, tuple[str, Path]]


def prepare_bundles(config_path: str | Path, hosts_path: str | Path, out: str | Path, *,
                    mission_path: str | Path | None = None, insecure: bool = False) -> Bundles:
    """Check the config, its mission and the hosts file, then write every bundle under
    ``out`` (which must be empty or absent: bundles hold fresh secrets)."""
    hosts = load_hosts(hosts_path)
    inp = check_inputs(config_path, mission_path=mission_path, insecure=insecure)
    config, n = inp.config, inp.design.n
    hosts.check_agents(n)
    if config.bus.hub:
        raise LaunchError(f"{config.source}: bus.hub: {config.bus.hub!r}: across hosts the "
                          f"swarm's router listens on the ground's address "
                          f"({hosts.source}: ground); fix: remove bus.hub")
    if config.bus.connect:
        raise LaunchError(f"{config.source}: bus.connect: {list(config.bus.connect)}: the "
                          "bundles bring their own router; fix: remove bus.connect")
    out = Path(out).resolve()
    if out.exists() and any(out.iterdir()):
        raise LaunchError(f"{out}: not empty; fix: give a new folder (bundles hold fresh "
                          "credentials, and old ones must not mix in)")
    ground = out / GROUND
    ground.mkdir(parents=True)
    config = _ground_config(config, inp.mission_file, ground)
    plan = _plan(config, inp, hosts, ground)
    write_run_dir(plan, ground / "swarm.yaml",
                  ground / "mission.yaml" if inp.mission_file else None)
    scripts = {GROUND: (hosts.ground.address, _ground_script(plan, hosts))}
    for c in hosts.companions:
        scripts[c.name] = (c.address, _companion_bundle(plan, c, out / c.name))
    if hosts.emulator is not None:
        scripts[VEHICLES] = (hosts.emulator.address, _vehicles_bundle(plan, out / VEHICLES))
    _strip_ground(plan)
    return Bundles(out, plan, hosts, scripts)


def _ground_config(config, mission_file: Path | None, ground: Path):
    """The swarm config as the ground bundle holds it: its formation and mission beside it."""
    import yaml

    from swarmctl.config import read_yaml

    raw = read_yaml(config.source)
    shutil.copyfile(config.formation, ground / "formation.yaml")
    raw["formation"] = "formation.yaml"
    raw.pop("mission", None)
    mission = None
    if mission_file is not None:
        shutil.copyfile(mission_file, ground / "mission.yaml")
        raw["mission"] = mission = "mission.yaml"
    (ground / "swarm.yaml").write_text(
        f"# the swarm config of {config.source}, as `swarmctl prepare` bundled it\n"
        + yaml.safe_dump(raw, sort_keys=False))
    return replace(config, source=str(ground / "swarm.yaml"), formation=ground / "formation.yaml",
                   mission=None if mission is None else ground / mission)


def _plan(config, inp, hosts: Hosts, ground: Path) -> RunPlan:
    """The launcher's plan with the hosts' addresses and fixed ports (docs/multihost.md)."""
    n, p = inp.design.n, hosts.ports
    ids = range(1, n + 1)
    where = [hosts.companion_of(i) for i in ids]
    emu = hosts.emulator.address if hosts.emulator is not None else None
    return RunPlan(
        config, inp.mission, inp.design, ground,
        hub=f"tcp/{hosts.ground.address}:{hosts.ground.router_port}", homes=inp.homes,
        ports=tuple(p.vehicle_base + i for i in ids), duration=None,
        bus_ports=tuple(p.mesh_base + i for i in ids) if config.bus.mode == "peer" else (),
        vehicle_ports=tuple(p.autopilot_base + i for i in ids), insecure=inp.insecure,
        mesh_hosts=tuple(c.address for c in where),
        link_hosts=tuple(c.vehicle_address for c in where),
        vehicle_hosts=tuple(c.autopilot_address or emu for c in where),
        vehicle_urls=tuple(c.vehicle_urls.get(str(i)) for i, c in zip(ids, where, strict=True)))


def _portable(args: list[str], root: Path) -> str:
    """A process's command line as a start script writes it: `$SWARMCTL` for the interpreter
    and paths relative to the bundle (the script runs in its folder)."""
    if args[:3] == [PY, "-m", "swarmctl"]:
        head, args = "$SWARMCTL", args[3:]
    elif args[:3] == [PY, "-m", "sim"]:
        head, args = "$SWARMCTL sim", args[3:]
    else:
        raise AssertionError(args)
    prefix = str(root) + os.sep
    rel = ["." if a == str(root) else a.removeprefix(prefix) for a in args]
    return " ".join([head, *map(shlex.quote, rel)])


_HEAD = """#!/bin/sh
# {what}
# Copy this folder to the host and run `sh start.sh` there; Ctrl-C (or SIGTERM) stops it.
# SWARMCTL replaces the swarmctl command, e.g. SWARMCTL="python -m swarmctl".
cd "$(dirname "$0")" || exit 1
SWARMCTL=${{SWARMCTL:-swarmctl}}
"""


def _write_script(path: Path, what: str, body: str) -> Path:
    path.write_text(_HEAD.format(what=what) + body)
    path.chmod(0o755)
    return path


def _ground_script(plan: RunPlan, hosts: Hosts) -> Path:
    launch = Launch(plan, quiet=True)
    root = plan.run_dir
    body = f"""rm -f router-ready.json gcs-ready.json
{_portable(launch.router_args(), root)} &
router=$!
trap 'kill -TERM $router $gcs 2>/dev/null' INT TERM HUP
while [ ! -f router-ready.json ]; do kill -0 $router 2>/dev/null || exit 1; sleep 0.2; done
{_portable(launch.gcs_args(), root)} &
gcs=$!
until wait $gcs; do kill -0 $gcs 2>/dev/null || break; done
kill -TERM $router 2>/dev/null
wait $router
"""
    return _write_script(root / "start.sh", f"swarmctl bundle: the ground PC "
                         f"({hosts.ground.address}) of swarm {plan.config.name}: its router on "
                         f"{plan.hub}, then its ground station", body)


def _copy_private(src: Path, dst_dir: Path) -> None:
    private_dir(dst_dir.parent)  # security/ (0700), then its zenoh/ or mavlink/
    private_dir(dst_dir)
    dst = dst_dir / src.name
    shutil.copyfile(src, dst)
    dst.chmod(0o600)


def _companion_bundle(plan: RunPlan, c: Companion, root: Path) -> Path:
    from swarmctl.bus.policy import agent_identity
    from swarmctl.launch import agent_settings

    root.mkdir()
    (root / RECORDS).mkdir()
    zenoh = plan.security_dir / "zenoh"
    for i in c.agents:
        s = agent_settings(plan, i)
        if plan.secure:
            ident = agent_identity(i)
            for f in sorted(zenoh.glob(f"{ident}.*")):
                _copy_private(f, root / "security" / "zenoh")
            s = replace(s, credentials=f"security/zenoh/{ident}.json")
        # the ordinary transport on links between hosts: on the low-latency one a put writes
        # the socket on the control loop's thread, and a cut link (full TCP buffer) blocks the
        # loop until TCP gives up, minutes later; the ordinary one queues and drops
        s = replace(s, run_dir=RECORDS, bus=replace(s.bus, lowlatency=False))
        if s.vehicle.signing_key:  # the bundle's own copy of its vehicle's signing key
            _copy_private(Path(s.vehicle.signing_key), root / "security" / "mavlink")
            s = replace(s, vehicle=replace(
                s.vehicle, signing_key=f"security/mavlink/{Path(s.vehicle.signing_key).name}"))
        s.write(root / f"agent-{i}.json")
    ids = " ".join(map(str, c.agents))
    per = plan.config.control.agents_per_process
    if per <= 1:
        start = f'for i in {ids}; do $SWARMCTL agent agent-$i.json & pids="$pids $!"; done'
    else:  # pods of `per` of this companion's agents (control.agents_per_process)
        pods = [c.agents[k:k + per] for k in range(0, len(c.agents), per)]
        start = "\n".join("$SWARMCTL pod " + " ".join(f"agent-{i}.json" for i in pod)
                          + ' & pids="$pids $!"' for pod in pods)
    body = f"""pids=
{start}
trap 'kill -TERM $pids 2>/dev/null' INT TERM HUP
until wait; do :; done
"""
    return _write_script(root / "start.sh", f"swarmctl bundle: companion {c.name} ({c.address}) "
                         f"of swarm {plan.config.name}: agents {ids}", body)


def _vehicles_bundle(plan: RunPlan, root: Path) -> Path:
    root.mkdir()
    sim = json.loads(plan.layout.sim_config.read_text())
    for entry in sim.get("vehicles", []):
        if isinstance(entry, dict) and entry.get("signing_key"):  # signed links: own copies
            key = Path(entry["signing_key"])
            _copy_private(key, root / "security" / "mavlink")
            entry["signing_key"] = f"security/mavlink/{key.name}"  # against sim.json's folder
    (root / "sim.json").write_text(json.dumps(sim, indent=1) + "\n")
    args = Launch(plan, quiet=True).sim_args()
    line = _portable(args, plan.run_dir).replace("--run-dir .", "--run-dir records")
    (root / RECORDS).mkdir()
    return _write_script(root / "start.sh", f"swarmctl bundle: the emulator of swarm "
                         f"{plan.config.name} ({plan.n} vehicles; truth.csv in records/)",
                         f"exec {line}\n")


def _strip_ground(plan: RunPlan) -> None:
    """The ground keeps its own secrets only (router, gcs, operator)."""
    from swarmctl.bus.policy import GCS, OPERATOR, ROUTER

    shutil.rmtree(plan.layout.agents, ignore_errors=True)
    plan.layout.sim_config.unlink(missing_ok=True)
    shutil.rmtree(plan.security_dir / "mavlink", ignore_errors=True)
    zenoh = plan.security_dir / "zenoh"
    if zenoh.is_dir():
        for f in zenoh.iterdir():
            if f.name.split(".")[0] not in (ROUTER, GCS, OPERATOR):
                f.unlink()


def describe(b: Bundles) -> str:
    """What `swarmctl prepare` prints: each bundle, its host and its one command."""
    lines = [f"bundles of swarm {b.plan.config.name} ({b.plan.n} agents) in {b.out}:"]
    for name, (address, script) in b.scripts.items():
        lines.append(f"  {name:<12} on {address:<15} sh {script.relative_to(b.out)}")
    lines.append("start the ground first, then the companions (and the emulator, if any); "
                 "copy each folder to its host")
    if not b.plan.secure:
        lines.append(f"WARNING: no security ({b.plan.insecure}): anyone who reaches "
                     f"{b.plan.hub} commands the swarm")
    return "\n".join(lines)
