"""Helpers to start an emulator and talk to it with bounded waits (tests, benchmarks, launchers)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path


def write_config(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data))
    return path


def read_ready(proc: subprocess.Popen, timeout: float = 30.0) -> dict:
    """Read stdout until the `SIM READY {json}` line (RuntimeError with the output otherwise)."""
    deadline = time.monotonic() + timeout
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            time.sleep(0.05)
            continue
        if line.startswith("SIM READY "):
            return json.loads(line[len("SIM READY "):])
        lines.append(line)
    raise RuntimeError(f"emulator not ready (rc={proc.poll()}): {''.join(lines)}")


def emulator_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sim", *args]


def control(address: str, command: str, timeout: float = 5.0) -> dict:
    """Send one control-channel command (address 'udp:127.0.0.1:PORT'); return the JSON reply."""
    import socket

    host, port = address.removeprefix("udp:").rsplit(":", 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.sendto(command.encode(), (host, int(port)))
        data, _ = s.recvfrom(65535)
    return json.loads(data)


def read_truth(run_dir: Path) -> list[dict[str, str]]:
    """The rows of a run's truth.csv (one dict per row, values as written)."""
    import csv

    with open(Path(run_dir) / "truth.csv", newline="") as f:
        return list(csv.DictReader(f))
