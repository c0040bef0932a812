"""`swarmctl bench swarm [--sizes 8,20,50,100] [--rate 50] [--hold 15] [--security on|off|both]
[--avoid on|off|both] [--pod K]`: whole-swarm benchmark.

Per size N: a real run (emulator + GCS + N agent processes on this host, Zenoh on loopback,
MAVLink over UDP) flies the `form` mode for `--hold` seconds after take-off, then lands. Printed:

  start-up      s from launch to the last agent's liveliness token / to all N airborne
  latency       neighbour state received -> setpoint sent (agent CSV `latency`), p50 / p99, ms
  e2e           newest neighbour state published -> setpoint sent (joins the agents' CSVs:
                adds the bus transit and any wait for the agent to be scheduled), p50 / p99, ms
  old%          ticks that decided with some neighbour's state from an earlier tick
  jitter        tick start - tick time (agent CSV `lateness`), p50 / p99, ms; achieved rate
  cpu / rss     per agent process (mean over agents, sampled during the hold), % of one core, MB
  sim, gcs, rtr CPU of the emulator, the ground station and the swarm's router, %
  bus msgs/s    states published (N x achieved rate) and delivered to subscribers (sum of
                neighbour counts x rate; the GCS listens to the low-rate poses only)
  shape error   truth at the end of the hold (distance to S, relative)
  cpu/tick      agent CPU per flown tick, all threads (main + Zenoh's; thread CPU from
                /proc/<pid>/task/*/schedstat, read every second of the steady flight) and the
                main thread's; the capacity it implies: usable cores / cpu per tick,
                agent-ticks/s (the load needs N x rate); also in reference workloads
  pod           agents per process (`--pod K`, `swarmctl run --pod`): 1 = one process per
                agent (the default); with pods, cpu and MB per agent are a pod's divided by its
                members, the main thread is the pod's shared loop, and a wake-up to the tick is
                shared by the members
  host          the CPU model, usable cores and a fixed reference workload's time
                (swarmctl/bench/host.py), printed first and kept in --out: runs on different
                days compare through ratios to it
  sec           the bus's security (`--security`): on = `swarmctl run`'s default (per-run
                credentials, access policy at the router and the agents), off = an open bus;
                `both` flies every size twice, on then off, to state what security costs
  avoid         collision avoidance (`--avoid`): on = `swarmctl run`'s default (the CBF filter
                and the proximity subscription by spatial cell), off = `safety: {avoid: false}`
                (no proximity keys at all); `both` flies every size twice, on then off. Per
                agent, the proximity keys' states published and received per second
                (near pub/rx: the subscription's traffic; its CPU is the agents' cpu% on minus
                off), the share of ticks the filter changed (filt%) and the smallest
                separation between airborne vehicles on truth during the hold (min sep)

Formations: N = 8 is the paper's (configs/paper8.yaml), others configs/bench/swarm_n<N>.yaml
(sparse: Delaunay edges, ~5.5 neighbours; shipped for 50 and 100), configs/bench/rand_n<N>.yaml
when shipped, else a seeded generic formation (points jittered on a grid, neighbours = the 10
nearest) written as a formation file; all designed by the formation engine (once per N).
Bus: the launcher's neighbour mesh (`--bus peer`, default: one link per formation edge, the GCS
a router for itself and tools) or router + clients (`--bus client`: every state goes through
the GCS, 25-30 % of a core at 100 x 20 Hz, measured).
h is the design's, capped at 1.5 / lambda_max(KL) so the fastest off-shape mode stays damped
with the vehicles' 0.3 s lag. The machine is shared: numbers are indicative, rerun to compare.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from swarmctl.bench.host import calibration, capacity, cpu_between, thread_cpu, usable_cores
from swarmctl.formation.document import Design

ROOT = Path(__file__).resolve().parents[2]
AGENT_PROCESSES = ("agent-", "pod-")  # the launcher's names of agent processes


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default="8,20,50,100", help="comma-separated swarm sizes")
    parser.add_argument("--rate", type=float, default=50.0, help="control rate, Hz")
    parser.add_argument("--rate-100", type=float, default=20.0,
                        help="control rate for N >= 100 (the target is 20 Hz); 0 = --rate")
    parser.add_argument("--hold", type=float, default=15.0, help="seconds of steady flight")
    parser.add_argument("--keep", action="store_true", help="keep the run directories")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--bus", choices=("auto", "peer", "client"), default="auto",
                        help="bus topology: neighbour mesh of peers (auto), or the GCS as "
                             "router and agents as clients")
    parser.add_argument("--realtime", choices=("auto", "on", "off"), default="auto",
                        help="agents' real-time scheduling (as `swarmctl run --realtime`)")
    parser.add_argument("--security", choices=("on", "off", "both"), default="on",
                        help="the bus's authentication and access control (on: the launcher's "
                             "default; both: each size on, then off)")
    parser.add_argument("--avoid", choices=("on", "off", "both"), default="on",
                        help="collision avoidance on the agents (on: `swarmctl run`'s "
                             "default; both: each size on, then off, to state its cost)")
    parser.add_argument("--pod", type=int, default=1, metavar="K",
                        help="agents per process (`swarmctl run --pod`): 1 = one process per "
                             "agent, the default; K > 1 = pods sharing one control loop")
    parser.add_argument("--formation", action="append", default=[], metavar="FILE",
                        help="formation file to fly for the size equal to its agent count "
                             "(repeatable), instead of the default one for that size")


def generic_formation(n: int, seed: int, path: Path) -> Path:
    """A seeded generic 2D formation file: jittered grid points, edges to the 10 nearest."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    pts = np.array([(i % side, i // side) for i in range(n)], float)
    pts += rng.uniform(-0.3, 0.3, pts.shape)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    edges = set()
    for i in range(n):
        for j in np.argsort(d[i])[1:11]:
            edges.add((min(i, int(j)) + 1, max(i, int(j)) + 1))
    path.write_text(json.dumps({  # JSON is YAML: a formation file (docs/formation.md)
        "name": f"generic{n}", "dimension": 2,
        "reference": [[round(float(x), 4), round(float(y), 4)] for x, y in pts],
        "edges": sorted([list(e) for e in edges]),
        "modes": {"hold": {"preset": "hold"}},
    }))
    return path


def _scale(formation: Path) -> float:
    """Metres per p* unit so that the median nearest-neighbour distance is 4 m."""
    from swarmctl.config import read_yaml

    ref = np.asarray(read_yaml(formation)["reference"], dtype=float)
    d = np.linalg.norm(ref[:, None] - ref[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(4.0 / np.median(d.min(axis=1)))


def bus_mode(n: int, choice: str = "auto") -> str:
    """The neighbour mesh (peer) at every size: at 100 x 20 Hz it left the GCS at 7 % of a core
    against 27 % as the router of 100 clients, and reached 16.8 Hz against 14.8 (measured)."""
    return "peer" if choice == "auto" else choice


def _swarm_file(d: Path, n: int, formation: Path, rate: float, h: float,
                bus: str = "auto") -> Path:
    cfg = d / f"bench{n}-{rate:g}.yaml"
    stale = max(0.5, 5.0 / rate)
    cfg.write_text(
        f"bus: {{mode: {bus_mode(n, bus)}}}\n"
        f"name: bench{n}\nformation: {formation}\nscale: {_scale(formation):.4g}\n"
        f"vehicles: {{altitude: 3.0, speed_limit: 3.0, geofence_radius: 1000, "
        f"scatter: {{radius: 1.5, min_separation: 1.0, seed: {n}}}}}\n"
        f"control: {{h: {h:.6g}, rate_hz: {rate:g}, stale_after: {stale:g}, "
        f"activation_margin: {max(0.3, 10.0 / rate):g}}}\n")
    return cfg


class _Sampler(threading.Thread):
    """Samples CPU and RSS of the run's processes (pids from run.json) during a window."""

    def __init__(self, run_json: Path) -> None:
        super().__init__(daemon=True)
        self.run_json = run_json
        self.active = threading.Event()
        self.done = threading.Event()
        self.cpu: dict[str, list[float]] = {}
        self.rss: dict[str, list[float]] = {}
        self.pids: dict[str, int] = {}
        # (wall time, {agent name: thread CPU readings}) every second while active
        self.threads: list[tuple[float, dict[str, dict[int, float]]]] = []

    def run(self) -> None:
        import psutil

        procs: dict[str, psutil.Process] = {}
        while not self.done.is_set():
            if not procs and self.run_json.is_file():
                try:
                    pids = json.loads(self.run_json.read_text()).get("pids", {})
                    procs = {k: psutil.Process(v) for k, v in pids.items()}
                    self.pids = {k: int(v) for k, v in pids.items()}
                    for p in procs.values():
                        p.cpu_percent(None)
                except (json.JSONDecodeError, psutil.Error):
                    procs = {}
            if procs and self.active.is_set():
                self.threads.append((time.time(), {
                    k: thread_cpu(pid) for k, pid in self.pids.items()
                    if k.startswith(AGENT_PROCESSES)}))
                for name, p in procs.items():
                    try:
                        self.cpu.setdefault(name, []).append(p.cpu_percent(None))
                        self.rss.setdefault(name, []).append(p.memory_info().rss / 2**20)
                    except psutil.Error:
                        pass
            self.done.wait(1.0)


def _percentiles(x: np.ndarray) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan"), float("nan")
    return float(np.percentile(x, 50)), float(np.percentile(x, 99))


def bench_formation(n: int, workdir: Path, chosen: dict[int, Path] | None = None) -> Path:
    if chosen and n in chosen:
        return chosen[n]
    if n == 8 and (ROOT / "configs" / "paper8.yaml").is_file():
        return ROOT / "configs" / "paper8.yaml"
    for name in (f"swarm_n{n}.yaml", f"rand_n{n}.yaml"):
        shipped = ROOT / "configs" / "bench" / name
        if shipped.is_file():
            return shipped
    return generic_formation(n, seed=n, path=workdir / f"generic{n}.yaml")


def end_to_end_latency(csvs: dict[int, dict], period: float, t_a: float, t_b: float) -> np.ndarray:
    """Per agent tick in [t_a, t_b]: setpoint sent - publication of the newest neighbour state
    it used, on the shared clock (s). Stricter than the loop's own `latency` (newest state seen
    -> sent): it adds the bus transit and any time the state waited for the agent to run. The
    state a tick used is found from its age (sample tick = round((sent - age) / period))."""
    pub = {}
    for j, c in csvs.items():
        if "published" in c:
            order = np.argsort(c["tick"])
            pub[j] = (c["tick"][order], c["published"][order])
    out = []
    for c in csvs.values():
        if "sent" not in c:
            continue
        sel = (c["t"] >= t_a) & (c["t"] <= t_b)
        k = c["tick"][sel]
        sent = k * period + c["sent"][sel]
        newest = np.full(len(k), -np.inf)
        for name in c:
            if not name.startswith("age_") or int(name[4:]) not in pub:
                continue
            ticks_j, pub_j = pub[int(name[4:])]
            if not len(ticks_j):
                continue
            kj = np.round((sent - c[name][sel]) / period)
            at = np.clip(np.searchsorted(ticks_j, kj), 0, len(ticks_j) - 1)
            when = np.where(ticks_j[at] == kj, kj * period + pub_j[at], -np.inf)
            newest = np.maximum(newest, when)
        ok = np.isfinite(newest)
        out.append(sent[ok] - newest[ok])
    return np.concatenate(out) if out else np.array([])


def avoidance_costs(csvs: dict[int, dict], t_a: float, t_b: float) -> dict:
    """Per agent and second of [t_a, t_b]: proximity states published and received (the agents'
    CSVs carry running counts: the difference over the window, so take-off is left out), and
    the share of ticks the filter changed."""
    pub = rx = ticks = filtered = 0.0
    agents = 0
    for c in csvs.values():
        sel = np.flatnonzero((c["t"] >= t_a) & (c["t"] <= t_b))
        if len(sel) < 2 or "near_pub" not in c:
            continue
        a, b = sel[0], sel[-1]
        agents += 1
        pub += c["near_pub"][b] - c["near_pub"][a]
        rx += c["near_rx"][b] - c["near_rx"][a]
        ticks += len(sel)
        filtered += float(np.nansum(c["avoid"][sel]))
    per = lambda x: round(x / agents / (t_b - t_a), 1) if agents and t_b > t_a else 0.0
    return {"near_pub_per_s": per(pub), "near_rx_per_s": per(rx),
            "filtered_pct": round(100.0 * filtered / ticks, 2) if ticks else 0.0}


def airborne_min_separation(positions: np.ndarray, up: float = 0.3) -> float:
    """Smallest distance between two vehicles both higher than `up` (m; inf: fewer than two)."""
    from sim.separation import min_separation

    return min_separation(positions[positions[:, 2] > up])[0]
def cpu_per_tick(sampler: _Sampler, csvs: dict[int, dict], t_b: float) -> dict:
    """Agent CPU (all threads: main + Zenoh's) per flown tick between the first thread-CPU
    reading of the steady flight and the last one before ``t_b`` (the land command), and the
    capacity it implies on this host's usable cores (agent-ticks/s)."""
    readings = [r for r in sampler.threads if r[0] <= t_b]
    nan = {"cpu_tick_ms": math.nan, "cpu_tick_main_ms": math.nan, "capacity_ticks_s": math.nan}
    if len(readings) < 2:
        return nan
    (ta, a), (tb, b) = readings[0], readings[-1]
    main = other = 0.0
    for name, pid in sampler.pids.items():
        if name in a and name in b:
            m, o = cpu_between(pid, a[name], b[name])
            main, other = main + m, other + o
    ticks = sum(int(((c["t"] >= ta) & (c["t"] < tb)).sum()) for c in csvs.values())
    if not ticks:
        return nan
    per = (main + other) / ticks
    return {"cpu_tick_ms": round(per * 1e3, 4), "cpu_tick_main_ms": round(main / ticks * 1e3, 4),
            "capacity_ticks_s": round(capacity(per, usable_cores()), 0)}


def _wakeups_per_tick(agents_dir: Path, groups: dict[str, tuple[int, ...]]) -> float:
    """Wake-ups per flown agent tick: per process, one a tick for the loop's sleep to the
    tick time (shared by a pod's members) plus the neighbour waits' sleeps, from the agents'
    exit summaries."""
    wakeups = ticks = 0.0
    for members in groups.values():
        flown = []
        for i in members:
            try:
                s = json.loads((agents_dir / f"agent-{i}.summary.json").read_text())
            except (OSError, ValueError):
                continue
            flown.append(s.get("ticks") or 0)
            wakeups += s.get("neighbour_polls", 0)
        wakeups += max(flown, default=0)
        ticks += sum(flown)
    return round(wakeups / ticks, 3) if ticks else math.nan


def bench_one(n: int, rate: float, hold: float, workdir: Path, formation: Path,
              design: Design, bus: str = "auto", realtime: str = "auto",
              security: bool = True, avoid: bool = True, pod: int = 1) -> dict:
    from swarmctl.launch import Launch, prepare
    from swarmctl.runrecord import RunLayout, read_csv, read_events, tracks_from_columns

    h = min(design.h, 1.5 / design.stress.lambda_max)
    cfg = _swarm_file(workdir, n, formation, rate, h, bus)
    run_dir = (workdir / f"run{n}-{rate:g}-{'sec' if security else 'open'}"
               f"-{'avoid' if avoid else 'noavoid'}")
    plan = prepare(cfg, mode="form", duration=hold, run_dir=run_dir, design=design,
                   realtime=realtime, insecure=not security, avoid=avoid, pod=pod)
    sampler = _Sampler(RunLayout(run_dir).run_json)
    sampler.start()
    t0 = time.time()
    launch = Launch(plan, quiet=True, ready_timeout=180.0)

    def arm_sampler() -> None:  # sample only the steady part (after take-off)
        while not sampler.done.is_set():
            try:
                ph = [e for e in read_events(run_dir, "phase") if e.get("phase") == "form"]
            except Exception:
                ph = []
            if ph:
                time.sleep(2.0)
                sampler.active.set()
                return
            time.sleep(0.3)

    threading.Thread(target=arm_sampler, daemon=True).start()
    code = launch.run()
    sampler.done.set()
    lay = RunLayout(run_dir)
    events = read_events(run_dir)
    alive_t = [e["t"] for e in events if e["kind"] == "alive"]
    form = [e["t"] for e in events if e["kind"] == "phase" and e.get("phase") == "form"]
    land = [e["t"] for e in events if e["kind"] == "mode" and e.get("command") == "land"]
    t_a = form[0] + 2.0 if form else t0
    t_b = land[0] if land else time.time()
    lat, late, old, ticks, span = [], [], [], 0, 0.0
    csvs = {}
    for i in range(1, n + 1):
        try:
            csvs[i] = read_csv(lay.agent_csv(i))
        except Exception:
            continue
    e2e = end_to_end_latency(csvs, 1.0 / rate, t_a, t_b)
    cost = cpu_per_tick(sampler, csvs, t_b)
    cost["wakeups_tick"] = _wakeups_per_tick(lay.agents, launch.groups)
    for c in csvs.values():
        sel = (c["t"] >= t_a) & (c["t"] <= t_b)
        lat.append(c["latency"][sel])
        late.append(c["lateness"][sel])
        # the honest companion of the latency: ticks that decided with some neighbour's state
        # from an earlier tick (it was late, so this tick did not wait for it past its deadline)
        ages = [c[k][sel] for k in c if k.startswith("age_")]
        if ages:
            old.append(np.nanmax(np.column_stack(ages), axis=1) > 1.0 / rate)
        ticks += int(sel.sum())
        span = max(span, t_b - t_a)
    lat_a = np.concatenate(lat) if lat else np.array([])
    late_a = np.concatenate(late) if late else np.array([])
    achieved = ticks / n / span if span > 0 else float("nan")
    degrees = sum(len(a.neighbours) for a in plan.design.agents)
    agents = [k for k in sampler.cpu if k in launch.groups]
    per_agent = lambda series: mean([mean(series[k]) / len(launch.groups[k]) for k in agents])
    err = min_sep = float("nan")
    try:
        from swarmctl.formation.shape import shape_error

        tr = tracks_from_columns(read_csv(lay.truth), "time_unix", "sysid",
                                 ("east", "north", "up"), ("v_east", "v_north", "v_up"))
        k = min(np.searchsorted(tr.times, t_b), len(tr.times) - 1)
        err = shape_error(np.asarray(plan.design.reference), tr.positions[k, :, :2])
        steady = np.flatnonzero((tr.times >= t_a) & (tr.times <= t_b))
        min_sep = min(airborne_min_separation(tr.positions[j]) for j in steady[::5])
    except Exception:
        pass
    p50, p99 = _percentiles(lat_a * 1e3)
    e50, e99 = _percentiles(e2e * 1e3)
    j50, j99 = _percentiles(late_a * 1e3)
    mean = lambda xs: float(np.mean(xs)) if xs else float("nan")
    scheduling = "nice"
    if plan.realtime:  # how many agents' overload watch (or a neighbour's) took them out of it
        logs = lay.logs.glob("pod-*.log") if pod > 1 else lay.agents.glob("agent-*.log")
        left = sum("leaving real-time scheduling" in p.read_text(errors="replace")
                   for p in logs)
        scheduling = f"SCHED_RR {plan.realtime}" + (f" ({left} left)" if left else "")
    return {
        "n": n, "rate": rate, "h": round(h, 4), "exit": code,
        "security": "on" if security else "off",
        "startup_alive_s": round(max(alive_t) - t0, 2) if alive_t else None,
        "startup_airborne_s": round(form[0] - t0, 2) if form else None,
        "latency_ms": (round(p50, 3), round(p99, 3)),
        "e2e_latency_ms": (round(e50, 3), round(e99, 3)),
        "jitter_ms": (round(j50, 3), round(j99, 3)),
        "achieved_hz": round(achieved, 2),
        "old_sample_pct": round(100 * float(np.concatenate(old).mean()), 2) if old else None,
        "scheduling": scheduling,
        "agents_per_process": pod,
        "cpu_agent_pct": round(per_agent(sampler.cpu), 1),
        "rss_agent_mb": round(per_agent(sampler.rss), 1),
        "cpu_sim_pct": round(mean(sampler.cpu.get("sim", [])), 1),
        "cpu_gcs_pct": round(mean(sampler.cpu.get("gcs", [])), 1),
        "cpu_router_pct": round(mean(sampler.cpu.get("router", [])), 1),
        "states_per_s": round(n * achieved, 0),
        "delivered_per_s": round(degrees * achieved, 0),
        "shape_error": err, "run_dir": str(run_dir),
        "avoid": "on" if avoid else "off", **avoidance_costs(csvs, t_a, t_b),
        "min_separation": min_sep,
        **cost, "needed_ticks_s": round(n * rate, 0),
    }


def _loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def _cost_line(res: dict, host: dict) -> str:
    """CPU per agent tick, in ms and in reference workloads, and the capacity it implies."""
    per = res["cpu_tick_ms"]
    pods = res.get("agents_per_process", 1)
    return (f"       {f'pods of {pods}: ' if pods > 1 else ''}"
            f"cpu/agent tick {per} ms (main thread {res['cpu_tick_main_ms']} ms, "
            f"{res['wakeups_tick']} wake-ups; "
            f"{per / host['reference_ms']:.4f} reference workloads) -> capacity "
            f"{res['capacity_ticks_s']} agent-ticks/s on {host['cores']} cores; this load needs "
            f"{res['needed_ticks_s']:g}")


def run(args: argparse.Namespace) -> int:
    import shutil

    sizes = [int(s) for s in str(args.sizes).split(",") if s.strip()]
    base = Path(tempfile.mkdtemp(prefix="swarmctl-bench-"))
    results = []
    host = calibration()
    print(f"swarm benchmark on {host['cpu_model']}, {host['cores']} usable cores, reference "
          f"workload {host['reference_ms']} ms (compare runs through its ratio); load "
          f"{_loadavg()}", flush=True)
    print(f"{'N':>4} {'Hz':>5} {'got':>6} {'lat p50/p99 ms':>15} {'e2e p50/p99 ms':>15} "
          f"{'jit p50/p99 ms':>15} "
          f"{'cpu%/agent':>10} {'MB/agent':>8} {'sim%':>5} {'gcs%':>5} {'rtr%':>5} {'states/s':>8} "
          f"{'deliv/s':>8} {'up s':>6} {'air s':>6} {'shape e':>8} {'old%':>5} {'sec':>3} "
          f"{'avoid':>5} {'near pub/rx':>11} {'filt%':>5} {'min sep':>7}  sched",
          flush=True)
    from swarmctl.config.formation import load_formation
    from swarmctl.launch import compute_design

    chosen = {len(load_formation(f).reference): Path(f).resolve() for f in args.formation}
    for n in sizes:
        formation = bench_formation(n, base, chosen)
        t = time.monotonic()
        design = compute_design(formation)
        print(f"  N={n}: {formation.name} designed in {time.monotonic() - t:.1f} s "
              f"({design.stress.route} route, margin {design.stress.margin:.3g}, "
              f"lambda_max {design.stress.lambda_max:.3g})", flush=True)
        rate = args.rate_100 if n >= 100 and args.rate_100 else args.rate
        both = {"on": [True], "off": [False], "both": [True, False]}
        for r, secure, avoid in ((r, sec, av) for r in (
                [rate, args.rate] if n >= 100 and rate != args.rate else [rate])
                for sec in both[args.security] for av in both[args.avoid]):
            res = bench_one(n, r, args.hold, base, formation, design, args.bus, args.realtime,
                            secure, avoid, args.pod)
            results.append(res)
            print(f"{n:>4} {r:>5g} {res['achieved_hz']:>6} "
                  f"{res['latency_ms'][0]:>7.2f}/{res['latency_ms'][1]:<7.2f} "
                  f"{res['e2e_latency_ms'][0]:>7.2f}/{res['e2e_latency_ms'][1]:<7.2f} "
                  f"{res['jitter_ms'][0]:>7.2f}/{res['jitter_ms'][1]:<7.2f} "
                  f"{res['cpu_agent_pct']:>10} {res['rss_agent_mb']:>8} {res['cpu_sim_pct']:>5} "
                  f"{res['cpu_gcs_pct']:>5} {res['cpu_router_pct']:>5} {res['states_per_s']:>8} "
                  f"{res['delivered_per_s']:>8} "
                  f"{res['startup_alive_s']!s:>6} {res['startup_airborne_s']!s:>6} "
                  f"{res['shape_error']:>8.4f} {res['old_sample_pct']!s:>5} "
                  f"{res['security']:>3} {res['avoid']:>5} "
                  f"{res['near_pub_per_s']:>5}/{res['near_rx_per_s']:<5} "
                  f"{res['filtered_pct']:>5} {res['min_separation']:>7.2f}  "
                  f"{res['scheduling']}  exit {res['exit']}", flush=True)
            print(_cost_line(res, host), flush=True)
    host["load_after"] = _loadavg()
    if args.out:
        Path(args.out).write_text(json.dumps({"host": host, "runs": results}, indent=1) + "\n")
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    else:
        print(f"run directories kept in {base}")
    return 0 if all(r["exit"] == 0 for r in results) else 1
