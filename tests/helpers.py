"""Test helpers shared by every layer: free loopback ports and process clean-up."""

from __future__ import annotations

import os
import socket
import subprocess
import sys


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that is free right now for UDP (default) or TCP."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


class ProcessGroup:
    """Processes started by one test; every one is stopped when the test ends."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []
        self.grace: dict[int, float] = {}  # pid -> seconds from SIGTERM to SIGKILL

    def start(self, args: list[str], stop_grace: float | None = None,
              **kwargs) -> subprocess.Popen:
        """Start a process in its own session; `stop_grace` bounds its SIGTERM-to-SIGKILL
        time at teardown (a process that ignores SIGTERM, such as MAVProxy, then costs
        seconds, not stop_all's whole timeout)."""
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.STDOUT)
        kwargs.setdefault("text", True)
        proc = subprocess.Popen(args, start_new_session=True, **kwargs)
        self.procs.append(proc)
        if stop_grace is not None:
            self.grace[proc.pid] = stop_grace
        return proc

    def swarmctl(self, *args: str, **kwargs) -> subprocess.Popen:
        return self.start([sys.executable, "-m", "swarmctl", *args], **kwargs)

    def stop_all(self, timeout: float = 60.0) -> None:
        """SIGTERM each group, SIGKILL what is left after `timeout` s (a launcher asked to stop
        lands its swarm first: give it the landing time)."""
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, 15)
                except ProcessLookupError:
                    pass
        for proc in self.procs:
            try:
                proc.wait(timeout=self.grace.get(proc.pid, timeout))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, 9)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5)
