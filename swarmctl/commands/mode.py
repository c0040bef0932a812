"""`swarmctl mode NAME [key=value ...]`: ask the ground station to switch the swarm's mode.

Examples: `swarmctl mode consensus rate=0.2`, `swarmctl mode escort agent=2 omega=0.3`,
`swarmctl mode form`, `swarmctl mode coverage kappa=0.05`. An unknown mode or a bad parameter is
refused by the GCS with its reason (exit code 2) and the swarm keeps flying its current mode.
"""

from __future__ import annotations

import argparse

from swarmctl.commands._target import add_target_options, open_client


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help="mode name (a mode of the formation file, a preset, or form)")
    parser.add_argument("params", nargs="*", help="parameters as key=value (numbers)")
    add_target_options(parser)


def run(args: argparse.Namespace) -> int:
    from swarmctl.bus.codec import RequestKind
    from swarmctl.modes import ModeError, parse_params

    params = parse_params(args.params)
    client = open_client(args)
    try:
        reply = client.request(RequestKind.MODE, args.name, params)
    finally:
        client.close()
    if not reply.ok:
        raise ModeError(f"the ground station refused: {reply.message} (the swarm keeps its mode)")
    print(f"ok: {reply.message}")
    return 0
