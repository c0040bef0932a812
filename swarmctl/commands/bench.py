"""`swarmctl bench WHAT [options]`: benchmarks that print numbers (never timed assertions in tests).

Each benchmark module defines `configure(parser)` and `run(args) -> int`; it is imported only
when asked for, so one benchmark's dependencies never slow down another.
"""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "design": "swarmctl.bench.design",
    "simulate": "swarmctl.bench.simulate",
    "sim": "sim.bench",
    "swarm": "swarmctl.bench.swarm",
    "safety": "swarmctl.bench.safety",
    "security": "swarmctl.bench.security",
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=[*BENCHES, "all"], help="which benchmark")
    parser.add_argument("options", nargs=argparse.REMAINDER, help="options of that benchmark")


def _run_one(name: str, options: list[str]) -> int:
    module = importlib.import_module(BENCHES[name])
    parser = argparse.ArgumentParser(prog=f"swarmctl bench {name}")
    module.configure(parser)
    return int(module.run(parser.parse_args(options)) or 0)


def run(args: argparse.Namespace) -> int:
    if args.what != "all":
        return _run_one(args.what, args.options)
    status = 0
    for name in BENCHES:
        print(f"== swarmctl bench {name} ==", flush=True)
        status = max(status, _run_one(name, []))
    return status
