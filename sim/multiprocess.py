"""One vehicle per process: a supervisor that runs `python -m sim --only SYSID` per vehicle.

The supervisor validates the whole layout once, writes it fully resolved to
<run-dir>/sim-config.json, starts one child per vehicle (each in <run-dir>/vehicle-<sysid>/),
merges their ready lines into one `SIM READY` line / sim-ready.json with its own control channel
(kill/revive/status are forwarded to the child), and on SIGTERM stops the children and merges
their truth.csv, setpoints.csv and events.csv into the run directory, sorted by time.
"""

from __future__ import annotations

import csv
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from sim.config import SimConfig, to_dict
from sim.errors import SimError
from sim.testing import control as ask
from sim.testing import read_ready


class Supervisor:
    def __init__(self, cfg: SimConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.children: dict[int, subprocess.Popen] = {}
        self.ready: dict[int, dict] = {}
        self.stopping = False

    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        resolved = self.run_dir / "sim-config.json"
        layout = to_dict(self.cfg)
        # every child keeps its parameters where a one-process run would
        layout["state_dir"] = str(Path(self.cfg.state_dir or self.run_dir / "sim-state").resolve())
        resolved.write_text(json.dumps(layout, indent=1))
        for v in self.cfg.vehicles:
            sub = self.run_dir / f"vehicle-{v.sysid}"
            self.children[v.sysid] = subprocess.Popen(
                [sys.executable, "-m", "sim", "--config", str(resolved), "--only", str(v.sysid),
                 "--run-dir", str(sub)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for sysid, child in self.children.items():
            try:
                self.ready[sysid] = read_ready(child, timeout=60)
            except RuntimeError:
                err = child.stderr.read() if child.poll() is not None else ""
                self.stop_children()
                raise SimError(f"vehicle {sysid} process failed to start: "
                               f"{err.strip() or 'no ready line'}") from None
        self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.control.bind(("127.0.0.1", self.cfg.control_port))

    def announce(self, out=None) -> None:
        out = out or sys.stdout
        first = next(iter(self.ready.values()))
        info = {**first, "pid": os.getpid(), "run_dir": str(self.run_dir),
                "control": f"udp:127.0.0.1:{self.control.getsockname()[1]}",
                "processes": {str(s): r["pid"] for s, r in self.ready.items()},
                "vehicles": [v for r in self.ready.values() for v in r["vehicles"]]}
        (self.run_dir / "sim-ready.json").write_text(json.dumps(info, indent=2) + "\n")
        out.write(f"SIM READY {json.dumps(info)}\n")
        out.flush()

    def run(self, duration: float | None) -> None:
        signal.signal(signal.SIGTERM, lambda *a: setattr(self, "stopping", True))
        signal.signal(signal.SIGINT, lambda *a: setattr(self, "stopping", True))
        sel = selectors.DefaultSelector()
        sel.register(self.control, selectors.EVENT_READ)
        end = time.monotonic() + duration if duration else float("inf")
        while not self.stopping and time.monotonic() < end:
            for _ in sel.select(0.2):
                data, addr = self.control.recvfrom(4096)
                self.control.sendto(json.dumps(self.forward(data.decode(errors="replace")))
                                    .encode(), addr)
            for sysid, child in self.children.items():
                if child.poll() is not None:
                    print(f"sim: vehicle {sysid} process exited ({child.returncode})",
                          file=sys.stderr)
                    self.stopping = True
        sel.close()

    def forward(self, line: str) -> dict:
        words = line.split()
        if len(words) == 2 and words[0] in ("kill", "revive") and words[1].isdigit():
            ready = self.ready.get(int(words[1]))
            if ready is None:
                return {"ok": False, "error": f"no vehicle with sysid {words[1]}"}
            return ask(ready["control"], line)
        if words[:1] == ["status"]:
            return {"ok": True, "vehicles": [ask(r["control"], "status")["vehicles"][0]
                                             for r in self.ready.values()]}
        if words[:1] == ["stop"]:
            self.stopping = True
            return {"ok": True}
        return {"ok": False, "error": f"unknown command {line!r}; use kill/revive SYSID, "
                                      "status or stop"}

    def stop_children(self) -> None:
        for child in self.children.values():
            if child.poll() is None:
                child.terminate()
        for child in self.children.values():
            try:
                child.wait(timeout=15)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()

    def close(self) -> None:
        self.stop_children()
        self.control.close()
        for name in ("truth", "setpoints", "events"):
            rows, header = [], None
            for sysid in self.children:
                path = self.run_dir / f"vehicle-{sysid}" / f"{name}.csv"
                if not path.exists():
                    continue
                with open(path, newline="") as f:
                    reader = csv.reader(f)
                    header = next(reader, None) or header
                    rows.extend(reader)
            if header:
                rows.sort(key=lambda r: float(r[0]))
                with open(self.run_dir / f"{name}.csv", "w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(header)
                    w.writerows(rows)
