"""`swarmctl bench security` (or ``python -m swarmctl.bench.security``): what the bus's security
costs on loopback.

1. Session open time (medians): a client and a peer (gossip off, as the launcher's agents) to a
   router, plain / user-password / user-password + ACL / mutual TLS / mutual TLS + ACL.
2. Router CPU per routed message: a router process between a publishing and a subscribing
   client; ``--messages`` 68-byte states paced at ``--rate``; the router's CPU time (psutil,
   minus its idle rate) over the messages it delivered, median of ``--reps`` runs interleaved
   across the variants; then ``--burst`` messages unpaced, where Zenoh batches and the cost
   per message is the marginal one (wake-ups shared), which shows the ACL's share best.
   The ACL is the GCS hub's of a ``--agents`` swarm (every agent a subject with its own rules).
3. MAVLink 2 signing on the agent's link: encode and decode of GLOBAL_POSITION_INT, unsigned and
   signed (best of 15 x 2000).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VARIANTS = ("plain", "usrpwd", "usrpwd+acl", "tls", "tls+acl")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int, default=100, help="swarm size of the ACL")
    parser.add_argument("--opens", type=int, default=10, help="client opens per variant")
    parser.add_argument("--messages", type=int, default=3000, help="messages per repetition")
    parser.add_argument("--rate", type=float, default=3000.0,
                        help="messages per second of the paced run")
    parser.add_argument("--burst", type=int, default=30000,
                        help="messages of the unpaced run (batched: the marginal cost)")
    parser.add_argument("--reps", type=int, default=3, help="routing repetitions (median)")
    parser.add_argument("--variants", default=",".join(VARIANTS))


def _security(tmp: Path, agents: int):
    """(policy, identity -> SessionSecurity per variant): every file written under ``tmp``."""
    from swarmctl.bus import tls
    from swarmctl.bus.credentials import create_run_credentials
    from swarmctl.bus.policy import Policy, Topology, zenoh_acl
    from swarmctl.bus.security import SessionSecurity

    policy = Policy.for_swarm("bench", range(1, agents + 1))
    topo = Topology.hub(policy)
    files = create_run_credentials(tmp / "zenoh", policy, topo)
    tls.create_ca(tmp / "tls")
    idents = ("gcs", "operator", "agent-1")
    for ident in idents:
        tls.issue(tmp / "tls", ident, ("127.0.0.1",))
    out: dict[str, dict] = {"plain": {i: None for i in idents}}
    for v in VARIANTS[1:]:
        out[v] = {}
        for ident in idents:
            creds = SessionSecurity.load(ident, files[ident])
            t = SessionSecurity.load(ident, tls_dir=tmp / "tls")
            acl = zenoh_acl(policy, topo, ident, "tls")
            if v == "usrpwd":
                s = _without_acl(creds)
            elif v == "usrpwd+acl":
                s = creds
            elif v == "tls":
                s = t
            else:
                s = SessionSecurity(ident, tls=t.tls, acl=acl)
            out[v][ident] = s
    return out


def _without_acl(s):
    import dataclasses

    return dataclasses.replace(s, credentials=dataclasses.replace(s.credentials, acl=None))


def _open(mode: str, sec, listen=(), connect=()):
    """A session through the bus port (checked connected when it connects somewhere)."""
    from swarmctl.bus.config import BusConfig
    from swarmctl.bus.session import connect as open_session

    return open_session(BusConfig(mode=mode, listen=tuple(listen), connect=tuple(connect),
                                  gossip=False, connect_timeout=5.0), what="the benchmark",
                        security=sec)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ep(variant: str) -> str:
    return f"{'tls' if variant.startswith('tls') else 'tcp'}/127.0.0.1:{_free_port()}"


def _client_id(sec):
    """A second session of the same identity needs its own Zenoh id."""
    import dataclasses

    if sec is None or sec.credentials is None or sec.credentials.zid is None:
        return sec
    return dataclasses.replace(sec, credentials=dataclasses.replace(sec.credentials, zid=None))


def bench_open(variant: str, secs: dict, opens: int) -> dict:
    ep = _ep(variant)
    t0 = time.perf_counter()
    router = _open("router", secs["gcs"], listen=[ep])
    router_open = time.perf_counter() - t0
    client, peer = [], []
    try:
        for mode, bucket, n in (("client", client, opens), ("peer", peer, max(1, opens // 3))):
            for _ in range(n):
                t0 = time.perf_counter()
                s = _open(mode, _client_id(secs["agent-1"]),
                          listen=["tcp/127.0.0.1:0"] if mode == "peer" else (), connect=[ep])
                bucket.append(time.perf_counter() - t0)
                s.close()
    finally:
        router.close()
    return {"router_open_s": round(router_open, 3),
            "client_open_ms": round(1e3 * statistics.median(client), 2),
            "peer_open_ms": round(1e3 * statistics.median(peer), 2)}


_CHILD = """
import json, sys, zenoh
conf = zenoh.Config()
for k, v in json.loads(sys.argv[1]):
    conf.insert_json5(k, v)
s = zenoh.open(conf)
print("ready", flush=True)
sys.stdin.read()
s.close()
"""


def bench_route(variant: str, secs: dict, messages: int, rate: float) -> dict:
    import psutil

    from swarmctl.bus.codec import AgentState, encode

    ep = _ep(variant)
    conf = [("mode", '"router"'), ("listen/endpoints", json.dumps([ep])),
            ("connect/endpoints", "[]"), ("scouting/multicast/enabled", "false")]
    if secs["gcs"] is not None:
        conf += secs["gcs"].inserts()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(conf)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        cpu = psutil.Process(proc.pid)
        sub = _open("client", _client_id(secs["operator"]), connect=[ep])
        pub = _open("client", _client_id(secs["agent-1"]), connect=[ep])
        try:
            got = [0]
            sub.subscribe("swarm/bench/agent/1/state",
                          lambda _key, _payload: got.__setitem__(0, got[0] + 1))
            publisher = pub.publisher("swarm/bench/agent/1/state")
            payload = encode(AgentState(1, 0, time.time(), (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)))
            deadline = time.monotonic() + 10
            while got[0] == 0 and time.monotonic() < deadline:
                publisher.put(payload)
                time.sleep(0.01)
            time.sleep(0.3)
            c0, t0 = sum(cpu.cpu_times()[:2]), time.monotonic()
            time.sleep(1.0)
            idle = (sum(cpu.cpu_times()[:2]) - c0) / (time.monotonic() - t0)
            start = got[0]
            c0, t0 = sum(cpu.cpu_times()[:2]), time.monotonic()
            for k in range(messages):
                publisher.put(payload)
                lag = t0 + (k + 1) / rate - time.monotonic() if rate > 0 else 0
                if lag > 0:
                    time.sleep(lag)
            deadline = time.monotonic() + 5
            while got[0] - start < messages and time.monotonic() < deadline:
                time.sleep(0.01)
            window = time.monotonic() - t0
            used = sum(cpu.cpu_times()[:2]) - c0 - idle * window
            delivered = got[0] - start
        finally:
            pub.close()
            sub.close()
    finally:
        proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return {"delivered": delivered, "router_cpu_us_per_msg": round(1e6 * used / max(1,
                                                                                    delivered), 1)}


def bench_signing(n: int = 2000, reps: int = 15) -> dict[str, tuple[float, float]]:
    """(encode us, decode us) per frame, unsigned and signed, on the link's parser."""
    import hashlib

    from swarmctl.link.signing import signing_timestamp
    from swarmctl.link.vehicle import _MAVLink

    key = hashlib.sha256(b"bench-signing-passphrase").digest()
    best: dict[str, list[float]] = {}
    for _ in range(reps):
        for name, k in (("unsigned", None), ("signed", key)):
            tx, rx = _MAVLink(None, 1, 1), _MAVLink(None, 255, 191)
            for m in (tx, rx):
                if k is not None:
                    m.signing.secret_key, m.signing.timestamp = k, signing_timestamp()
            tx.signing.sign_outgoing = k is not None
            msg = tx.global_position_int_encode(0, 473977000, 85455000, 500000, 0, 0, 0, 0, 0)
            t0 = time.perf_counter()
            frames = [bytearray(msg.pack(tx)) for _ in range(n)]
            enc = (time.perf_counter() - t0) / n
            t0 = time.perf_counter()
            for f in frames:
                rx.decode(f)
            dec = (time.perf_counter() - t0) / n
            b = best.setdefault(name, [enc, dec])
            best[name] = [min(b[0], enc), min(b[1], dec)]
    return {k: (round(1e6 * v[0], 1), round(1e6 * v[1], 1)) for k, v in best.items()}


def run(args: argparse.Namespace) -> int:
    variants = [v for v in args.variants.split(",") if v]
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        print(f"unknown variants {sorted(unknown)}; choose from {', '.join(VARIANTS)}")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        secs = _security(Path(tmp), args.agents)
        print(f"loopback, hub ACL of {args.agents} agents; {args.messages} x 68 B at "
              f"{args.rate:g}/s through a router process")
        print(f"{'variant':12} {'router open s':>13} {'client open ms':>14} {'peer open ms':>12}"
              f" {'paced CPU us/msg':>16} {'burst CPU us/msg':>16}")
        opened = {v: bench_open(v, secs[v], args.opens) for v in variants}
        paced: dict[str, list[dict]] = {v: [] for v in variants}
        burst: dict[str, list[dict]] = {v: [] for v in variants}
        for _ in range(args.reps):
            for v in variants:
                paced[v].append(bench_route(v, secs[v], args.messages, args.rate))
                burst[v].append(bench_route(v, secs[v], args.burst, 0.0))
        for v in variants:
            o = opened[v]
            cells = []
            for rs, n in ((paced[v], args.messages), (burst[v], args.burst)):
                lost = n - min(r["delivered"] for r in rs)
                med = statistics.median(r["router_cpu_us_per_msg"] for r in rs)
                spread = "/".join(f"{r['router_cpu_us_per_msg']:g}" for r in rs)
                cells.append(f"{med:g} ({spread})" + (f" lost {lost}" if lost else ""))
            print(f"{v:12} {o['router_open_s']:>13} {o['client_open_ms']:>14} "
                  f"{o['peer_open_ms']:>12}  {cells[0]:>16}  {cells[1]:>16}", flush=True)
    for name, (enc, dec) in bench_signing().items():
        print(f"MAVLink GLOBAL_POSITION_INT {name:8}: encode {enc} us, decode {dec} us")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m swarmctl.bench.security")
    configure(p)
    sys.exit(run(p.parse_args()))
