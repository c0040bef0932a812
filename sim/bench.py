"""`swarmctl bench sim`: how many vehicles one emulator process sustains in real time on one core.

For each N the emulator runs as a child process pinned to one CPU with default telemetry rates
(LOCAL_POSITION_NED 50 Hz on the offboard link, see sim/telemetry.py) plus a GCS link; this
process (pinned to another CPU where there is one) binds every client port and counts the frames
that arrive. Printed per N: the emulator's CPU % of one core, the achieved LOCAL_POSITION_NED rate
per vehicle (sent, received mean and the slowest vehicle), frames and datagrams/s received,
ticks/s (of 100) and simulated seconds per wall second, and where the emulator's time goes (from
its `stats` control command).

`--separation` measures instead, in-process, what the separation monitor costs inside
Emulator.physics_tick with every vehicle airborne (a 3 m grid drifting at 1 m/s), per tick, next
to the integration itself; `--signing` what MAVLink 2 signing costs per frame (verifying one
received, signing the telemetry batch, signing a reply).
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LPN_ID = 32


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", default="10,100,500,1000,2000",
                        help="comma-separated fleet sizes (default 10,100,500,1000,2000)")
    parser.add_argument("--seconds", type=float, default=8.0, help="measurement window per N")
    parser.add_argument("--warmup", type=float, default=2.0, help="seconds before measuring")
    parser.add_argument("--cpu", type=int, default=0, help="core the emulator is pinned to")
    parser.add_argument("--separation", action="store_true",
                        help="measure the separation monitor in the physics tick (in-process)")
    parser.add_argument("--signing", action="store_true",
                        help="measure MAVLink 2 signing per frame (in-process)")
    parser.add_argument("--ticks", type=int, default=1000,
                        help="physics ticks per N for --separation")


def _bind_block(n: int) -> tuple[int, list[socket.socket]]:
    """n consecutive free UDP ports base+1..base+n, bound here (the clients' side)."""
    for base in range(30000, 60000 - n, 997):
        socks = []
        try:
            for i in range(1, n + 1):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.setblocking(False)
            return base, socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {n} free UDP ports")


def _control(address: str, command: str) -> dict:
    from sim.testing import control

    return control(address, command, timeout=30.0)  # a starved emulator answers late


def measure(n: int, seconds: float, warmup: float, cpu: int) -> dict:
    import psutil

    from sim.testing import read_ready

    base, socks = _bind_block(n)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    run_dir = tempfile.mkdtemp(prefix=f"sim-bench-{n}-")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim", "-n", str(n), "--base-port", str(base), "--local-base", "0",
         "--gcs-local-base", "0", "--gcs-port", str(gcs.getsockname()[1]), "--run-dir", run_dir],
        stdout=subprocess.PIPE, stderr=open(Path(run_dir) / "stderr.txt", "w"), text=True,
        start_new_session=True)
    try:
        try:
            info = read_ready(proc, timeout=60)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}{(Path(run_dir) / 'stderr.txt').read_text()}") from None
        ps = psutil.Process(proc.pid)
        try:
            ps.cpu_affinity([cpu])
            if len(os.sched_getaffinity(0)) > 1:
                others = [c for c in os.sched_getaffinity(0) if c != cpu]
                os.sched_setaffinity(0, others[:1])
        except (AttributeError, OSError, psutil.Error):
            pass
        sel = selectors.DefaultSelector()
        for k, s in enumerate(socks):
            sel.register(s, selectors.EVENT_READ, k)
        sel.register(gcs, selectors.EVENT_READ, -1)
        lpn = [0] * n
        frames = 0
        gcs_frames = 0
        datagrams = 0
        counting = False
        t_start = time.monotonic()
        t_measure = t_start + warmup
        t_end = t_measure + seconds
        cpu0 = stats0 = None
        while True:
            now = time.monotonic()
            if not counting and now >= t_measure:
                counting = True
                cpu0 = ps.cpu_times()
                stats0 = _control(info["control"], "stats")
                lpn = [0] * n
                frames = gcs_frames = datagrams = 0
                t0 = time.monotonic()
            if now >= t_end:
                break
            for key, _ in sel.select(0.05):
                s, k = key.fileobj, key.data
                while True:
                    try:
                        data = s.recv(2048)
                    except BlockingIOError:
                        break
                    # a datagram may bundle several frames: walk their headers
                    at, size = 0, len(data)
                    while at + 12 <= size and data[at] == 0xFD:
                        if k < 0:
                            gcs_frames += 1
                        else:
                            frames += 1
                            if data[at + 7] == LPN_ID and not data[at + 8]:
                                lpn[k] += 1
                        at += data[at + 1] + 12
                    datagrams += 1
        elapsed = time.monotonic() - t0
        cpu1 = ps.cpu_times()
        stats1 = _control(info["control"], "stats")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        for s in [*socks, gcs]:
            s.close()
        shutil.rmtree(run_dir, ignore_errors=True)
    busy = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
    secs = {k: stats1["seconds"][k] - stats0["seconds"][k] for k in stats1["seconds"]}
    sim_time = stats1["sim_time"] - stats0["sim_time"]
    ticks = stats1["ticks"] - stats0["ticks"]
    rates = sorted(c / elapsed for c in lpn)
    sent = (stats1["sent"]["LOCAL_POSITION_NED"][0] - stats0["sent"]["LOCAL_POSITION_NED"][0])
    return {"n": n, "cpu_percent": 100.0 * busy / elapsed, "lpn_mean": sum(rates) / n,
            "lpn_sent": sent / elapsed / n, "datagrams_per_s": datagrams / elapsed,
            "lpn_min": rates[0], "offboard_fps": frames / elapsed, "gcs_fps": gcs_frames / elapsed,
            "ticks_per_s": ticks / elapsed, "sim_speed": sim_time / elapsed,
            "tick_rate": stats1["tick_rate"],
            "share": {k: 100.0 * v / elapsed for k, v in secs.items()}}


def _emulator(n: int, run_dir: str, **data):
    from sim.config import build
    from sim.server import Emulator

    cfg = build({"vehicles": n, "gcs_port": 0, "local_base": 0, "gcs_local_base": 0,
                 "base_port": 20000, "truth_rate": 0, **data})
    e = Emulator(cfg, Path(run_dir))
    now = time.monotonic()
    e.dt, e.last_step, e.next_tick = 1.0 / cfg.tick_rate, now, now
    return e


def separation_cost(n: int, ticks: int) -> dict:
    """CPU per physics tick of the monitor (the process time of each call inside the tick) and
    of the rest of the tick (the integration), all n vehicles airborne on a 3 m grid at 10 m,
    flying north-east at 1 m/s with +-0.1 m/s each of its own (a formation on the move)."""
    import numpy as np

    from sim.physics import VEL

    with tempfile.TemporaryDirectory() as d:
        e = _emulator(n, d)
        spent = [0.0]
        monitor = e._separation

        def timed(now: float) -> None:
            t0 = time.process_time()
            monitor(now)
            spent[0] += time.process_time() - t0

        e._separation = timed
        f = e.fleet
        side = int(np.ceil(np.sqrt(n)))
        k = np.arange(n)
        f.pos[:] = np.stack([3.0 * (k % side), 3.0 * (k // side), np.full(n, 10.0)], axis=1)
        f.landed[:] = False
        f.armed[:] = True
        jitter = np.random.default_rng(1).uniform(-0.1, 0.1, (n, 3)) * (1, 1, 0)
        f.v_sp[:] = np.array([0.7, 0.7, 0.0]) + jitter
        f.ctrl[:] = VEL
        f.vel[:] = f.v_sp
        now = time.monotonic()
        e.last_step = now
        cpu0 = time.process_time()
        for _ in range(ticks):
            now += e.dt
            e.physics_tick(now)
        cpu = time.process_time() - cpu0
        summary = e.separation_summary()
        e.records.close()
    return {"n": n, "separation_us": 1e6 * spent[0] / ticks,
            "integration_us": 1e6 * (cpu - spent[0]) / ticks,
            "min_distance": summary["min_distance"], "near_misses": summary["near_misses"]}


def signing_cost(n: int = 100, rounds: int = 200) -> dict:
    """µs per frame: verifying a received signed frame (the gate), the telemetry batch signed
    vs not (per frame), a pymavlink reply signed vs not."""
    import numpy as np
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from sim.signing import VehicleSigning, signing_timestamp
    from sim.telemetry import BY_ID

    key = bytes(range(32))
    m = mav.MAVLink(None, srcSystem=255, srcComponent=191)
    m.signing.secret_key, m.signing.sign_outgoing = key, True
    m.signing.timestamp = signing_timestamp(time.time())
    frames = [bytes(m.set_position_target_local_ned_encode(0, 1, 1, 1, 3527, 0, 0, 0, 1, 0, 0,
                                                           0, 0, 0, 0, 0).pack(m))
              for _ in range(rounds * 10)]
    v = VehicleSigning(key)
    t0 = time.perf_counter()
    for frame in frames:
        v.check(frame)
    verify = (time.perf_counter() - t0) / len(frames)
    out = {"verify_us": 1e6 * verify}
    with tempfile.TemporaryDirectory() as d:
        e = _emulator(n, d)
        idx = np.arange(n)
        lpn = BY_ID[32]
        for label in ("unsigned", "signed"):
            if label == "signed":
                for vehicle in e.vehicles:
                    vehicle.signing = VehicleSigning(key)
                e.signed[:] = True
            t0 = time.perf_counter()
            for _ in range(rounds):
                e._pack_stream(0, lpn, idx, 0)
            out[f"batch_{label}_us"] = 1e6 * (time.perf_counter() - t0) / (rounds * n)
            ack = mav.MAVLink_command_ack_message(400, 0, 0, 0, 255, 191)
            t0 = time.perf_counter()
            for _ in range(rounds * 10):
                e._pack(0, 0, ack)
            out[f"reply_{label}_us"] = 1e6 * (time.perf_counter() - t0) / (rounds * 10)
        e.records.close()
    return out


def run_separation(sizes: list[int], ticks: int) -> int:
    print(f"separation monitor inside Emulator.physics_tick, every vehicle airborne (3 m grid "
          f"flying at 1 m/s), warn 1 m; CPU per tick, {ticks} ticks per N (shared machine: "
          "noisy)")
    print(f"{'N':>5} {'monitor us/tick':>16} {'integration us/tick':>20} {'% of a 100 Hz tick':>19}"
          f" {'min sep m':>10}")
    for n in sizes:
        r = separation_cost(n, ticks)
        print(f"{n:>5} {r['separation_us']:>16.0f} {r['integration_us']:>20.0f} "
              f"{r['separation_us'] / 100:>19.1f} {r['min_distance']:>10.2f}", flush=True)
    return 0


def run_signing() -> int:
    r = signing_cost()
    print("MAVLink 2 signing per frame (in-process, shared machine: noisy)")
    print(f"  verify a received signed frame (gate): {r['verify_us']:.1f} us")
    print(f"  telemetry batch, LOCAL_POSITION_NED x 100 vehicles: unsigned "
          f"{r['batch_unsigned_us']:.1f} us/frame, signed {r['batch_signed_us']:.1f} us/frame "
          f"(+{r['batch_signed_us'] - r['batch_unsigned_us']:.1f})")
    print(f"  a reply through pymavlink: unsigned {r['reply_unsigned_us']:.1f} us, signed "
          f"{r['reply_signed_us']:.1f} us (+{r['reply_signed_us'] - r['reply_unsigned_us']:.1f})")
    return 0


def run(args: argparse.Namespace) -> int:
    sizes = [int(x) for x in str(args.vehicles).split(",") if x]
    if args.separation or args.signing:
        if args.separation:
            run_separation(sizes, args.ticks)
        if args.signing:
            run_signing()
        return 0
    print(f"sim bench: {os.cpu_count()} CPUs (shared machine: numbers are noisy); emulator "
          f"pinned to CPU {args.cpu}; default rates (LOCAL_POSITION_NED 50 Hz offboard + GCS link)")
    print(f"{'N':>5} {'CPU%':>6} {'LPN Hz sent':>11} {'recv mean':>9} {'recv min':>8} "
          f"{'offboard f/s':>12} {'datagr/s':>8} "
          f"{'gcs f/s':>8} {'ticks/s':>7} {'sim/wall':>8}  time split (% of wall: "
          "telemetry[send] recv physics autopilot truth idle)")
    results = []
    for n in sizes:
        try:
            r = measure(n, args.seconds, args.warmup, args.cpu)
        except (RuntimeError, OSError) as exc:
            print(f"{n:>5} not measured: {exc}", flush=True)
            continue
        results.append(r)
        s = r["share"]
        print(f"{n:>5} {r['cpu_percent']:>6.1f} {r['lpn_sent']:>11.1f} {r['lpn_mean']:>9.1f} "
              f"{r['lpn_min']:>8.1f} "
              f"{r['offboard_fps']:>12.0f} {r['datagrams_per_s']:>8.0f} {r['gcs_fps']:>8.0f} "
              f"{r['ticks_per_s']:>7.1f} {r['sim_speed']:>8.2f}  "
              f"{s['telemetry']:.0f}[{s['send']:.0f}] {s['receive']:.0f} {s['physics']:.0f} "
              f"{s['autopilot']:.0f} {s['truth']:.0f} {s['idle']:.0f}", flush=True)
    ok = [r["n"] for r in results if r["lpn_min"] >= 45.0 and r["cpu_percent"] < 95]
    bad = [r for r in results if r["n"] not in ok]
    if ok:
        print(f"real time (every vehicle >= 45 Hz LOCAL_POSITION_NED, CPU < 95 %) up to N = "
              f"{max(ok)}")
    if bad:
        r = bad[0]
        top = max(("telemetry", "receive", "physics", "autopilot", "truth"),
                  key=lambda k: r["share"][k])
        print(f"saturates at N = {r['n']}: CPU {r['cpu_percent']:.0f} %, slowest vehicle "
              f"{r['lpn_min']:.1f} Hz; the biggest share is {top} "
              f"({r['share'][top]:.0f} % of wall, of which sendto {r['share']['send']:.0f} %)")
    if not results:
        return 1
    big = max(results, key=lambda r: r["n"])
    frames = big["offboard_fps"] + big["gcs_fps"]
    cpu_s = big["cpu_percent"] / 100.0
    if frames and cpu_s and big["n"] >= 100:
        us = 1e6 * cpu_s / frames
        from sim.telemetry import STREAMS

        per_vehicle = sum(st.offboard_hz + st.gcs_hz for st in STREAMS)
        print(f"cost at N = {big['n']}: {us:.1f} us of CPU per frame sent (pack + sendto + loop), "
              f"so one uncontended core carries ~{1e6 / us / per_vehicle:.0f} vehicles at the "
              f"default {per_vehicle:.0f} frames/s per vehicle; beyond that sendto (one syscall "
              "per datagram) is the limit")
    Path(tempfile.gettempdir(), "sim-bench.json").write_text(json.dumps(results, indent=1))
    return 0
