"""Linux network namespaces as hosts, built without privileges (tests only).

One anchor process (`unshare --user --map-root-user --net`) owns a user namespace and the
network namespace that holds the bridges (the "switches"); each host is a process in a network
namespace of its own inside it (`unshare --net`), linked to a bridge by a veth pair. Commands
run in a host through `nsenter --user --net --preserve-credentials`: the test's user owns the
user namespace, so it may enter it, and processes keep its uid (files they write are the
test's). Every process started here is a child of the test and is stopped by `close()`.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field

NSENTER = ["nsenter", "--user", "--net", "--preserve-credentials", "-t"]


class NamespaceRefused(RuntimeError):
    """This machine does not let an unprivileged user build namespaces (the reason says why)."""


def _net_ns(pid: int) -> str:
    return os.readlink(f"/proc/{pid}/ns/net")


def _spawn_holder(prefix: list[str]) -> subprocess.Popen:
    """A process that only holds a namespace, once its namespace exists."""
    p = subprocess.Popen([*prefix, "sleep", "infinity"], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if p.poll() is not None:
            raise NamespaceRefused(p.stderr.read().decode(errors="replace").strip()
                                   or f"exit {p.returncode}")
        try:
            if _net_ns(p.pid) != _net_ns(os.getpid()) and \
                    os.readlink(f"/proc/{p.pid}/exe").endswith("sleep"):
                return p
        except OSError:
            pass
        time.sleep(0.01)
    p.kill()
    p.wait()
    raise NamespaceRefused("the namespace holder did not start within 5 s")


@dataclass
class Network:
    """Bridges in the anchor namespace and hosts linked to them."""

    anchor: subprocess.Popen | None = None
    hosts: dict[str, subprocess.Popen] = field(default_factory=dict)
    links: dict[tuple[str, str], str] = field(default_factory=dict)  # (host, bridge) -> ifname
    procs: list[subprocess.Popen] = field(default_factory=list)

    @classmethod
    def create(cls) -> Network:
        """Raises NamespaceRefused (with the system's reason) where namespaces are refused."""
        for tool in ("unshare", "nsenter", "ip"):
            if shutil.which(tool) is None:
                raise NamespaceRefused(f"{tool} is not installed")
        net = cls()
        net.anchor = _spawn_holder(["unshare", "--user", "--map-root-user", "--net"])
        try:
            net.ip_anchor("link", "set", "lo", "up")
        except NamespaceRefused:
            net.close()
            raise
        return net

    # -- running commands
    def _run(self, prefix: list[str], *argv: str) -> str:
        r = subprocess.run([*prefix, *argv], capture_output=True, text=True, timeout=10)
        if r.returncode != 0:
            raise NamespaceRefused(f"{' '.join(argv)}: {r.stderr.strip() or r.returncode}")
        return r.stdout

    def in_anchor(self) -> list[str]:
        return [*NSENTER, str(self.anchor.pid)]

    def in_host(self, name: str) -> list[str]:
        return [*NSENTER, str(self.hosts[name].pid)]

    def ip_anchor(self, *args: str) -> str:
        return self._run(self.in_anchor(), "ip", *args)

    def ip(self, host: str, *args: str) -> str:
        return self._run(self.in_host(host), "ip", *args)

    # -- building
    def bridge(self, name: str) -> None:
        self.ip_anchor("link", "add", name, "type", "bridge")
        self.ip_anchor("link", "set", name, "up")

    def host(self, name: str) -> None:
        self.hosts[name] = _spawn_holder([*self.in_anchor(), "unshare", "--net"])
        self.ip(name, "link", "set", "lo", "up")

    def link(self, host: str, bridge: str, ifname: str, address: str) -> None:
        """Link `host` to `bridge` as `ifname` with `address` (CIDR, e.g. 10.0.0.1/24)."""
        peer = f"{ifname}-{bridge}"
        self.ip_anchor("link", "add", ifname, "type", "veth", "peer", "name", peer)
        self.ip_anchor("link", "set", ifname, "netns", str(self.hosts[host].pid))
        self.ip_anchor("link", "set", peer, "master", bridge, "up")
        self.ip(host, "addr", "add", address, "dev", ifname)
        self.ip(host, "link", "set", ifname, "up")
        self.links[(host, bridge)] = ifname

    def set_link(self, host: str, bridge: str, up: bool) -> None:
        """Cut (or restore) `host`'s link to `bridge`, as `ip link set IF down` on the host."""
        self.ip(host, "link", "set", self.links[(host, bridge)], "up" if up else "down")

    # -- processes
    def start(self, host: str, argv: list[str], **kwargs) -> subprocess.Popen:
        """A process in `host` (its own session: stopped with its children by `stop`)."""
        p = subprocess.Popen([*self.in_host(host), *argv], start_new_session=True, **kwargs)
        self.procs.append(p)
        return p

    @staticmethod
    def stop(p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        """Signal `p`'s process group, wait, then kill what is left of it."""
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        finally:
            try:
                os.killpg(p.pid, signal.SIGKILL)  # stragglers of the group, e.g. children
            except ProcessLookupError:
                pass
        return p.wait(timeout=10)

    def close(self) -> None:
        for p in reversed(self.procs):
            self.stop(p, signal.SIGKILL, timeout=5)
        for h in [*self.hosts.values(), self.anchor]:
            if h is not None and h.poll() is None:
                h.kill()
                h.wait(timeout=5)
