"""`swarmctl land`: land every vehicle of the running swarm (through the GCS; directly if the
GCS does not answer)."""

from __future__ import annotations

import argparse

from swarmctl.commands._target import add_target_options, open_client


def configure(parser: argparse.ArgumentParser) -> None:
    add_target_options(parser)


def run(args: argparse.Namespace) -> int:
    client = open_client(args)
    try:
        if client.request_land():
            print("ok: the ground station is landing every agent")
        else:
            client.broadcast_land()
            print("the ground station did not answer: sent LAND to every agent directly")
    finally:
        client.close()
    return 0
