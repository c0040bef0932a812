"""Where a swarm's processes run across machines (`swarmctl prepare CONFIG --hosts hosts.yaml`).

A hosts file names the ground PC (the swarm's router and the GCS) and each companion computer
with its agents; `swarmctl prepare` turns it and a swarm config into one bundle directory per host
(swarmctl/deploy.py, docs/multihost.md)::

    ground: {address: 10.0.0.1}              # the router listens on tcp/10.0.0.1:7447
    companions:
      - name: drone-a
        address: 10.0.0.11                   # its agents' mesh listeners (bus mode peer)
        agents: [1, 2, 3, 4]
        vehicle_address: 0.0.0.0             # where its agents listen for their vehicles
        autopilot_address: 192.168.7.2       # the only sender an agent's link accepts
      - {name: drone-b, address: 10.0.0.12, agents: [5, 6, 7, 8]}
    emulator: {address: 10.0.0.20}           # optional: a bundle for the emulator's host

Every error is a ConfigError ``hosts.yaml: companions[1].agents: ...; fix``.
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path
from typing import Any

from swarmctl.config import ConfigError, read_yaml
from swarmctl.schema import internal, invalid, load, setting, settings

__all__ = ["Companion", "Emulator", "Ground", "Hosts", "HostPorts", "load_hosts", "parse_hosts"]


def _address(text: str) -> None:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        raise invalid("", f"{text!r} is not an IPv4 address",
                      "write the host's address on the swarm network, e.g. 10.0.0.11") from None


def _host_name(name: str) -> None:
    if not re.match(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", name) or name in ("ground", "vehicles"):
        raise invalid("", f"{name!r} must be 1-64 letters, digits, '_', '.' or '-' (its bundle's "
                      "folder name), not 'ground' nor 'vehicles'", "rename the companion")


@settings
class Ground:
    """The ground PC: the swarm's router (`swarmctl router`) and the ground station."""

    address: str = setting(check=_address, doc="its address on the swarm network")
    router_port: int = setting(7447, ge=1, le=65535, doc="TCP port the router listens on")


@settings
class Companion:
    """One companion computer and the agents it runs (each flies the vehicle of its id)."""

    name: str = setting(check=_host_name, doc="its bundle's folder name")
    address: str = setting(check=_address, doc="its address on the swarm network")
    agents: tuple[int, ...] = setting(empty=False, lone=True, ge=1, le=255,
                                      doc="agent ids (1-based, as the formation's reference)")
    vehicle_address: str = setting("0.0.0.0", check=_address,
                                   doc="where its agents listen for their vehicles' MAVLink")
    autopilot_address: str | None = setting(None, check=_address,
                                            doc="the vehicles' address: the only sender an "
                                                "agent's link accepts; null: any sender")
    vehicle_urls: dict[str, str] = setting(factory=dict,
                                           doc="agent id -> MAVLink UDP URL instead of "
                                               "udpin:vehicle_address:PORT (its link then "
                                               "accepts any sender)")


@settings
class HostPorts:
    """The fixed ports of a deployment (agent i adds i to each base)."""

    mesh_base: int = setting(7450, ge=1, le=65000,
                             doc="agent i's Zenoh mesh listener: tcp/ADDRESS:mesh_base+i")
    vehicle_base: int = setting(14540, ge=1, le=65000,
                                doc="agent i's vehicle link listens on vehicle_base+i (UDP)")
    autopilot_base: int = setting(14580, ge=1, le=65000,
                                  doc="vehicle i sends from autopilot_base+i (UDP)")


@settings
class Emulator:
    """The emulator's host (tests, rehearsals): a `vehicles` bundle with its config."""

    address: str = setting(check=_address,
                           doc="where the emulated vehicles bind (each companion's "
                               "autopilot_address, when given, must be this)")


@settings
class Hosts:
    """The hosts of one deployment."""

    ground: Ground = setting(doc="the ground PC")
    companions: tuple[Companion, ...] = setting(empty=False, doc="the companion computers")
    ports: HostPorts = setting(factory=HostPorts, doc="fixed ports")
    emulator: Emulator | None = setting(None, doc="write a `vehicles` bundle for the emulator")
    source: str = internal("")

    def __post_init__(self) -> None:
        seen: dict[int, str] = {}
        names: set[str] = set()
        for k, c in enumerate(self.companions):
            if c.name in names:
                raise invalid(f"companions[{k}].name", f"duplicate companion {c.name!r}",
                              "give every companion its own name")
            names.add(c.name)
            for i in c.agents:
                if i in seen:
                    raise invalid(f"companions[{k}].agents", f"agent {i} is also on "
                                  f"{seen[i]!r}", "put each agent on one companion")
                seen[i] = c.name
            for key, url in c.vehicle_urls.items():
                if not key.isdigit() or int(key) not in c.agents:
                    raise invalid(f"companions[{k}].vehicle_urls.{key}",
                                  f"{key!r} is not one of this companion's agents "
                                  f"{list(c.agents)}", "key the URLs by agent id")
                if not url.startswith(("udpin:", "udpout:")):
                    raise invalid(f"companions[{k}].vehicle_urls.{key}",
                                  f"{url!r} is not a MAVLink UDP URL",
                                  "write udpin:HOST:PORT or udpout:HOST:PORT (a serial "
                                  "autopilot: bridge it to UDP with mavlink-router)")
            if (self.emulator is not None and c.autopilot_address is not None
                    and c.autopilot_address != self.emulator.address):
                raise invalid(f"companions[{k}].autopilot_address",
                              f"{c.autopilot_address} is not the emulator's address "
                              f"{self.emulator.address}", "make them the same, or drop "
                              "autopilot_address")

    def companion_of(self, agent: int) -> Companion:
        for c in self.companions:
            if agent in c.agents:
                return c
        raise KeyError(agent)

    def check_agents(self, n: int) -> None:
        """Every agent 1..n on exactly one companion (ConfigError naming the file and fix)."""
        placed = {i for c in self.companions for i in c.agents}
        extra = sorted(i for i in placed if i > n)
        if extra:
            raise ConfigError(self.source, "companions", f"agent(s) {extra} are not in the "
                              f"formation ({n} agents)", f"use ids 1..{n}")
        missing = sorted(set(range(1, n + 1)) - placed)
        if missing:
            raise ConfigError(self.source, "companions", f"agent(s) {missing} run nowhere",
                              "add them to a companion's agents")
        if max(self.ports.mesh_base, self.ports.vehicle_base, self.ports.autopilot_base) \
                + n > 65535:
            raise ConfigError(self.source, "ports", f"a base port + {n} is past 65535",
                              "lower the base ports")


def parse_hosts(data: Any, source: str = "<hosts>") -> Hosts:
    from dataclasses import replace

    return replace(load(Hosts, data, source, error=ConfigError), source=source)


def load_hosts(path: str | Path) -> Hosts:
    path = Path(path)
    return parse_hosts(read_yaml(path), str(path))
