"""`swarmctl status [--watch]`: a table of the running swarm — agents alive, phase, position,
speed, clips and collision-avoidance interventions, the nearest vehicle each senses, stale
links — plus the GCS's mode, mission phase, shape error, the image's principal scales (and
whether it is degenerate), the pose controller's deviation and the smallest separation the
agents sense."""

from __future__ import annotations

import argparse
import math
import threading
import time

from swarmctl.avoidance import HELD_NOTE
from swarmctl.commands._target import add_target_options, open_client


def configure(parser: argparse.ArgumentParser) -> None:
    add_target_options(parser)
    parser.add_argument("--watch", action="store_true", help="refresh every second until Ctrl-C")
    parser.add_argument("--listen", type=float, default=1.2,
                        help="seconds to listen for agent states before the first table")


class _Collector:
    def __init__(self, client) -> None:
        from swarmctl.bus.codec import DecodeError, decode_state, decode_status

        self.states: dict[int, object] = {}
        self.status: dict[int, object] = {}
        self.dropped = 0  # malformed payloads, and any about another agent than its key's
        self.lock = threading.Lock()
        keys = client.keys

        def on_state(key: str, payload: bytes) -> None:
            try:
                s = decode_state(payload)
            except DecodeError:
                s = None
            with self.lock:
                if s is None or keys.agent_of(key) != s.id:
                    self.dropped += 1
                else:
                    self.states[s.id] = s

        def on_status(key: str, payload: bytes) -> None:
            try:
                s = decode_status(payload)
            except DecodeError:
                s = None
            with self.lock:
                if s is None or keys.agent_of(key) != s.id:
                    self.dropped += 1
                else:
                    self.status[s.id] = s

        client.bus.subscribe(client.keys.all_poses, on_state)
        client.bus.subscribe(client.keys.all_status, on_status)


def table(summary: dict | None, states: dict, status: dict, now: float,
          dropped: int = 0) -> str:
    lines = []
    if summary:
        err, size = summary.get("shape_error"), summary.get("size")
        lines.append(
            f"swarm {summary['swarm']}: phase {summary['phase']}, mode {summary['mode']} "
            f"(seq {summary['mode_seq']}, {summary['command']}), alive {summary['alive']}/"
            f"{summary['expected']}, airborne {summary['airborne']}, shape error "
            f"{'-' if err is None else f'{err:.4f}'}, size "
            f"{'-' if size is None else f'{size:.2f} m'}"
            + (f", LOST {summary['lost']}" if summary.get("lost") else ""))
        extra = []
        if summary.get("scales"):
            extra.append("scales " + "/".join(f"{x:.2f}" for x in summary["scales"])
                         + (" DEGENERATE" if summary.get("degenerate") else ""))
        if summary.get("nearest") is not None:
            extra.append(f"nearest pair {summary['nearest']:.2f} m")
        pose = summary.get("pose")
        if pose:
            extra.append(f"pose off by {pose['centre_m']:.2f} m, {pose['angle_deg']:.1f} deg, "
                         f"shape {pose['shape']:.3f}" + (" (reached)" if pose["done"] else ""))
        if extra:
            lines.append("  " + ", ".join(extra))
    else:
        lines.append("ground station: no answer")
    lines.append(f"{'id':>3} {'phase':<18} {'x':>8} {'y':>8} {'z':>6} {'speed':>6} {'age':>5} "
                 f"{'clips':>11} {'avoid':>6} {'near':>6} {'link':>6} {'stale':<10} latency")
    clipped = False
    refused: dict[int, dict[str, int]] = {}
    for i in sorted(set(states) | set(status)):
        s, st = states.get(i), status.get(i)
        pos = s.position if s else (math.nan,) * 3
        speed = math.hypot(*s.velocity) if s else math.nan
        age = now - s.t if s else math.nan
        clips = f"{st.speed_clips}/{st.fence_clips}" if st else "-"
        clipped |= bool(st and (st.speed_clips or st.fence_clips))
        stale = ",".join(map(str, st.stale)) if st and st.stale else ""
        lat = f"{st.latency_last * 1e3:.2f} ms" if st else "-"
        avoid = str(st.avoid_ticks) if st else "-"
        near = f"{st.nearest:.2f}" if st and math.isfinite(st.nearest) else "-"
        link = str(sum(st.link_drops)) if st else "-"
        if st and st.link_drop_counts:
            refused[i] = st.link_drop_counts
        lines.append(f"{i:>3} {st.phase.name if st else '?':<18} {pos[0]:8.2f} {pos[1]:8.2f} "
                     f"{pos[2]:6.2f} {speed:6.2f} {age:5.2f} {clips:>11} {avoid:>6} {near:>6} "
                     f"{link:>6} {stale:<10} {lat}")
    if clipped:
        lines.append("note: clips (speed/fence) are per-agent and distort the shape; lower kappa")
    held = sorted(i for i, st in status.items() if HELD_NOTE in st.note)
    if held:
        lines.append(f"note: collision avoidance holds agent(s) {held} still: the formation "
                     "wants its vehicles closer than d_safe; change the mode or scale up")
    for i, kinds in refused.items():
        lines.append(f"note: agent {i}'s vehicle link refused " + ", ".join(
            f"{n} {k}" for k, n in kinds.items()) + " (spoofed: another endpoint; unsigned / "
            "badsig: MAVLink signing; foreign: another system id; bad: not MAVLink)")
    if dropped:
        lines.append(f"note: {dropped} payload(s) dropped: malformed, or about another agent "
                     "than their key's")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    client = open_client(args)
    col = _Collector(client)
    try:
        time.sleep(args.listen)
        while True:
            summary = client.ping()
            with col.lock:
                text = table(summary, dict(col.states), dict(col.status), time.time(),
                             col.dropped)
            if args.watch:
                print("\x1b[2J\x1b[H", end="")
            print(text, flush=True)
            if not args.watch:
                return 0 if summary else 1
            time.sleep(1.0)
    except KeyboardInterrupt:
        return 0
    finally:
        client.close()
