"""Shared pieces of the agent end-to-end tests (no tests here): a hand-made square design, the
emulator and the agent processes, and a Zenoh hub session owned by the test.

The square p* = (-1,-1), (1,-1), (1,1), (-1,1), complete graph: sides w = 1, diagonals w = -1,
L = v v^T with v = (1,-1,1,-1): PSD, rank n - m - 1 = 1, ker L = span[p*, 1] (universally rigid).
mu^c_i is the minimum-norm solution of sum_j mu_ij z*_ij = T_c p*_i + t_c (exact: 3 neighbours).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from swarmctl.agent.settings import AgentSettings, Geofence
from swarmctl.bus.config import BusConfig
from swarmctl.bus.session import connect
from swarmctl.control import AgentRow
from swarmctl.formation.row import basis_names
from swarmctl.link.config import VehicleConfig
from tests.helpers import ProcessGroup, free_tcp_port, free_udp_port

SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
SQUARE_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (1, 3)]
SQUARE_W = [1.0, 1.0, 1.0, 1.0, -1.0, -1.0]


def basis_fields(m: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(T_c, t_c) of the complete basis, in basis_names order."""
    out = []
    for a in range(m):
        t = np.zeros(m)
        t[a] = 1.0
        out.append((np.zeros((m, m)), t))
    for a in range(m):
        for b in range(m):
            T = np.zeros((m, m))
            T[a, b] = 1.0
            out.append((T, np.zeros(m)))
    return out


def design_rows(ref: np.ndarray, edges, weights, k=None) -> list[dict]:
    """Rows in the docs/design-json.md format for a reference and a stress (test-side math)."""
    n, m = ref.shape
    k = np.ones(n) if k is None else np.asarray(k)
    nbrs: dict[int, list[tuple[int, float]]] = {i: [] for i in range(n)}
    for (i, j), w in zip(edges, weights, strict=True):
        nbrs[i].append((j, w))
        nbrs[j].append((i, w))
    c = ref - ref.mean(axis=0)
    rows = []
    for i in range(n):
        js = [j for j, _ in nbrs[i]]
        Z = np.array([c[i] - c[j] for j in js]).T  # m x deg
        mu = {}
        for name, (T, t) in zip(basis_names(m), basis_fields(m), strict=True):
            mu[name] = (np.linalg.pinv(Z) @ (T @ c[i] + t)).tolist()
        rows.append({"id": i + 1, "k": float(k[i]), "neighbours": [j + 1 for j in js],
                     "weights": [w for _, w in nbrs[i]], "mu": mu})
    return rows


def matrices(rows: list[dict], m: int):
    """Whole-swarm L (with K) and L_mu per basis motion, from rows (for the matrix-form check)."""
    n = len(rows)
    KL = np.zeros((n, n))
    Lmu = {c: np.zeros((n, n)) for c in basis_names(m)}
    for r in rows:
        i = r["id"] - 1
        for j, w in zip(r["neighbours"], r["weights"], strict=True):
            KL[i, i] += r["k"] * w
            KL[i, j - 1] -= r["k"] * w
        for c, mus in r["mu"].items():
            for j, mu in zip(r["neighbours"], mus, strict=True):
                Lmu[c][i, i] += mu
                Lmu[c][i, j - 1] -= mu
    return KL, Lmu


def shape_error(positions: np.ndarray, ref: np.ndarray) -> float:
    """Distance of positions (n x m) to the affine images of ref, relative to formation size."""
    n = len(ref)
    A = np.hstack([ref, np.ones((n, 1))])
    coef, *_ = np.linalg.lstsq(A, positions, rcond=None)
    resid = positions - A @ coef
    size = np.sqrt(((positions - positions.mean(axis=0)) ** 2).sum(axis=1).mean())
    return float(np.sqrt((resid**2).sum(axis=1).mean()) / max(size, 1e-9))


class Hub:
    """The test's own Zenoh peer: the hub the agents connect to (plays a minimal GCS)."""

    def __init__(self, port: int | None = None, router: bool = False) -> None:
        self.port = port or free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config = BusConfig(mode="router" if router else "peer", listen=(self.endpoint,))
        self.bus = connect(self.config, what="the test hub")

    def close(self) -> None:
        self.bus.close()


def start_emulator(processes: ProcessGroup, run_dir: Path, homes: list[tuple[float, float]],
                   flavour: str = "ardupilot", extra: list[str] | None = None):
    """Start `python -m sim` with one client port per vehicle; returns (proc, ready info)."""
    ports = [free_udp_port() for _ in homes]
    cfg = {"flavour": flavour, "gcs_port": 0, "local_base": 0, "gcs_local_base": 0,
           "vehicles": [{"sysid": i + 1, "home": {"east": e, "north": n, "up": 0.0},
                         "ports": {"client": ports[i]}} for i, (e, n) in enumerate(homes)]}
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "sim.json"
    path.write_text(json.dumps(cfg))
    import sys

    proc = processes.start([sys.executable, "-m", "sim", "--config", str(path), "--run-dir",
                            str(run_dir / "sim"), *(extra or [])])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("SIM READY "):
            return proc, json.loads(line[len("SIM READY "):])
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"emulator did not get ready: {proc.stdout.read() if proc.stdout else ''}")


def settings_for(row: dict, url: str, hub: Hub, run_dir: Path, **kw) -> AgentSettings:
    m = len(basis_names(2)) == len(row["mu"]) and 2 or 3
    values = dict(
        swarm=kw.pop("swarm", "e2e"), row=AgentRow.from_dict(row, m), h=kw.pop("h", 1.0),
        dimension=m, control_period=kw.pop("control_period", 0.05),
        vehicle=VehicleConfig(url=url, sysid=row["id"], heartbeat_timeout=30.0,
                              command_timeout=kw.pop("command_timeout", 2.0)),
        bus=BusConfig(mode="peer", connect=(hub.endpoint,), connect_timeout=10.0),
        stale_after=kw.pop("stale_after", 0.5), max_speed=kw.pop("max_speed", 3.0),
        altitude=kw.pop("altitude", 3.0), geofence=kw.pop("geofence", Geofence(radius=100.0)),
        run_dir=str(run_dir), neighbour_wait=kw.pop("neighbour_wait", 30.0),
        takeoff_timeout=30.0, land_timeout=30.0, status_period=0.25,
    )
    values.update(kw)
    return AgentSettings(**values)


def start_agent(processes: ProcessGroup, settings: AgentSettings, run_dir: Path):
    path = run_dir / f"agent-{settings.id}.json"
    settings.write(path)
    return processes.swarmctl("agent", str(path))


def read_csv(path: Path) -> list[dict[str, str]]:
    lines = path.read_text().splitlines()
    head = lines[0].split(",")
    return [dict(zip(head, line.split(","), strict=False)) for line in lines[1:] if line]


def wait_for(predicate, timeout: float, what: str, step: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
