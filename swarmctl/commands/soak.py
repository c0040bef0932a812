"""`swarmctl soak CONFIG`: rounds of a real swarm with one random single fault each (GCS killed or
stalled, an agent killed, a vehicle link lost, the launcher killed, garbage or forged states on
the bus), checked on the ground truth; prints faults injected, vehicles left airborne, processes
left and record rows lost."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    from swarmctl.soak import FAULTS

    parser.add_argument("config", help="swarm config (YAML) of the swarm to soak")
    parser.add_argument("--minutes", type=float, default=10.0, help="how long to keep going")
    parser.add_argument("--seed", type=int, default=1, help="of the fault sequence")
    parser.add_argument("--mode", default="form", help="what the swarm flies meanwhile")
    parser.add_argument("--fault", action="append", choices=sorted(FAULTS),
                        help="only these faults (repeatable; default: all)")
    parser.add_argument("--run-dir", help="where the rounds' run directories go")


def run(args: argparse.Namespace) -> int:
    from swarmctl.config.swarm import load_swarm
    from swarmctl.soak import soak

    config = Path(args.config).resolve()
    load_swarm(config)  # a bad config is refused before the first round
    base = Path(args.run_dir) if args.run_dir else Path("runs") / (
        time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-soak")
    rounds = soak(config, args.minutes, base.resolve(), args.seed, args.mode, args.fault)
    bad = [r for r in rounds if r.airborne_left or r.processes_left or r.rows_lost or r.error]
    return 1 if bad or not rounds else 0
