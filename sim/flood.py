"""Flood benchmark: a datagram flood on one vehicle's port must cost only that vehicle.

`python -m sim.flood [--vehicles 4] [--rate 10000] [--seconds 5]` starts an emulator with N
vehicles (default telemetry rates, offboard links only), binds every client port here and counts
what arrives, then floods vehicle 1's port from a separate sender process, first with random
bytes, then with valid COMMAND_LONGs (DO_SET_MODE to the current mode, which every vehicle
answers with an ACK), each phase `--seconds` long at `--rate` datagrams/s from one address, all
on 127.0.0.1. It prints, per phase and vehicle, the telemetry received against the quiet
baseline (LOCAL_POSITION_NED by the vehicle's own clock, all frames by arrival), the physics
(skipped steps, late ticks, the longest tick gap), what vehicle 1's socket read and dropped,
the emulator's CPU and memory, and whether vehicle 1 still answers its own client during the
flood. run() returns the figures (the e2e test
asserts its bounds on them).

`python -m sim.flood send --port P --rate R --seconds S --kind random|command` is the sender.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LPN_ID, ACK_ID = 32, 77


# -- the sender ------------------------------------------------------------------------------
def lower_priority() -> None:
    """Run below the emulator: niceness 10 and, since niceness ranks threads only inside one
    session's autogroup, the autogroup's too (best effort; needs its own session)."""
    os.nice(10)
    try:
        Path("/proc/self/autogroup").write_text("10")
    except OSError:
        pass


def payloads(kind: str, sysid: int, count: int = 512) -> list[bytes]:
    rng = random.Random(1)
    if kind == "random":
        return [bytes(rng.getrandbits(8) for _ in range(rng.randint(8, 280)))
                for _ in range(count)]
    from pymavlink.dialects.v20 import ardupilotmega as mav

    enc = mav.MAVLink(None, 200, 1)
    out = []
    for k in range(count):
        enc.seq = k % 256
        # DO_SET_MODE to the current mode: accepted, changes nothing, answered every time
        out.append(enc.command_long_encode(sysid, 1, 176, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc))
    return out


def send(port: int, rate: float, seconds: float, kind: str, sysid: int = 1) -> dict:
    """Send `rate` datagrams/s for `seconds` from one socket; returns what was sent."""
    data = payloads(kind, sysid)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    target = ("127.0.0.1", port)
    sent = errors = 0
    print("go", flush=True)  # the measurement starts when the flood does
    t0 = time.monotonic()
    end = t0 + seconds
    k = 0
    while True:
        now = time.monotonic()
        if now >= end:
            break
        due = int((now - t0) * rate)
        for _ in range(min(due - sent - errors, 200)):  # never more than 200 in one burst
            try:
                sock.sendto(data[k % len(data)], target)
                sent += 1
            except OSError:  # a full send buffer (or an ICMP): the datagram is lost
                errors += 1
            k += 1
        try:
            while True:
                sock.recv(65535)  # drain the ACKs so they never pile up here
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            pass
        time.sleep(0.001)
    elapsed = time.monotonic() - t0
    sock.close()
    return {"sent": sent, "send_errors": errors, "seconds": elapsed, "rate": sent / elapsed}


# -- the measurement -------------------------------------------------------------------------
def _control(address: str, command: str) -> dict:
    from sim.testing import control

    return control(address, command, timeout=10.0)


class Counter:
    """Counts frames per vehicle (all, LOCAL_POSITION_NED, COMMAND_ACK) on the client ports."""

    def __init__(self, socks: list[socket.socket]) -> None:
        self.sel = selectors.DefaultSelector()
        for k, s in enumerate(socks):
            self.sel.register(s, selectors.EVENT_READ, k)
        self.n = len(socks)
        self.reset()

    def reset(self) -> None:
        self.frames = [0] * self.n
        self.stamps: list[list[int]] = [[] for _ in range(self.n)]
        self.acks = [0] * self.n
        self.t0 = time.monotonic()

    def pump(self, until: float, each=None) -> None:
        while True:
            now = time.monotonic()
            if now >= until:
                return
            for key, _ in self.sel.select(min(0.05, until - now)):
                s, k = key.fileobj, key.data
                while True:
                    try:
                        data = s.recv(4096)
                    except (BlockingIOError, InterruptedError):
                        break
                    at = 0
                    while at + 12 <= len(data) and data[at] == 0xFD:
                        mid = data[at + 7] | data[at + 8] << 8
                        self.frames[k] += 1
                        if mid == LPN_ID:
                            self.stamps[k].append(int.from_bytes(data[at + 10:at + 14],
                                                                 "little"))
                        self.acks[k] += mid == ACK_ID
                        at += data[at + 1] + 12 + (13 if data[at + 2] & 1 else 0)
            if each is not None:
                each()

    def rates(self) -> dict:
        """Frames/s by arrival; LOCAL_POSITION_NED/s by the vehicle's own clock (its
        time_boot_ms stamps), which a backlog in a buffer cannot inflate or deflate."""
        dt = time.monotonic() - self.t0
        lpn = []
        for st in self.stamps:
            span = (max(st) - min(st)) / 1000 if len(st) > 1 else 0.0
            lpn.append((len(st) - 1) / span if span > 0 else 0.0)
        return {"frames": [c / dt for c in self.frames], "lpn": lpn,
                "acks": list(self.acks), "seconds": dt}


def _bind_clients(n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.setblocking(False)
        socks.append(s)
    return socks


def run(vehicles: int = 4, rate: float = 10000.0, seconds: float = 5.0,
        baseline: float = 3.0, kinds: tuple[str, ...] = ("random", "command")) -> dict:
    """Run the phases; returns {"baseline": ..., kind: {...}, ...} (see the module doc)."""
    import psutil

    from sim.testing import read_ready, write_config

    socks = _bind_clients(vehicles)
    run_dir = Path(tempfile.mkdtemp(prefix="sim-flood-"))
    cfg = write_config(run_dir / "sim.json", {
        "vehicles": [{"ports": {"client": s.getsockname()[1]}} for s in socks],
        "local_base": 0, "gcs_port": 0, "truth_rate": 20})
    proc = subprocess.Popen([sys.executable, "-m", "sim", "--config", str(cfg), "--run-dir",
                             str(run_dir / "run")], stdout=subprocess.PIPE,
                            stderr=open(run_dir / "stderr.txt", "w"), text=True,
                            start_new_session=True)
    senders: list[subprocess.Popen] = []
    try:
        info = read_ready(proc, timeout=60)
        ps = psutil.Process(proc.pid)
        port = info["vehicles"][0]["vehicle_port"]
        counter = Counter(socks)
        counter.pump(time.monotonic() + 1.0)          # warm-up: the first streams settle
        # vehicle 1's own client asks something once a second: does it still get answers?
        from pymavlink.dialects.v20 import ardupilotmega as mav

        enc = mav.MAVLink(None, 255, 190)
        own = socks[0]
        ask_state = {"next": 0.0}

        def ask() -> None:
            now = time.monotonic()
            if now >= ask_state["next"]:
                ask_state["next"] = now + 1.0
                own.sendto(enc.command_long_encode(1, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc),
                           ("127.0.0.1", port))

        def phase(name: str, length: float, kind: str | None) -> dict:
            sender = None
            if kind is not None:
                # the sender stands in for another host: on this one it must not take the
                # emulator's CPU, only its socket's attention (a lower priority, own session)
                sender = subprocess.Popen(
                    [sys.executable, "-m", "sim.flood", "send", "--port", str(port), "--rate",
                     str(rate), "--seconds", str(length + 0.5), "--kind", kind],
                    stdout=subprocess.PIPE, text=True, start_new_session=True,
                    preexec_fn=lower_priority)
                senders.append(sender)
                counter.pump(time.monotonic() + 0.1)
                if sender.stdout.readline().strip() != "go":
                    raise RuntimeError("the flood sender did not start")
                counter.pump(time.monotonic() + 0.2)  # the kernel buffer fills
            _control(info["control"], "stats")        # resets the longest tick gap
            s0 = _control(info["control"], "stats")
            v0 = _control(info["control"], "status 1")["vehicles"][0]["rx"]
            cpu0, rss0, w0 = ps.cpu_times(), ps.memory_info().rss, time.monotonic()
            counter.reset()
            counter.pump(time.monotonic() + length - 0.3, ask)
            got = counter.rates()
            cpu1, w1 = ps.cpu_times(), time.monotonic()
            s1 = _control(info["control"], "stats")
            v1 = _control(info["control"], "status 1")["vehicles"][0]["rx"]
            sent = {}
            if sender is not None:
                out, _ = sender.communicate(timeout=30)
                sent = json.loads(out.strip().splitlines()[-1])
            busy = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
            return {"name": name, "lpn": got["lpn"], "frames": got["frames"],
                    "acks_to_own_client": got["acks"][0], "sent": sent,
                    "skipped_steps": s1["skipped_steps"] - s0["skipped_steps"],
                    "late_ticks": s1["late_ticks"] - s0["late_ticks"],
                    "ticks_per_s": (s1["ticks"] - s0["ticks"]) / (w1 - w0),
                    "ticks": s1["ticks"] - s0["ticks"],
                    "max_tick_gap": s1["max_tick_gap"],
                    "vehicle1_rx": {k: v1[k] - v0[k] for k in v1},
                    "cpu_percent": 100.0 * busy / (w1 - w0),
                    "sys_percent": 100.0 * (cpu1.system - cpu0.system) / (w1 - w0),
                    "rss_growth_mb": (ps.memory_info().rss - rss0) / 2**20,
                    "delay_queue": s1["delay_queue"], "errors": s1["errors"]}

        result = {"vehicles": vehicles, "rate": rate, "seconds": seconds,
                  "baseline": phase("baseline", baseline, None)}
        for kind in kinds:
            result[kind] = phase(kind, seconds, kind)
            counter.pump(time.monotonic() + 2.0)      # let the kernel buffer drain
        result["after"] = phase("after", baseline, None)
        result["rss_mb"] = ps.memory_info().rss / 2**20
        return result
    finally:
        for s in senders:
            if s.poll() is None:
                s.kill()
                s.wait()
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for s in socks:
            s.close()
        shutil.rmtree(run_dir, ignore_errors=True)


def report(r: dict, out=None) -> None:
    out = out or sys.stdout
    base = r["baseline"]
    n = r["vehicles"]
    cpu = os.cpu_count()
    print(f"sim flood: {n} vehicles, {r['rate']:.0f} datagrams/s for {r['seconds']:g} s on "
          f"vehicle 1's port, {cpu} CPUs (shared machine, load average "
          f"{os.getloadavg()[0]:.1f})", file=out)
    print(f"{'phase':<9} {'sent/s':>7} {'LPN Hz v1':>9} {'v2..N min':>9} {'(% base)':>8} "
          f"{'frames/s v1':>11} {'v2..N min':>9} {'skipped':>7} {'late':>5} {'gap ms':>6} "
          f"{'read':>6} {'malf':>6} {'overbud':>7} {'kdrop':>6} {'acks':>4} {'CPU%':>5} "
          f"{'(sys)':>5} {'dRSS MB':>7} {'ticks/s':>7}", file=out)
    for key in ("baseline", *[k for k in ("random", "command") if k in r], "after"):
        p = r[key]
        others = range(1, n)
        lpn_min = min(p["lpn"][k] for k in others) if n > 1 else float("nan")
        pct = min(100 * p["lpn"][k] / base["lpn"][k] for k in others) if n > 1 else 0
        fr1 = p["frames"][0]
        fr_min = min(p["frames"][k] for k in others) if n > 1 else 0
        rx = p["vehicle1_rx"]
        print(f"{key:<9} {p['sent'].get('rate', 0):>7.0f} {p['lpn'][0]:>9.1f} {lpn_min:>9.1f} "
              f"{pct:>7.1f}% {fr1:>11.1f} {fr_min:>9.1f} {p['skipped_steps']:>7} "
              f"{p['late_ticks']:>5} {1000 * p['max_tick_gap']:>6.1f} {rx['datagrams']:>6} "
              f"{rx['malformed']:>6} {rx['over_budget']:>7} {rx['kernel_drops']:>6} "
              f"{p['acks_to_own_client']:>4} {p['cpu_percent']:>5.1f} {p['sys_percent']:>5.1f} "
              f"{p['rss_growth_mb']:>7.1f} {p['ticks_per_s']:>7.1f}", file=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.flood", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd")
    s = sub.add_parser("send", help="the flood sender")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--rate", type=float, default=10000.0)
    s.add_argument("--seconds", type=float, default=5.0)
    s.add_argument("--kind", choices=["random", "command"], default="random")
    parser.add_argument("--vehicles", type=int, default=4)
    parser.add_argument("--rate", type=float, default=10000.0)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args(argv)
    if args.cmd == "send":
        print(json.dumps(send(args.port, args.rate, args.seconds, args.kind)), flush=True)
        return 0
    result = run(args.vehicles, args.rate, args.seconds)
    report(result)
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
