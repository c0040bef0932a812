"""Fault soak (``swarmctl soak``): runs of a real swarm, one random single fault each, checked on
the emulator's ground truth, until the time is up.

Each round launches ``swarmctl run CONFIG --mode MODE`` in its own run directory, waits until
every vehicle is airborne, injects one fault drawn (seeded) from FAULTS, lets the swarm fly on for
a while, stops the run as a user would (SIGTERM to the launcher) and then checks: every vehicle
landed and disarmed (truth.csv), no process of the run left, and no record row lost (every
agent CSV only ever grew while the round was watched). It prints one line per round and a total.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil

from swarmctl.bus.codec import AgentState, encode
from swarmctl.runrecord import RunLayout, read_events, vehicles_left_flying

PY = sys.executable


@dataclass
class Round:
    fault: str
    run_dir: Path
    airborne_left: dict[int, str] = field(default_factory=dict)
    processes_left: list[int] = field(default_factory=list)
    rows_lost: int = 0
    error: str = ""


def _pids(run_dir: Path) -> dict[str, int]:
    return json.loads(RunLayout(run_dir).run_json.read_text()).get("pids", {})


def _control(run_dir: Path, line: str) -> None:
    ready = json.loads(RunLayout(run_dir).sim_ready.read_text())
    _, host, port = ready["control"].split(":")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(line.encode(), (host, int(port)))
        s.recv(4096)


def _as(info: dict, identity: str):
    """On a secured run (docs/security.md), a session holding ``identity``'s credential with a
    Zenoh id of its own: a buggy process of the swarm (an outsider's session is refused at open
    and its garbage never sent); None on an open bus."""
    import dataclasses

    from swarmctl.bus.security import SessionSecurity

    sec = info.get("security") or {}
    if not sec.get("enabled"):
        return None
    own = SessionSecurity.load(identity, Path(sec["dir"]) / "zenoh" / f"{identity}.json")
    return dataclasses.replace(own, credentials=dataclasses.replace(own.credentials, zid=None))


def _bus_put(run_dir: Path, key_of: Callable, payloads: list[bytes], identity: str) -> None:
    """Put ``payloads`` on ``key_of(keys)`` as ``identity`` (one that may publish there)."""
    from swarmctl.bus.config import BusConfig
    from swarmctl.bus.keys import SwarmKeys
    from swarmctl.bus.session import open_bus

    info = json.loads(RunLayout(run_dir).run_json.read_text())
    keys = SwarmKeys(info["swarm"])
    with open_bus(BusConfig(mode="client", connect=(info["hub"],)), what="the soak",
                  security=_as(info, identity)) as bus:
        for p in payloads:
            bus.put(key_of(keys), p)
            time.sleep(0.001)


def gcs_kill(run_dir: Path, rng: random.Random) -> None:
    os.kill(_pids(run_dir)["gcs"], signal.SIGKILL)


def gcs_stall(run_dir: Path, rng: random.Random) -> None:
    pid = _pids(run_dir)["gcs"]
    os.kill(pid, signal.SIGSTOP)
    time.sleep(5.0)
    os.kill(pid, signal.SIGCONT)


def agent_kill(run_dir: Path, rng: random.Random) -> None:
    n = len([k for k in _pids(run_dir) if k.startswith("agent-")])
    os.kill(_pids(run_dir)[f"agent-{rng.randint(1, n)}"], signal.SIGKILL)


def link_loss(run_dir: Path, rng: random.Random) -> None:
    sysid = rng.randint(1, len(json.loads(RunLayout(run_dir).run_json.read_text())["ports"]))
    _control(run_dir, f"kill {sysid}")
    time.sleep(10.0)
    _control(run_dir, f"revive {sysid}")


def launcher_kill(run_dir: Path, rng: random.Random) -> None:
    pass  # the round's runner kills the launcher itself (it holds its pid)


def garbage(run_dir: Path, rng: random.Random) -> None:
    junk = [rng.randbytes(rng.randint(1, 80)) for _ in range(2000)]
    n = min(8, json.loads(RunLayout(run_dir).run_json.read_text())["n"])
    for i in range(1, n + 1):  # agent state keys, each as its agent
        _bus_put(run_dir, lambda k, i=i: k.state(i), junk[i - 1::n], f"agent-{i}")
    _bus_put(run_dir, lambda k: k.mode, junk[:500], "gcs")


def future_state(run_dir: Path, rng: random.Random) -> None:
    st = AgentState(2, 2**32 - 1, time.time() + 1e6, (50.0, 50.0, 5.0), (0.0, 0.0, 0.0), 1)
    _bus_put(run_dir, lambda k: k.state(2), [encode(st)] * 20, "agent-2")


FAULTS: dict[str, Callable[[Path, random.Random], None]] = {
    "gcs-kill": gcs_kill, "gcs-stall": gcs_stall, "agent-kill": agent_kill,
    "link-loss": link_loss, "launcher-kill": launcher_kill, "garbage": garbage,
    "future-state": future_state,
}


def _csv_rows(run_dir: Path) -> dict[str, int]:
    out = {}
    for path in sorted(RunLayout(run_dir).agents.glob("agent-*.csv")):
        with open(path, "rb") as f:
            out[path.name] = sum(1 for _ in f)
    return out


def _wait(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.5)
    return False


def _airborne(run_dir: Path) -> bool:
    try:
        return any(e.get("phase") != "takeoff" for e in read_events(run_dir, "phase"))
    except Exception:
        return False


def run_round(config: Path, mode: str, fault: str, run_dir: Path, rng: random.Random,
              fly: float) -> Round:
    r = Round(fault, run_dir)
    log = open(run_dir.parent / f"{run_dir.name}.log", "w")
    launcher = subprocess.Popen([PY, "-m", "swarmctl", "run", str(config), "--mode", mode,
                                 "--duration", "600", "--run-dir", str(run_dir), "--no-plots"],
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    rows_seen: dict[str, int] = {}
    try:
        if not _wait(lambda: _airborne(run_dir), 150):
            r.error = "the swarm did not get airborne"
            return r
        time.sleep(3.0)
        rows_seen = _csv_rows(run_dir)
        if fault == "launcher-kill":
            os.kill(launcher.pid, signal.SIGKILL)
        else:
            FAULTS[fault](run_dir, rng)
            time.sleep(fly)
            for name, n in _csv_rows(run_dir).items():
                r.rows_lost += max(0, rows_seen.get(name, 0) - n)
            launcher.send_signal(signal.SIGTERM)
        launcher.wait(timeout=180)
    except Exception as exc:  # the round failed: say so, keep soaking
        r.error = f"{type(exc).__name__}: {exc}"
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        log.close()
    _wait(lambda: not _left(run_dir), 120)  # orphans land and leave by themselves
    r.processes_left = _left(run_dir)
    r.airborne_left = vehicles_left_flying(run_dir)
    for name, n in _csv_rows(run_dir).items():
        r.rows_lost += max(0, rows_seen.get(name, 0) - n)
    for pid in r.processes_left:
        try:
            os.killpg(pid, signal.SIGKILL)
        except OSError:
            pass
    return r


def _left(run_dir: Path) -> list[int]:
    try:
        pids = _pids(run_dir).values()
    except (OSError, json.JSONDecodeError):
        return []
    return [p for p in pids if psutil.pid_exists(p)
            and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]


def soak(config: Path, minutes: float, base: Path, seed: int = 1, mode: str = "form",
         faults: list[str] | None = None, fly: float = 12.0,
         say: Callable[[str], None] = print) -> list[Round]:
    """Rounds until `minutes` are up; returns them (see the module docstring)."""
    rng = random.Random(seed)
    names = faults or list(FAULTS)
    end = time.monotonic() + 60.0 * minutes
    rounds: list[Round] = []
    base.mkdir(parents=True, exist_ok=True)
    while time.monotonic() < end:
        fault = rng.choice(names)
        r = run_round(config, mode, fault, base / f"round-{len(rounds) + 1:02d}-{fault}", rng,
                      fly)
        rounds.append(r)
        say(f"round {len(rounds):2d} {fault:<13} airborne left {len(r.airborne_left)} "
            f"processes left {len(r.processes_left)} rows lost {r.rows_lost}"
            + (f"  ERROR {r.error}" if r.error else "")
            + (f"  {r.airborne_left}" if r.airborne_left else ""))
    say(f"soak: {len(rounds)} faults injected "
        f"({', '.join(f'{k} {sum(r.fault == k for r in rounds)}' for k in names)}); vehicles "
        f"left airborne {sum(len(r.airborne_left) for r in rounds)}, processes left "
        f"{sum(len(r.processes_left) for r in rounds)}, record rows lost "
        f"{sum(r.rows_lost for r in rounds)}, rounds with errors "
        f"{sum(bool(r.error) for r in rounds)}")
    return rounds
