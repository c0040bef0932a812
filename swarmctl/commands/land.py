"""`swarmctl land`: land every vehicle of the running swarm (through the GCS; directly if the
GCS does not answer)."""

from __future__ import annotations

import argparse

from swarmctl.commands._target import add_target_options, open_client


def configure(parser: argparse.ArgumentParser) -> None:
    add_target_options(parser)


def run(args: argparse.Namespace) -> int:
    """Ask the GCS, and tell every agent directly too (LAND is idempotent): a GCS that answers
    but cannot reach the agents, or none at all, must not leave them flying."""
    client = open_client(args)
    try:
        ok = client.request_land()
        client.broadcast_land()
        print("ok: the ground station is landing every agent (LAND also sent to every agent "
              "directly)" if ok else
              "the ground station did not answer: sent LAND to every agent directly")
    finally:
        client.close()
    return 0
