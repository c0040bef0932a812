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
    parser.add_argument("--credentials", metavar="FILE",
                        help="its Zenoh credential file (identity router: authenticates every "
                             "session and enforces the access policy, docs/security.md); "
                             "without: an open bus")


def run(args: argparse.Namespace) -> int:
    from swarmctl.bus.config import check_endpoint
    from swarmctl.bus.keys import check_swarm_name
    from swarmctl.router import Router

    listen = tuple(check_endpoint(ep, "--listen") for ep in args.listen)
    security = None
    if args.credentials:
        from swarmctl.bus.policy import ROUTER
        from swarmctl.bus.security import SessionSecurity

        security = SessionSecurity.load(ROUTER, args.credentials)
    router = Router(check_swarm_name(args.swarm), listen, status_every=args.status_every,
                    security=security)
    return router.run(Path(args.ready_file) if args.ready_file else None)
