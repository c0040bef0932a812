"""The run directory: its layout, the GCS's recorder, and readers for every record of a run.

    runs/<UTC stamp>-<swarm>/             (or --run-dir DIR)
      run.json                 launcher: config, ports, pids, start/end, exits, outcome
      swarm.yaml, mission.yaml copies of the inputs
      design.json              the full design (swarmctl design --json)
      sim.json, sim-ready.json emulator config and its readiness report (E3, docs/emulator.md)
      truth.csv, setpoints.csv emulator ground truth and every setpoint it received
      agents/agent-<i>.json    settings of agent i (its row only; docs/agent.md)
      agents/agent-<i>.csv/.log the agent's per-tick records and events
      logs/<process>.log       stdout+stderr of every process
      gcs/events.jsonl         GCS events: mode, phase, refused, alive, gone, lost, stale, landed
      gcs/states.csv           every agent's latest bus state, sampled each GCS period
      gcs/status.csv           every AgentStatus received
      gcs/image.csv            the affine image fitted each GCS period: shape error, size,
                               principal scales s1..sm, degenerate, b, A (row by row)
      plots/*.png, summary.txt, summary.json   written by `swarmctl plot` / the demo
"""

from __future__ import annotations

import csv
import json
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarmctl.bus.codec import AgentState, AgentStatus
from swarmctl.errors import SwarmctlError


class RunDirError(SwarmctlError):
    """A run directory without the records asked for."""


@dataclass(frozen=True)
class RunLayout:
    root: Path

    @property
    def run_json(self) -> Path:
        return self.root / "run.json"

    @property
    def design(self) -> Path:
        return self.root / "design.json"

    @property
    def sim_config(self) -> Path:
        return self.root / "sim.json"

    @property
    def sim_ready(self) -> Path:
        return self.root / "sim-ready.json"

    @property
    def router_ready(self) -> Path:
        return self.root / "router-ready.json"

    @property
    def truth(self) -> Path:
        return self.root / "truth.csv"

    @property
    def setpoints(self) -> Path:
        return self.root / "setpoints.csv"

    @property
    def agents(self) -> Path:
        return self.root / "agents"

    def agent_settings(self, i: int) -> Path:
        return self.agents / f"agent-{i}.json"

    def agent_csv(self, i: int) -> Path:
        return self.agents / f"agent-{i}.csv"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def gcs(self) -> Path:
        return self.root / "gcs"

    @property
    def events(self) -> Path:
        return self.gcs / "events.jsonl"

    @property
    def states(self) -> Path:
        return self.gcs / "states.csv"

    @property
    def status(self) -> Path:
        return self.gcs / "status.csv"

    @property
    def image(self) -> Path:
        return self.gcs / "image.csv"

    @property
    def gcs_ready(self) -> Path:
        return self.gcs / "gcs-ready.json"

    @property
    def plots(self) -> Path:
        return self.root / "plots"


def new_run_dir(base: Path, name: str) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    path = base / f"{stamp}-{name}"
    k = 1
    while path.exists():
        k += 1
        path = base / f"{stamp}-{name}-{k}"
    return path


STATE_COLUMNS = ["t", "id", "t_state", "x", "y", "z", "vx", "vy", "vz", "flags"]
STATUS_COLUMNS = ["t_rx", "id", "seq", "t", "phase", "mode_seq", "ticks", "speed_clips",
                  "fence_clips", "stale_ticks", "dropped", "overruns", "latency_last",
                  "latency_max", "stale", "note", "avoid_ticks", "nearest",
                  # what the agent's vehicle link refused so far (bus/codec.py LINK_DROP_KINDS)
                  "link_spoofed", "link_unsigned", "link_badsig", "link_foreign", "link_bad"]


def image_columns(m: int) -> list[str]:
    """gcs/image.csv's columns for an m-dimensional formation."""
    return (["t", "shape_error", "size"] + [f"s{k + 1}" for k in range(m)] + ["degenerate"]
            + [f"b{k + 1}" for k in range(m)]
            + [f"A{a + 1}{b + 1}" for a in range(m) for b in range(m)])


class RunRecorder:
    """Append-only GCS records; thread-safe (bus callbacks write statuses and events). A
    restarted GCS appends to the same files (its `gcs-restart` event marks where)."""

    def __init__(self, root: Path) -> None:
        self.layout = RunLayout(Path(root))
        self.layout.gcs.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        restarted = self.has_events(root)
        self._events = open(self.layout.events, "a", buffering=1)
        self._states, self._sw = _append_csv(self.layout.states, STATE_COLUMNS)
        self._status, self._tw = _append_csv(self.layout.status, STATUS_COLUMNS)
        self._image = self._iw = None  # opened with the first image (its dimension)
        self._closed = False
        if restarted:
            self.event("gcs-restart", reason="a ground station ran in this run directory before")
        self._last_flush = time.monotonic()

    @staticmethod
    def has_events(root: Path) -> bool:
        """Whether a ground station already recorded events in the run directory `root`."""
        path = RunLayout(Path(root)).events
        return path.is_file() and path.stat().st_size > 0

    def event(self, kind: str, **fields: Any) -> None:
        rec = {"t": time.time(), "kind": kind, **fields}
        with self._lock:
            if not self._closed:
                self._events.write(json.dumps(rec, default=_jsonable) + "\n")

    def states(self, t: float, states: Sequence[AgentState]) -> None:
        with self._lock:
            if self._closed:
                return
            for s in states:
                self._sw.writerow([f"{t:.4f}", s.id, f"{s.t:.4f}",
                                   *(f"{v:.4f}" for v in s.position),
                                   *(f"{v:.4f}" for v in s.velocity), s.flags])
            self._maybe_flush()

    def image(self, t: float, shape_err: float | None, size: float | None, img: Any) -> None:
        """One fitted image (swarmctl.formation.shape.AffineImage) of the GCS period at t."""
        with self._lock:
            if self._closed:
                return
            if self._image is None:
                self._image, self._iw = _append_csv(self.layout.image,
                                                    image_columns(len(img.b)))
            num = lambda x: "" if x is None else f"{x:.6g}"
            self._iw.writerow([f"{t:.4f}", num(shape_err), num(size),
                               *(f"{v:.5g}" for v in img.scales), int(img.degenerate),
                               *(f"{v:.5g}" for v in img.b),
                               *(f"{v:.5g}" for v in np.asarray(img.A).ravel())])

    def status(self, s: AgentStatus) -> None:
        with self._lock:
            if self._closed:
                return
            self._tw.writerow([f"{time.time():.4f}", s.id, s.seq, f"{s.t:.4f}", s.phase.name,
                               s.mode_seq, s.ticks, s.speed_clips, s.fence_clips, s.stale_ticks,
                               s.dropped, s.overruns, f"{s.latency_last:.6f}",
                               f"{s.latency_max:.6f}", " ".join(map(str, s.stale)), s.note,
                               s.avoid_ticks, "" if s.nearest == float("inf") else
                               f"{s.nearest:.4f}", *s.link_drops])

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush > 1.0:
            self._states.flush()
            self._status.flush()
            if self._image is not None:
                self._image.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for f in (self._events, self._states, self._status, self._image):
                if f is not None:
                    f.flush()
                    f.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, frozenset | set | tuple):
        return list(value)
    return str(value)


# ---------------------------------------------------------------------------- readers
def read_events(root: Path, kind: str | None = None) -> list[dict[str, Any]]:
    path = RunLayout(Path(root)).events
    if not path.is_file():
        raise RunDirError(f"{path}: no GCS events; is {root} a run directory of `swarmctl run`?")
    out = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a crash
            if not isinstance(rec.get("t"), int | float):
                continue
            if kind is None or rec.get("kind") == kind:
                out.append(rec)
    return out


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A numeric CSV with a header -> {column: array}; non-numeric columns stay strings."""
    if not Path(path).is_file():
        raise RunDirError(f"{path}: not found; the process that writes it did not run or crashed "
                          "early (see logs/)")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise RunDirError(f"{path}: empty")
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out: dict[str, np.ndarray] = {}
    for k, name in enumerate(header):
        col = [r[k] for r in body]
        try:
            out[name] = np.array([float(v) if v != "" else np.nan for v in col], dtype=float)
        except ValueError:
            out[name] = np.array(col, dtype=object)
    return out


@dataclass(frozen=True)
class Tracks:
    """Positions/velocities of every agent on one time grid: times (T,), pos/vel (T, n, 3)."""

    times: np.ndarray
    ids: tuple[int, ...]
    positions: np.ndarray
    velocities: np.ndarray


def tracks_from_columns(cols: dict[str, np.ndarray], t: str, aid: str,
                        pos: Iterable[str], vel: Iterable[str]) -> Tracks:
    """Long-format rows (one per agent and sample) -> Tracks on the union time grid of agent 1,
    each agent interpolated onto it (their samples are not simultaneous)."""
    ids = tuple(sorted({int(v) for v in cols[aid]}))
    pos, vel = list(pos), list(vel)
    per = {}
    for i in ids:
        sel = cols[aid] == i
        order = np.argsort(cols[t][sel])
        per[i] = (cols[t][sel][order], np.stack([cols[c][sel][order] for c in pos], axis=1),
                  np.stack([cols[c][sel][order] for c in vel], axis=1))
    start = max(per[i][0][0] for i in ids)
    end = min(per[i][0][-1] for i in ids)
    grid = per[ids[0]][0]
    grid = grid[(grid >= start) & (grid <= end)]
    P = np.stack([np.stack([np.interp(grid, per[i][0], per[i][1][:, k]) for k in range(3)], 1)
                  for i in ids], axis=1)
    V = np.stack([np.stack([np.interp(grid, per[i][0], per[i][2][:, k]) for k in range(3)], 1)
                  for i in ids], axis=1)
    return Tracks(grid, ids, P, V)


def read_gcs_states(root: Path) -> Tracks:
    cols = read_csv(RunLayout(Path(root)).states)
    return tracks_from_columns(cols, "t", "id", ("x", "y", "z"), ("vx", "vy", "vz"))


def read_run_json(root: Path) -> dict[str, Any]:
    path = RunLayout(Path(root)).run_json
    if not path.is_file():
        raise RunDirError(f"{path}: not found; give a run directory written by `swarmctl run`")
    return json.loads(path.read_text())


def _append_csv(path: Path, columns: Sequence[str]):
    """Open a CSV record for appending; the header goes in only when the file is new."""
    new = not path.is_file() or path.stat().st_size == 0
    f = open(path, "a", newline="")
    w = csv.writer(f)
    if new:
        w.writerow(columns)
    return f, w


def update_run_json(root: Path, **fields: Any) -> dict[str, Any]:
    """Merge `fields` into <root>/run.json (written whole, through a temporary file, so a
    reader never sees half of it); returns the result."""
    path = RunLayout(Path(root)).run_json
    try:
        old = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, json.JSONDecodeError):
        old = {}
    old.update(fields)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(old, indent=1, default=_jsonable) + "\n")
    tmp.replace(path)
    return old


ON_GROUND = "1"  # MAV_LANDED_STATE_ON_GROUND in truth.csv's landed_state column


def final_vehicle_states(root: Path, tail_bytes: int = 1 << 20) -> dict[int, dict[str, str]]:
    """The newest truth.csv row of each vehicle (the emulator's ground truth at its exit)."""
    path = RunLayout(Path(root)).truth
    try:
        with open(path, "rb") as f:
            header = f.readline().decode().strip().split(",")
            size = f.seek(0, 2)
            f.seek(max(len(header), size - tail_bytes))
            lines = f.read().decode(errors="replace").splitlines()[1:]
    except OSError:
        return {}
    out: dict[int, dict[str, str]] = {}
    for line in lines:
        row = dict(zip(header, line.split(","), strict=False))
        if row.get("sysid", "").isdigit():
            out[int(row["sysid"])] = row
    return out


def separation_summary(root: Path) -> dict[str, Any] | None:
    """The emulator's separation monitor for the run (<run>/separation.json, rewritten every
    second and at its exit): warn_distance, collision_distance, on_collision, min_distance (m,
    null before two vehicles flew), min_time (s since the emulator started), min_pair (sysids),
    near_misses, collisions, open_encounters, current_min, crashed. None when there is none."""
    try:
        data = json.loads((Path(root) / "separation.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def vehicles_left_flying(root: Path) -> dict[int, str]:
    """Vehicles whose final ground truth is not 'landed and disarmed': id -> what they were."""
    left = {}
    for sysid, row in sorted(final_vehicle_states(root).items()):
        if row.get("armed") not in ("0", "False") or row.get("landed_state") != ON_GROUND:
            left[sysid] = (f"{row.get('mode', '?')}, armed {row.get('armed')}, "
                           f"{float(row.get('up') or 'nan'):.1f} m up")
    return left
