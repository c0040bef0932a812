"""What an agent writes to its run directory: agent-<id>.log (events) and agent-<id>.csv (ticks)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from swarmctl.avoidance import HELD_NOTE

CSV_FIXED = ("t", "tick", "x", "y", "z", "vx_cmd", "vy_cmd", "vz_cmd", "mode_seq", "hold",
             "speed_clip", "fence_clip", "latency", "lateness", "published", "sent",
             "avoid", "avoid_infeasible", "nearest", "near_pub", "near_rx")
CLIPPING_NOTE = "per-agent clipping distorts the shape"
AVOID_NOTE = "collision avoidance changed the command (it distorts the shape)"


class EventLog:
    """agent-<id>.log: one line per event, flushed at once (a crash keeps what happened)."""

    def __init__(self, path: Path, agent_id: int) -> None:
        self._file = path.open("a", buffering=1)
        self._id = agent_id

    def __call__(self, text: str) -> None:
        now = time.time()  # one reading for both parts of the stamp
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now))
        self._file.write(f"{stamp}.{int(now % 1 * 1000):03d}Z agent {self._id}: {text}\n")

    def close(self) -> None:
        self._file.close()


class TickLog:
    """agent-<id>.csv: one row per flown tick (columns CSV_FIXED, then age_<j> per neighbour).

    Rows are kept as numbers and written in batches (``flush``, at every status and on close):
    in a crowded host every wake-up starts with cold caches, and formatting in a batch runs warm
    code instead of cold code every tick. Readers see each row within one status period, and a
    stop loses none (``close``).
    """

    def __init__(self, path: Path, neighbour_ids: tuple[int, ...]) -> None:
        """Appends to `path` (a restarted agent keeps its earlier rows; its log says where it
        restarted); the header goes in only when the file is new."""
        new = not path.is_file() or path.stat().st_size == 0
        self._file = path.open("a", buffering=1 << 16)
        if new:
            self._file.write(",".join(CSV_FIXED + tuple(f"age_{j}" for j in neighbour_ids))
                             + "\n")
        self._rows: list[tuple] = []
        # one tuple a tick: (t, k, own, v_cmd, mode seq, hold, speed clip, fence clip,
        # latency, lateness, published, sent, ages, avoid, avoid infeasible, nearest, proximity
        # states published and received so far)
        self.add = self._rows.append

    def flush(self) -> None:
        rows = self._rows[:]
        self._rows.clear()  # in place: `add` is this list's append
        self._file.write("".join(
            f"{t:.3f},{k},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{v[0]:.4f},{v[1]:.4f},{v[2]:.4f},"
            f"{seq},{hold:d},{sc:d},{fc:d},{lat:.6f},{late:.6f},{pub:.6f},{sent:.6f},"
            f"{av:d},{inf:d},{'' if near == math.inf else f'{near:.4f}'},{npub},{nrx},"
            + ",".join("" if a is None else f"{a:.4f}" for a in ages) + "\n"
            for t, k, p, v, seq, hold, sc, fc, lat, late, pub, sent, ages, av, inf, near,
            npub, nrx in rows))
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()


def percentile(values, q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1) + 0.5))]



class Throttled:
    """Log lines about a flood (bad payloads, dropped modes) at most once per `every` s per
    kind: the first one at once, then one summary line with the count, so garbage on the bus
    costs a counter increment, not a disk write."""

    def __init__(self, log, every: float = 5.0, clock=time.monotonic) -> None:
        self._log, self._every, self._clock = log, every, clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def __call__(self, kind: str, text: str) -> None:
        now = self._clock()
        if now - self._last.get(kind, float("-inf")) >= self._every:
            held = self._held.pop(kind, 0)
            more = f" (and {held} more like it in the last {self._every:g} s)" if held else ""
            self._last[kind] = now
            self._log(text + more)
        else:
            self._held[kind] = self._held.get(kind, 0) + 1

    def flush(self) -> None:
        """Say how many were held back since the last line (at exit)."""
        for kind, held in self._held.items():
            if held:
                self._log(f"{held} more {kind} messages since the last one logged")
        self._held.clear()


def process_age() -> float | None:
    """Seconds since this process started (from /proc; None elsewhere): start-up cost."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:.2f}"


def status_notes(ctl, phase, vehicle, stale_after: float) -> list[str]:
    """The human-readable part of an agent's status: clipping, a lost vehicle link, stale
    neighbours (`ctl` a swarmctl.agent.tick.Controller, `phase` the runtime's Phase)."""
    notes = []
    if ctl.speed_clips or ctl.fence_clips:
        notes.append(f"{CLIPPING_NOTE} (speed {ctl.speed_clips}, fence {ctl.fence_clips} "
                     "clipped ticks)")
    if ctl.avoid_ticks:
        notes.append(f"{AVOID_NOTE} ({ctl.avoid_ticks} ticks, {ctl.avoid_infeasible} boxed in)")
    if ctl.avoid is not None and ctl.avoid_stopped_for > ctl.avoid.report_after:
        notes.append(f"{HELD_NOTE} for {ctl.avoid_stopped_for:.0f} s (the formation wants "
                     "it closer than d_safe)")
    if phase.name in ("FLYING", "HOLD") and vehicle is not None and vehicle.heartbeat_age() > 3.0:
        notes.append(f"vehicle link lost ({vehicle.heartbeat_age():.0f} s without heartbeat)")
    if ctl.stale_now:
        notes.append(f"hold: neighbour(s) {list(ctl.stale_now)} stale > {stale_after:g} s")
    if ctl.gcs_lost:
        notes.append("no ground station heard: holding")
    return notes
