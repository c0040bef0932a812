"""Scaling soak of the agent runtime (slow; prints numbers, asserts only function).

N real agent processes + the real emulator + a Zenoh hub owned by the test. A generic formation
(jittered grid, 6 nearest neighbours, a self-stress of the reference) is flown in the `hold`
command, so the whole per-tick path runs (telemetry, publish, wait for the neighbours' states,
law, setpoint) without the test depending on formation stability. Run:

    .venv/bin/python -m pytest -q -m slow -s tests/e2e/test_agent_scale.py
    E4_SCALE="8:50,20:50,50:50,100:20" ... (N:rate pairs)
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import psutil
import pytest

from swarmctl.bus.codec import Phase, decode_status
from swarmctl.bus.config import BusConfig
from swarmctl.bus.keys import SwarmKeys
from tests.e2e.test_agent_support import (
    Hub,
    design_rows,
    read_csv,
    settings_for,
    start_agent,
    start_emulator,
    wait_for,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]
SPEC = os.environ.get("E4_SCALE", "8:50,20:50")
BUS = os.environ.get("E4_BUS", "peer")  # peer (mesh with the hub) or client (hub = router)
NICE = int(os.environ.get("E4_NICE", "0"))


def generic(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    ref = np.array([(i % side, i // side) for i in range(n)], float)
    ref += rng.uniform(-0.3, 0.3, ref.shape)
    d = np.linalg.norm(ref[:, None] - ref[None], axis=2)
    edges = sorted({(min(i, int(j)), max(i, int(j))) for i in range(n)
                    for j in np.argsort(d[i])[1:7]})
    E = np.zeros((n * 2, len(edges)))
    for e, (i, j) in enumerate(edges):
        E[2 * i:2 * i + 2, e] = ref[i] - ref[j]
        E[2 * j:2 * j + 2, e] = ref[j] - ref[i]
    _, s, vt = np.linalg.svd(E)
    w = vt[np.sum(s > 1e-9):][0]
    return ref, edges, w.tolist()


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


@pytest.mark.parametrize("n, rate", [tuple(map(int, x.split(":"))) for x in SPEC.split(",")])
def test_scale(processes, tmp_path, n: int, rate: int) -> None:
    ref, edges, w = generic(n)
    rows = design_rows(ref, edges, w)
    homes = [(4.0 * x, 4.0 * y) for x, y in ref]
    emulator, ready = start_emulator(processes, tmp_path, homes)
    hub = Hub(router=BUS == "client")
    keys = SwarmKeys("scale")
    statuses: dict[int, object] = {}
    def on_status(_key, payload) -> None:
        st = decode_status(payload)
        statuses[st.id] = st

    hub.bus.subscribe(keys.all_status, on_status)
    try:
        t0 = time.monotonic()
        agents = [start_agent(processes, settings_for(
            row, veh["url"], hub, tmp_path, swarm="scale", control_period=1.0 / rate,
            altitude=2.0, initial_command="hold", neighbour_wait=120.0, stale_after=1.0,
            takeoff_timeout=120.0, nice=NICE, command_timeout=5.0,  # start-up stampede
            bus=BusConfig(mode=BUS, connect=(hub.endpoint,), connect_timeout=30.0)),
            tmp_path) for row, veh in zip(rows, ready["vehicles"], strict=True)]
        wait_for(lambda: len(statuses) == n and all(
            st.phase in (Phase.FLYING, Phase.HOLD) for st in statuses.values()),
            60 + 2 * n, "every agent flying")
        startup = time.monotonic() - t0
        procs = [psutil.Process(a.pid) for a in agents]
        for p in procs:
            p.cpu_percent()
        hold_start = time.time()
        time.sleep(10.0)
        cpu = [p.cpu_percent() for p in procs]
        rss = [p.memory_info().rss / 2**20 for p in procs]
        pss = []
        for p in procs[:5]:
            try:
                pss.append(p.memory_full_info().pss / 2**20)
            except (psutil.AccessDenied, AttributeError):
                pass
        emu_cpu = psutil.Process(emulator.pid).cpu_percent(interval=1.0)
        hold_end = time.time()
        lat, late, ticks = [], [], 0
        for i in range(1, n + 1):
            for r in read_csv(tmp_path / f"agent-{i}.csv"):
                t = float(r["t"])
                if hold_start <= t <= hold_end and r.get("latency") not in (None, "", "nan"):
                    lat.append(float(r["latency"]))
                    late.append(float(r["lateness"]))
                    ticks += 1
        achieved = ticks / n / (hold_end - hold_start)
        result = {
            "n": n, "rate_hz": rate, "achieved_hz": round(achieved, 1),
            "startup_s": round(startup, 1),
            "latency_ms_p50_p99": (round(_pct(lat, 50) * 1e3, 2), round(_pct(lat, 99) * 1e3, 2)),
            "lateness_ms_p50_p99": (round(_pct(late, 50) * 1e3, 2),
                                    round(_pct(late, 99) * 1e3, 2)),
            "agent_cpu_pct_mean": round(float(np.mean(cpu)), 1),
            "agent_rss_mb_mean": round(float(np.mean(rss)), 1),
            "agent_pss_mb": round(float(np.mean(pss)), 1) if pss else None,
            "emulator_cpu_pct": round(emu_cpu, 1),
            "neighbours_mean": round(float(np.mean([len(r["neighbours"]) for r in rows])), 1),
            "overruns": sum(st.overruns for st in statuses.values()),
            "bus": BUS, "nice": NICE,
            "load_avg": os.getloadavg()[0],
        }
        print("\nE4 scale:", json.dumps(result))
        assert all(a.poll() is None for a in agents), "an agent died"
        assert achieved > 0.5 * rate
    finally:
        hub.close()
