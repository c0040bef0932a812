"""`swarmctl router`: the swarm's Zenoh router as a standalone process (docs/bus.md)."""

from __future__ import annotations

import argparse
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", required=True,
                        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    parser.add_argument("--swarm", required=True, help="swarm name (the `name:` of its config)")
    parser.add_argument("--ready-file", help="write the listen endpoints and pid here once up")
    parser.add_argument("--status-every", type=float, default=10.0,
                        help="seconds between status lines")


def run(args: argparse.Namespace) -> int:
    from swarmctl.bus.config import check_endpoint
    from swarmctl.bus.keys import check_swarm_name
    from swarmctl.router import Router

    listen = tuple(check_endpoint(ep, "--listen") for ep in args.listen)
    router = Router(check_swarm_name(args.swarm), listen, status_every=args.status_every)
    return router.run(Path(args.ready_file) if args.ready_file else None)
